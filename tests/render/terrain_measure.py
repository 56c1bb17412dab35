"""Measurements of rendered terrain marks for the truth-consistency tests: measure/'s own
estimators (they never import render/), wrapped to return only the centre."""

from __future__ import annotations

from stellarframe.measure.reseau import fit_cross as _fit_cross
from stellarframe.measure.systematic import target_centroid


def fit_cross(img, u0: float, v0: float, arm_px: float, half_px: float) -> tuple[float, float]:
    """Least-squares centre of a dark cross near (u0, v0): the pixel-integrated two-rectangle model."""
    r = _fit_cross(img, u0, v0, arm_px, half_px)
    return r.u_px, r.v_px


def disk_centroid(img, u0: float, v0: float, radius_px: float) -> tuple[float, float]:
    """Moment centroid of a white disk target on its black surround, in a circular aperture."""
    u, v, _ = target_centroid(img, u0, v0, radius_px)
    return u, v
