"""Plate solution of a real image: attitude with focal length and radial distortion.

For an image with no camera calibration the model is the canonical projection with
``u = cx + f x_n (1 + k1 r^2 + k2 r^4)`` (x_n = X/Z, r^2 = x_n^2 + y_n^2, principal point at the
image centre), solved by ``scipy.optimize.least_squares`` (Levenberg-Marquardt on the pixel
residuals weighted by each star's centroid covariance, with a robust-loss first pass that
identification errors cannot dominate). The rotation is a rotation vector on a reference attitude
(no gimbal lock), converted to (alpha0, delta0, kappa0) with the analytic Euler Jacobian; the
covariance is ``(J^T W J)^-1`` scaled by the a-posteriori variance factor (Qian eq. 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize, stats

from stellarframe.scenes.rotations import attitude_from_R_cam_from_icrs, rotvec_matrix
from .attitude import AttitudeError, euler_jacobian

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


def solve_plate(dirs, u, v, cov_px2, cx: float, cy: float, f0: float, R0, *, fit_k1: bool = True,
                fit_k2: bool = False) -> PlateSolution:
    """Least-squares attitude, focal length and radial distortion from identified stars."""
    dirs = np.asarray(dirs, float)
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    n = len(dirs)
    npar = 4 + int(fit_k1) + int(fit_k2)
    if 2 * n <= npar:
        raise AttitudeError(f"{n} stars cannot determine {npar} plate parameters")
    W = np.linalg.inv(np.asarray(cov_px2, float))
    L = np.linalg.cholesky(W)  # whitening: r_w = L^T r

    def unpack(p):
        k1 = p[4] if fit_k1 else 0.0
        k2 = p[4 + int(fit_k1)] if fit_k2 else 0.0
        return rotvec_matrix(p[:3]) @ R0, f0 * (1 + p[3]), k1, k2

    def resid(p):
        R, f, k1, k2 = unpack(p)
        pu, pv = project_plate(R, dirs, f, k1, k2, cx, cy)
        r = np.stack([u - pu, v - pv], 1)
        return np.einsum("nji,nj->ni", L, r).ravel()

    p0 = np.zeros(npar)
    first = optimize.least_squares(resid, p0, loss="soft_l1", f_scale=3.0, method="trf", x_scale="jac")
    sol = optimize.least_squares(resid, first.x, method="lm", x_scale="jac")
    J = sol.jac
    chi2 = float(sol.fun @ sol.fun)
    red = 2 * n - npar
    vf = chi2 / red
    try:
        cov = np.linalg.inv(J.T @ J) * vf
    except np.linalg.LinAlgError:
        raise AttitudeError("the plate parameters are not determined by these stars (singular normal matrix)") from None
    R, f, k1, k2 = unpack(sol.x)
    Je = euler_jacobian(R)
    a, d, k = attitude_from_R_cam_from_icrs(R)
    pu, pv = project_plate(R, dirs, f, k1, k2, cx, cy)
    names = ("rot_x", "rot_y", "rot_z", "f_rel") + (("k1",) if fit_k1 else ()) + (("k2",) if fit_k2 else ())
    return PlateSolution(R, a, d, k, f, k1, k2, cov, Je @ cov[:3, :3] @ Je.T, float(np.sqrt(vf)),
                         np.stack([u - pu, v - pv], 1), n, red, chi2, float(stats.chi2.sf(chi2, red)), names)
