"""Plate solution of a real image: attitude with focal length and radial distortion.

For an image with no camera calibration the model is the canonical projection with
``u = cx + f x_n (1 + k1 r^2 + k2 r^4)`` (x_n = X/Z, r^2 = x_n^2 + y_n^2, principal point at the
image centre), solved by Levenberg-Marquardt (adjust/plate_model.py :func:`fit_plate`) on the pixel residuals
weighted by each star's centroid covariance, with a robust-loss (soft-L1) first pass that
identification errors cannot dominate. The rotation is a rotation vector on a reference attitude
(no gimbal lock), converted to (alpha0, delta0, kappa0) with the analytic Euler Jacobian; the
covariance is ``(J^T W J)^-1`` scaled by the a-posteriori variance factor (Qian eq. 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import special

from stellarframe.scenes.rotations import attitude_from_R_cam_from_icrs
from .attitude import AttitudeError, euler_jacobian
from .plate_model import fit_plate

__all__ = ["PlateSolution", "solve_plate", "project_plate"]


@dataclass(frozen=True)
class PlateSolution:
    R_cam_from_icrs: np.ndarray
    ra_rad: float
    dec_rad: float
    swing_rad: float
    f_px: float
    k1: float
    k2: float
    cov_params: np.ndarray        # (n_par, n_par): rotation vector (3), f, k1[, k2]
    cov_euler_rad2: np.ndarray    # (3, 3)
    m0: float                     # a-posteriori unit-weight error (in units of the stated sigmas)
    residuals_px: np.ndarray      # (n, 2)
    n_stars: int
    redundancy: int
    chi2: float
    chi2_pvalue: float
    param_names: tuple


def project_plate(R, dirs, f_px, k1, k2, cx, cy):
    """Pixels of unit directions ``dirs`` (n, 3) for the plate model."""
    X = dirs @ R.T
    xn, yn = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]
    r2 = xn * xn + yn * yn
    s = 1 + k1 * r2 + k2 * r2 * r2
    return cx + f_px * xn * s, cy + f_px * yn * s


#: soft-L1 scale of the robust first pass, in whitened residual units (sigmas): residuals within it count as in
#: least squares, a misidentified star's (tens of sigmas) only as its square root
ROBUST_SCALE = 3.0
#: a pass has converged when no parameter steps by more than this fraction of its own precision 1 / sqrt(A_kk):
#: the robust pass only has to reach the least-squares basin (the least-squares pass that follows it fits the same
#: stars from there), the least-squares pass goes on to 1e-3 of a sigma, where Gauss-Newton's next step is ~1e-6
#: (1e-2 and 1e-6 cost 17-28 Jacobians a real image's solution, these 13-20; the 13 real photographs' solutions moved by
#: < 2e-7 of their sigmas, their sigmas by < 1e-10)
STEP_TOL_SIGMA_ROBUST = 1e-1
STEP_TOL_SIGMA = 1e-3
#: iterations per pass at most (a plate solution from lost-in-space converges in 3-8)
MAX_ITERATIONS = 100


def solve_plate(dirs, u, v, cov_px2, cx: float, cy: float, f0: float, R0, *, fit_k1: bool = True,
                fit_k2: bool = False, robust_start: bool = True) -> PlateSolution:
    """Least-squares attitude, focal length and radial distortion from identified stars.

    ``robust_start``: reach the least-squares basin by a soft-L1 pass first (a start from lost-in-space, where a
    misidentified star may sit far out); False starts the least-squares pass at ``R0``, ``f0`` directly (a start
    that is already a plate solution of nearly the same stars). Both end at the same least-squares minimum."""
    dirs = np.ascontiguousarray(dirs, float)
    u = np.ascontiguousarray(u, float)
    v = np.ascontiguousarray(v, float)
    n = len(dirs)
    npar = 4 + int(fit_k1) + int(fit_k2)
    if 2 * n <= npar:
        raise AttitudeError(f"{n} stars cannot determine {npar} plate parameters")
    W = np.linalg.inv(np.asarray(cov_px2, float))
    L = np.ascontiguousarray(np.linalg.cholesky(W))  # whitening: r_w = L^T r
    R0 = np.ascontiguousarray(R0, float)

    def unpack(p):
        k1 = p[4] if fit_k1 else 0.0
        k2 = p[4 + int(fit_k1)] if fit_k2 else 0.0
        # OpenCV's Rodrigues: the same active rotation as rotvec_matrix, 10x faster for one vector
        return cv2.Rodrigues(np.ascontiguousarray(p[:3]))[0] @ R0, f0 * (1 + p[3]), k1, k2

    # the whitened residuals, their analytic Jacobian and the Levenberg-Marquardt loop, compiled
    # (adjust/plate_model.py; finite differences took 80 % of a real image's plate solution, NumPy's small array
    # operations most of the rest)
    def fit(p0, robust, step_tol_sigma):
        return fit_plate(p0, R0, dirs, f0, cx, cy, fit_k1, fit_k2, u, v, L, robust=robust, robust_scale=ROBUST_SCALE,
                         step_tol_sigma=step_tol_sigma, max_iter=MAX_ITERATIONS)

    p0 = np.zeros(npar)
    # the robust pass only has to reach the basin, the least-squares pass after it converges
    if robust_start:
        p0, _, _ = fit(p0, True, STEP_TOL_SIGMA_ROBUST)
    x, fun, J = fit(p0, False, STEP_TOL_SIGMA)
    chi2 = float(fun @ fun)
    red = 2 * n - npar
    vf = chi2 / red
    try:
        cov = np.linalg.inv(J.T @ J) * vf
    except np.linalg.LinAlgError:
        raise AttitudeError("the plate parameters are not determined by these stars (singular normal matrix)") from None
    R, f, k1, k2 = unpack(x)
    Je = euler_jacobian(R)
    a, d, k = attitude_from_R_cam_from_icrs(R)
    pu, pv = project_plate(R, dirs, f, k1, k2, cx, cy)
    names = ("rot_x", "rot_y", "rot_z", "f_rel") + (("k1",) if fit_k1 else ()) + (("k2",) if fit_k2 else ())
    return PlateSolution(R, a, d, k, f, k1, k2, cov, Je @ cov[:3, :3] @ Je.T, float(np.sqrt(vf)),
                         np.stack([u - pu, v - pv], 1), n, red, chi2, float(special.chdtrc(red, chi2)), names)
