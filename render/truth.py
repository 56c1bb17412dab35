"""Truth tables: what was imaged and where (docs/conventions.md "Public interface")."""

from __future__ import annotations

import numpy as np

__all__ = ["TRUTH_COLUMNS", "star_truth"]

TRUTH_COLUMNS = ("id", "kind", "u_px", "v_px", "x_mm", "y_mm", "flux_e", "ra_deg", "dec_deg", "mag",
                 "saturated", "sigma_ra_cosdec_mas", "sigma_dec_mas")


def star_truth(field, flux_e, saturated) -> dict[str, np.ndarray]:
    """Columns of ``truth.csv`` for catalogue stars (:class:`~stellarframe.scenes.forward.FieldStars`)."""
    s = field.stars
    return {
        "id": np.array([f"HIP {h}" for h in s.hip], dtype=object),
        "kind": np.array(["star"] * len(s), dtype=object),
        "u_px": field.u_px, "v_px": field.v_px, "x_mm": field.x_mm, "y_mm": field.y_mm,
        "flux_e": np.asarray(flux_e, float),
        "ra_deg": np.degrees(s.ra_rad), "dec_deg": np.degrees(s.dec_rad), "mag": s.mag,
        "saturated": np.asarray(saturated, bool),
        "sigma_ra_cosdec_mas": s.sigma_ra_cosdec_mas, "sigma_dec_mas": s.sigma_dec_mas,
    }
