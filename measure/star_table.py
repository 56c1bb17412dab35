"""The measured stars of one image, ``stars.csv``: one record, read and written here only.

Columns (docs/conventions.md "Public interface"): ``u_px, v_px`` (OpenCV pixels), ``sigma_u_px,
sigma_v_px, cov_uv_px2`` (the centroid covariance), ``flux_e`` (electrons when the gain is known, else
ADU), ``snr``, ``sigma_psf_px``, ``flags`` (detection flags of measure/detect.py, plus
:data:`FLAG_FIT_FAILED`) and ``id`` (``HIP <number>`` once identified, else empty).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stellarframe.scenes.errors import DataError
from stellarframe.scenes.tables import float_column, read_csv, write_csv

from .centroid import Centroids
from .detect import FLAG_BLEND, FLAG_EDGE, FLAG_SATURATED, Detections

__all__ = ["StarTable", "FLAG_FIT_FAILED", "FLAGS_NOT_FOR_ADJUSTMENT", "COLUMNS"]

#: the centroid fit did not converge or left the window
FLAG_FIT_FAILED = 8
#: a star with any of these flags measures a biased position: not handed to an adjustment
FLAGS_NOT_FOR_ADJUSTMENT = FLAG_SATURATED | FLAG_EDGE | FLAG_BLEND | FLAG_FIT_FAILED
COLUMNS = ("u_px", "v_px", "sigma_u_px", "sigma_v_px", "cov_uv_px2", "flux_e", "snr", "sigma_psf_px", "flags", "id")
_REQUIRED = ("u_px", "v_px", "sigma_u_px", "sigma_v_px", "id")


#: the largest pixel coordinate a star table may hold (px): beyond any detector (200,000 px, scenes/model.py)
MAX_PIXEL = 1e6


@dataclass(frozen=True)
class StarTable:
    """Measured stars (arrays of length N)."""

    u_px: np.ndarray
    v_px: np.ndarray
    sigma_u_px: np.ndarray
    sigma_v_px: np.ndarray
    cov_uv_px2: np.ndarray
    flux_e: np.ndarray
    snr: np.ndarray
    sigma_psf_px: np.ndarray
    flags: np.ndarray
    id: np.ndarray  # object array of str

    @classmethod
    def from_measurement(cls, det: Detections, cen: Centroids, ids, gain_e_per_adu: float | None) -> "StarTable":
        """The table of detections and their centroids; ``ids`` (N,) their identifications ("" if none)."""
        flux_e = cen.flux * gain_e_per_adu if gain_e_per_adu else cen.flux
        flags = det.flags | np.where(cen.ok, 0, FLAG_FIT_FAILED)
        return cls(cen.u_px, cen.v_px, cen.sigma_u_px, cen.sigma_v_px, cen.cov_px2[:, 0, 1], flux_e, cen.snr,
                   cen.sigma_psf_px, flags, np.asarray(ids, dtype=object))

    def __len__(self) -> int:
        return len(self.u_px)

    def columns(self) -> dict:
        """The columns in ``stars.csv`` order."""
        return {k: getattr(self, k) for k in COLUMNS}

    def write_csv(self, path: str | Path) -> None:
        write_csv(Path(path), self.columns())

    @classmethod
    def read_csv(cls, path: str | Path) -> "StarTable":
        """Read ``stars.csv``; a missing column or a cell that is not a number is refused (DataError,
        naming the file, the column and the line). Optional columns default to 0 (covariance, flags)
        or NaN."""
        p = Path(path)
        cols = read_csv(p)
        missing = [c for c in _REQUIRED if c not in cols]
        if missing:
            raise DataError(f"{p}: missing column(s) {', '.join(missing)}")

        def floats(name: str, default: float) -> np.ndarray:
            return float_column(cols, name, p, default=default)

        return cls(floats("u_px", np.nan), floats("v_px", np.nan), floats("sigma_u_px", np.nan),
                   floats("sigma_v_px", np.nan), floats("cov_uv_px2", 0.0), floats("flux_e", np.nan),
                   floats("snr", np.nan), floats("sigma_psf_px", np.nan), floats("flags", 0.0).astype(int),
                   np.array(cols["id"], dtype=object))

    def cov_px2(self, rows=slice(None)) -> np.ndarray:
        """Centroid covariances (n, 2, 2), px^2, of ``rows``."""
        su, sv, c = self.sigma_u_px[rows], self.sigma_v_px[rows], self.cov_uv_px2[rows]
        cov = np.zeros((len(np.atleast_1d(su)), 2, 2))
        cov[:, 0, 0], cov[:, 1, 1], cov[:, 0, 1], cov[:, 1, 0] = su**2, sv**2, c, c
        return cov

    def for_adjustment(self) -> np.ndarray:
        """Indices of identified, unflagged stars with finite positions and sigmas."""
        ok = (self.id != "") & ((self.flags & FLAGS_NOT_FOR_ADJUSTMENT) == 0)
        ok &= np.isfinite(self.u_px + self.v_px + self.sigma_u_px + self.sigma_v_px)
        return np.nonzero(ok)[0]

    def hip_numbers(self, rows, *, source: str = "stars.csv") -> list[int]:
        """Hipparcos numbers of ``rows``, whose ids must read ``HIP <number>``; each star once, with sigmas
        > 0 and a covariance that is one (a star listed twice would shrink the claimed sigma by sqrt 2, a zero
        sigma would make its weight infinite), at a position inside :data:`MAX_PIXEL`."""
        out: list[int] = []
        first: dict[int, int] = {}
        for i in rows:
            t = str(self.id[i]).split()
            line = i + 2
            if len(t) != 2 or t[0] != "HIP" or not t[1].isdigit():
                raise DataError(f"{source}: id {self.id[i]!r} on line {line} is not of the form 'HIP <number>'")
            h = int(t[1])
            if h in first:
                raise DataError(f"{source}: HIP {h} is listed twice (lines {first[h]} and {line}): each star once")
            first[h] = line
            su, sv, c = float(self.sigma_u_px[i]), float(self.sigma_v_px[i]), float(self.cov_uv_px2[i])
            if not (su > 0 and sv > 0):
                raise DataError(f"{source}: line {line} (HIP {h}): sigma_u_px, sigma_v_px must be > 0, got {su}, {sv}")
            if not c * c < su * su * sv * sv:
                raise DataError(f"{source}: line {line} (HIP {h}): cov_uv_px2 {c} makes the covariance singular or "
                                "not positive definite (|cov| must be < sigma_u sigma_v)")
            if not (abs(float(self.u_px[i])) < MAX_PIXEL and abs(float(self.v_px[i])) < MAX_PIXEL):
                raise DataError(f"{source}: line {line} (HIP {h}): u_px, v_px must lie within +-{MAX_PIXEL:g} px")
            out.append(h)
        return out
