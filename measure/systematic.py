"""Operational corrections of systematic image errors (GOPSS 3.2): lens distortion from a
calibration, velocity aberration to first order, the comparator's calibration, and target centroids.

These are the *correction* models; the truth they are tested against is render's (docs/conventions.md
"Physics"), so what they leave is the residual error of the budget. Refraction's closed formula is
:mod:`.refraction_correction`.
"""

from __future__ import annotations

import math

import numpy as np

from stellarframe.scenes.units import SPEED_OF_LIGHT_M_S
from .centroid import moment_centre
from scipy.optimize import least_squares

__all__ = ["distort_plate", "undistort_plate", "calibrate_distortion", "aberration_correction_mm",
           "fit_comparator", "apply_comparator", "target_centroid"]

#: the Brown / OpenCV coefficients a calibration estimates, in OpenCV's order
CALIBRATED = ("k1", "k2", "p1", "p2", "k3")


def _coeffs14(c) -> np.ndarray:
    out = np.zeros(14)
    out[:len(c)] = c
    return out


def distort_plate(x_mm, y_mm, coeffs, f_mm: float, pp_mm=(0.0, 0.0)):
    """Distorted plate coordinates of ideal ones (OpenCV's model through ``cv2.projectPoints``)."""
    import cv2

    x0, y0 = pp_mm
    # plate (x right, y up) -> canonical normalised (x right, y down)
    pts = np.c_[(np.asarray(x_mm) - x0) / f_mm, -(np.asarray(y_mm) - y0) / f_mm, np.ones(np.size(x_mm))]
    img, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.eye(3), _coeffs14(coeffs))
    img = img.reshape(-1, 2)
    return x0 + f_mm * img[:, 0], y0 - f_mm * img[:, 1]


def undistort_plate(x_mm, y_mm, coeffs, f_mm: float, pp_mm=(0.0, 0.0)):
    """Remove the distortion of calibration ``coeffs`` from measured plate coordinates
    (``cv2.undistortPoints`` iterated to convergence)."""
    import cv2

    x0, y0 = pp_mm
    pts = np.c_[(np.asarray(x_mm) - x0) / f_mm, -(np.asarray(y_mm) - y0) / f_mm].reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    und = cv2.undistortPoints(pts, np.eye(3), _coeffs14(coeffs), None, np.eye(3), np.eye(3), crit).reshape(-1, 2)
    return x0 + f_mm * und[:, 0], y0 - f_mm * und[:, 1]


def calibrate_distortion(ideal_x_mm, ideal_y_mm, measured_x_mm, measured_y_mm, f_mm: float, *, n_coeffs: int = 4,
                         pp_mm=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares Brown coefficients (k1, k2, p1, p2[, k3]) from points of known ideal position
    (a stellar or collimator calibration). Returns (coefficients, their covariance, unit weight)."""
    ix, iy = np.asarray(ideal_x_mm, float), np.asarray(ideal_y_mm, float)
    mx, my = np.asarray(measured_x_mm, float), np.asarray(measured_y_mm, float)

    def resid(c):
        dx, dy = distort_plate(ix, iy, c, f_mm, pp_mm)
        return np.r_[dx - mx, dy - my]

    r = least_squares(resid, np.zeros(n_coeffs), x_scale=1e-4)
    J = r.jac
    s2 = float(np.sum(r.fun**2)) / max(J.shape[0] - J.shape[1], 1)
    return r.x, np.linalg.inv(J.T @ J) * s2


def aberration_correction_mm(x_mm, y_mm, f_mm: float, v_cam_m_s) -> tuple[np.ndarray, np.ndarray]:
    """GOPSS 3.2.4 to first order: a ray d appears turned towards the velocity by (v/c) sin(theta),
    d' = d + beta - (d . beta) d; returns the plate coordinates with that turn removed.

    ``v_cam_m_s``: the camera's Earth-fixed velocity in the canonical camera frame (x right, y down,
    z along the line of sight)."""
    x = np.asarray(x_mm, float)
    y = np.asarray(y_mm, float)
    b = np.asarray(v_cam_m_s, float) / SPEED_OF_LIGHT_M_S
    d = np.c_[x, -y, np.full_like(x, f_mm)]
    d /= np.linalg.norm(d, axis=1)[:, None]
    db = d @ b
    d0 = d - (b[None, :] - db[:, None] * d)  # first-order inverse
    return f_mm * d0[:, 0] / d0[:, 2], -f_mm * d0[:, 1] / d0[:, 2]


def _poly_terms(x, y, degree):
    return np.stack([x**i * y**j for i in range(degree + 1) for j in range(degree + 1 - i)], axis=-1)


def fit_comparator(measured_x_mm, measured_y_mm, reference_x_mm, reference_y_mm, *, degree: int = 3,
                   half_size_mm: float = 250.0) -> np.ndarray:
    """The comparator's calibration: polynomial maps (degree ``degree``) from its readings of a
    reference grid plate to the plate's certified coordinates. Returns the coefficients (n, 2)."""
    X = _poly_terms(np.asarray(measured_x_mm) / half_size_mm, np.asarray(measured_y_mm) / half_size_mm, degree)
    coef, *_ = np.linalg.lstsq(X, np.c_[reference_x_mm, reference_y_mm], rcond=None)
    return coef


def apply_comparator(coef: np.ndarray, x_mm, y_mm, *, degree: int = 3, half_size_mm: float = 250.0):
    X = _poly_terms(np.asarray(x_mm) / half_size_mm, np.asarray(y_mm) / half_size_mm, degree)
    out = X @ coef
    return out[:, 0], out[:, 1]


def target_centroid(img: np.ndarray, u0: float, v0: float, radius_px: float) -> tuple[float, float, float]:
    """Centroid of a bright disk target (white on a black disk of 3x its radius) near (u0, v0):
    intensity moments above the surround's level (median of the ring 1.25-1.5 radii) in a circular
    aperture of 1.5 radii around the centroid, iterated; returns (u, v, sigma_px) with sigma from
    the pixel noise of the ring."""
    H, W = img.shape
    R = int(math.ceil(1.6 * radius_px)) + 2
    cu, cv = float(u0), float(v0)
    sig = math.nan
    for _ in range(4):
        iu, iv = int(round(cu)), int(round(cv))
        if iu - R < 0 or iv - R < 0 or iu + R >= W or iv + R >= H:
            return math.nan, math.nan, math.nan
        V, U = np.mgrid[iv - R:iv + R + 1, iu - R:iu + R + 1].astype(float)
        sub = img[iv - R:iv + R + 1, iu - R:iu + R + 1].astype(float)
        rr = np.hypot(U - cu, V - cv)
        ring = (rr > 1.25 * radius_px) & (rr <= 1.5 * radius_px)
        level = float(np.median(sub[ring]))
        noise = float(np.median(np.abs(sub[ring] - level))) * 1.4826
        ap = rr <= 1.5 * radius_px
        # the circular aperture: pixels outside it are set to the level, so they add nothing to the moments
        _, F, du, dv = moment_centre(np.where(ap, sub, level)[None], level, R)
        flux = float(F[0])
        if not flux > 0:
            return math.nan, math.nan, math.nan
        nu, nv = iu + float(du[0]), iv + float(dv[0])
        # moment centroid noise: sqrt(sum (x - xc)^2 sigma^2) / flux per axis
        sig = noise * math.sqrt(float(np.sum(((U - nu) ** 2)[ap]))) / flux
        done = math.hypot(nu - cu, nv - cv) < 1e-4
        cu, cv = nu, nv
        if done:
            break
    return cu, cv, sig
