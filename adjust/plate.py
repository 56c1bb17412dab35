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

import cv2
import numpy as np
from scipy import optimize, stats

from stellarframe.scenes.rotations import attitude_from_R_cam_from_icrs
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


def _left_jacobian(phi) -> np.ndarray:
    """SO(3)'s left Jacobian J_l(phi) (3, 3): exp([phi + d]x) = exp([J_l d]x) exp([phi]x) to first order in d."""
    theta = float(np.linalg.norm(phi))
    K = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if theta < 1e-6:  # series: the closed form's coefficients lose their digits to cancellation
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return np.eye(3) + (1 - np.cos(theta)) / theta**2 * K + (theta - np.sin(theta)) / theta**3 * (K @ K)


def plate_jacobian(R, dirs, f_px, k1, k2, rotvec, f0_px, fit_k1, fit_k2) -> np.ndarray:
    """d(u, v)/d(parameters) of :func:`project_plate` (n, 2, n_par) for :func:`solve_plate`'s parameters:
    the rotation vector ``rotvec`` left of the reference attitude, f_rel (f = f0 (1 + f_rel)), k1, k2."""
    X = dirs @ R.T
    inv_z = 1.0 / X[:, 2]
    xn, yn = X[:, 0] * inv_z, X[:, 1] * inv_z
    r2 = xn * xn + yn * yn
    s = 1 + k1 * r2 + k2 * r2 * r2
    g = 2 * (k1 + 2 * k2 * r2)                      # ds/dxn = g xn, ds/dyn = g yn
    d_norm = np.empty((len(X), 2, 2))                # d(u, v)/d(xn, yn)
    d_norm[:, 0, 0] = f_px * (s + g * xn * xn)
    d_norm[:, 0, 1] = d_norm[:, 1, 0] = f_px * g * xn * yn
    d_norm[:, 1, 1] = f_px * (s + g * yn * yn)
    d_cam = np.zeros((len(X), 2, 3))                 # d(xn, yn)/dX
    d_cam[:, 0, 0] = d_cam[:, 1, 1] = inv_z
    d_cam[:, 0, 2] = -xn * inv_z
    d_cam[:, 1, 2] = -yn * inv_z
    # dX/d(rotvec) = -[X]x J_l(rotvec)
    skew = np.zeros((len(X), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -X[:, 2], X[:, 1], -X[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = X[:, 2], -X[:, 1], X[:, 0]
    d_rot = -np.einsum("nab,nbc,cd->nad", d_norm @ d_cam, skew, _left_jacobian(np.asarray(rotvec, float)))
    cols = [d_rot, (f0_px * s)[:, None, None] * np.stack([xn, yn], 1)[:, :, None]]
    if fit_k1:
        cols.append((f_px * r2)[:, None, None] * np.stack([xn, yn], 1)[:, :, None])
    if fit_k2:
        cols.append((f_px * r2 * r2)[:, None, None] * np.stack([xn, yn], 1)[:, :, None])
    return np.concatenate(cols, axis=2)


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
        # OpenCV's Rodrigues: the same active rotation as rotvec_matrix, 10x faster for one vector (a real
        # image's plate solution evaluates it ~100 times)
        return cv2.Rodrigues(np.ascontiguousarray(p[:3]))[0] @ R0, f0 * (1 + p[3]), k1, k2

    def resid(p):
        R, f, k1, k2 = unpack(p)
        pu, pv = project_plate(R, dirs, f, k1, k2, cx, cy)
        r = np.stack([u - pu, v - pv], 1)
        return np.einsum("nji,nj->ni", L, r).ravel()

    def jac(p):
        R, f, k1, k2 = unpack(p)
        d_pix = plate_jacobian(R, dirs, f, k1, k2, p[:3], f0, fit_k1, fit_k2)
        return -np.einsum("nji,njk->nik", L, d_pix).reshape(2 * n, npar)

    p0 = np.zeros(npar)
    # the analytic Jacobian: SciPy's finite differences took 80 % of a real image's plate solution
    # the robust pass only has to reach the basin (tolerances 1e-5): the LM pass after it converges to 1e-8
    first = optimize.least_squares(resid, p0, jac=jac, loss="soft_l1", f_scale=3.0, method="trf", x_scale="jac",
                                   ftol=1e-5, xtol=1e-5)
    sol = optimize.least_squares(resid, first.x, jac=jac, method="lm", x_scale="jac")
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
