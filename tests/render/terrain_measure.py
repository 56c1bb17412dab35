"""Reference measurements of rendered terrain marks, for the truth-consistency tests.

Independent of the renderer's code path: a reseau cross is fitted with its pixel-integrated model
written here in *pixel* coordinates (two rectangles, box-overlap per pixel), a landmark disk by its
intensity moments above the black surround, in a circular aperture.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares


def _overlap(a, h, half):
    return np.clip(np.minimum(a + h, half) - np.maximum(a - h, -half), 0.0, None)


def cross_model(uc, vc, arm_px, half_px, U, V):
    """Fraction of each pixel (centres U, V) covered by a cross centred at (uc, vc)."""
    ax, ay = U - uc, V - vc
    return (_overlap(ax, 0.5, arm_px) * _overlap(ay, 0.5, half_px) + _overlap(ax, 0.5, half_px) * _overlap(ay, 0.5, arm_px)
            - _overlap(ax, 0.5, half_px) * _overlap(ay, 0.5, half_px))


def fit_cross(img: np.ndarray, u0: float, v0: float, arm_px: float, half_px: float) -> tuple[float, float]:
    """Least-squares centre (u, v) of a dark cross near (u0, v0) in ``img`` (frame pixel coordinates of
    img[0, 0] = (0, 0)); background a plane, depth free."""
    R = int(np.ceil(arm_px)) + 3
    iu, iv = int(round(u0)), int(round(v0))
    V, U = np.mgrid[iv - R:iv + R + 1, iu - R:iu + R + 1].astype(float)
    sub = img[iv - R:iv + R + 1, iu - R:iu + R + 1].astype(float)

    def resid(p):
        uc, vc, depth, b0, bu, bv = p
        bg = b0 + bu * (U - iu) + bv * (V - iv)
        return (bg * (1.0 - depth * cross_model(uc, vc, arm_px, half_px, U, V)) - sub).ravel()

    b = float(np.median(sub))
    r = least_squares(resid, [u0, v0, 0.5, b, 0.0, 0.0], x_scale=[0.1, 0.1, 0.1, b, b * 1e-3, b * 1e-3])
    return float(r.x[0]), float(r.x[1])


def disk_centroid(img: np.ndarray, u0: float, v0: float, radius_px: float) -> tuple[float, float]:
    """Moment centroid of a bright disk (white on a black disk of 3x its radius) near (u0, v0)."""
    R = int(np.ceil(1.6 * radius_px)) + 1
    iu, iv = int(round(u0)), int(round(v0))
    V, U = np.mgrid[iv - R:iv + R + 1, iu - R:iu + R + 1].astype(float)
    sub = img[iv - R:iv + R + 1, iu - R:iu + R + 1].astype(float)
    # the black surround's level (median of the ring beyond 1.3 radii) is the zero: a window-wide
    # pedestal would pull the centroid towards the window's (integer) centre
    # a circular aperture of 1.5 radii: inside the black disk (3 radii, seen obliquely: >= 2.4)
    rr = np.hypot(U - u0, V - v0)
    ring = (rr > 1.25 * radius_px) & (rr <= 1.5 * radius_px)
    w = np.where(rr <= 1.5 * radius_px, np.clip(sub - np.median(sub[ring]), 0.0, None), 0.0)
    return float((w * U).sum() / w.sum()), float((w * V).sum() / w.sum())
