"""The PSF width of a frame, estimated from its own stars (no knowledge of the true PSF).

The bright, isolated, unsaturated stars are fitted with a free-width pixel-integrated Gaussian
(measure/centroid.py); the frame's PSF width is the median of their widths, with its standard error
from their scatter (1.2533 s / sqrt(n), the median's efficiency for Gaussian scatter). All stars are then
fitted with the width held at that estimate, which brings the faint ones to the Cramer-Rao bound
(a free width costs them precision, docs/targets.md "Centroids and identification"). Too few bright
stars: the estimate falls back to the instrument's nominal width, and says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .centroid import Centroids
from .detect import FLAG_BLEND, FLAG_EDGE, FLAG_SATURATED

__all__ = ["PsfEstimate", "estimate_psf_width", "PSF_SNR_MIN", "PSF_STARS_MIN"]

#: stars brighter than this (SNR) measure their width to ~1 % and vote
PSF_SNR_MIN = 50.0
#: fewer voters than this: the nominal width is used
PSF_STARS_MIN = 5


@dataclass(frozen=True)
class PsfEstimate:
    """The frame's Gaussian PSF width (px), its standard error, the stars it rests on and how it was got."""

    sigma_px: float
    sigma_error_px: float
    n_stars: int
    method: str

    def record(self) -> dict:
        return {"sigma_px": self.sigma_px, "sigma_error_px": self.sigma_error_px, "n_stars": self.n_stars,
                "method": self.method}


def estimate_psf_width(free: Centroids, flags, nominal_sigma_px: float, *, snr_min: float = PSF_SNR_MIN,
                       n_min: int = PSF_STARS_MIN) -> PsfEstimate:
    """The median free-fit width of the stars with SNR >= ``snr_min`` and no saturation, edge or blend
    flag; ``nominal_sigma_px`` (the instrument's design value) when fewer than ``n_min`` qualify."""
    f = np.asarray(flags)
    sel = free.ok & (free.snr >= snr_min) & ((f & (FLAG_SATURATED | FLAG_EDGE | FLAG_BLEND)) == 0)
    sel &= np.isfinite(free.sigma_psf_px) & (free.sigma_psf_px > 0)
    w = free.sigma_psf_px[sel]
    if w.size < n_min:
        return PsfEstimate(float(nominal_sigma_px), float("nan"), int(w.size),
                           f"nominal (fewer than {n_min} stars with SNR >= {snr_min:g})")
    mad = 1.4826 * float(np.median(np.abs(w - np.median(w))))
    return PsfEstimate(float(np.median(w)), 1.2533 * mad / np.sqrt(w.size), int(w.size),
                       f"median free-fit width of {w.size} stars with SNR >= {snr_min:g}")
