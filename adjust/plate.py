"""Plate solution of a real image: attitude with focal length and radial distortion.

For an image with no camera calibration the model is the canonical projection with
``u = cx + f x_n (1 + k1 r^2 + k2 r^4)`` (x_n = X/Z, r^2 = x_n^2 + y_n^2, principal point at the
image centre), solved by Levenberg-Marquardt (:func:`levenberg_marquardt`) on the pixel residuals
weighted by each star's centroid covariance, with a robust-loss (soft-L1) first pass that
identification errors cannot dominate. The rotation is a rotation vector on a reference attitude
(no gimbal lock), converted to (alpha0, delta0, kappa0) with the analytic Euler Jacobian; the
covariance is ``(J^T W J)^-1`` scaled by the a-posteriori variance factor (Qian eq. 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import stats

from stellarframe.scenes.rotations import attitude_from_R_cam_from_icrs
from .attitude import AttitudeError, euler_jacobian

__all__ = ["PlateSolution", "solve_plate", "project_plate", "levenberg_marquardt"]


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
    # d(u, v)/d(xn, yn) @ d(xn, yn)/dX, row by row: M (n, 2, 3)
    M = np.empty((len(X), 2, 3))
    a, b = f_px * (s + g * xn * xn), f_px * g * xn * yn
    c = f_px * (s + g * yn * yn)
    M[:, 0, 0], M[:, 0, 1], M[:, 0, 2] = a * inv_z, b * inv_z, -(a * xn + b * yn) * inv_z
    M[:, 1, 0], M[:, 1, 1], M[:, 1, 2] = b * inv_z, c * inv_z, -(b * xn + c * yn) * inv_z
    # dX/d(rotvec) = -[X]x J_l(rotvec), and m^T (-[X]x) = (X x m)^T for each row m of M
    x0, x1, x2 = X[:, 0, None], X[:, 1, None], X[:, 2, None]
    cr = np.empty((len(X), 2, 3))
    cr[:, :, 0] = x1 * M[:, :, 2] - x2 * M[:, :, 1]
    cr[:, :, 1] = x2 * M[:, :, 0] - x0 * M[:, :, 2]
    cr[:, :, 2] = x0 * M[:, :, 1] - x1 * M[:, :, 0]
    J = np.empty((len(X), 2, 4 + int(fit_k1) + int(fit_k2)))
    J[:, :, :3] = cr @ _left_jacobian(np.asarray(rotvec, float))
    xy = np.stack([xn, yn], 1)
    J[:, :, 3] = (f0_px * s)[:, None] * xy
    if fit_k1:
        J[:, :, 4] = (f_px * r2)[:, None] * xy
    if fit_k2:
        J[:, :, 4 + int(fit_k1)] = (f_px * r2 * r2)[:, None] * xy
    return J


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


def levenberg_marquardt(resid, jac, p0, *, robust: bool, step_tol_sigma: float, max_iter: int = MAX_ITERATIONS):
    """Minimise ``sum(rho(r_i^2))`` over p for whitened residuals ``r = resid(p)`` (m,) with Jacobian ``jac(p)``
    (m, n): Levenberg-Marquardt with Marquardt's diagonal scaling; ``robust`` uses the soft-L1 loss
    ``rho(z) = 2 c^2 (sqrt(1 + z / c^2) - 1)`` (c = :data:`ROBUST_SCALE`) by iteratively reweighted least squares
    (weights ``rho'(z) = 1 / sqrt(1 + z / c^2)``), otherwise least squares.

    Returns (p, r, J) at the solution. Written here rather than calling ``scipy.optimize.least_squares``: the plate
    problem has 4-6 unknowns and 40-400 residuals, where SciPy's per-iteration bookkeeping in Python (its trust
    region, its robust loss's rescaling) outweighs the arithmetic: its robust TRF pass and LM pass took 2.7x as long
    on a 52-star plate as these two (11-12 ms against 4-5 ms a solution, on the 2-core machine while it was busy);
    the minimum is the same (tests/adjust/test_plate.py compares the two)."""
    p = np.array(p0, float)
    c2 = ROBUST_SCALE**2

    def cost(r):
        if robust:
            return float(2 * c2 * np.sum(np.sqrt(1 + r * r / c2) - 1))
        return float(r @ r)

    r = resid(p)
    c = cost(r)
    lam = 1e-3
    for _ in range(max_iter):
        J = jac(p)
        JW = J / np.sqrt(1 + r * r / c2)[:, None] if robust else J
        A = JW.T @ J
        g = JW.T @ r
        d = np.maximum(np.diag(A), 1e-300)
        while True:
            try:
                step = -np.linalg.solve(A + lam * np.diag(d), g)
            except np.linalg.LinAlgError:
                step = None
            if step is not None:
                pn = p + step
                rn = resid(pn)
                cn = cost(rn)
                if cn <= c:
                    break
            lam *= 10.0
            if lam > 1e12:  # no step lowers the cost: p is the minimum to the arithmetic's precision
                return p, r, J
        p, r, c = pn, rn, cn
        lam = max(lam * 0.3, 1e-12)
        if np.all(np.abs(step) * np.sqrt(d) <= step_tol_sigma):
            break
    return p, r, jac(p)


def solve_plate(dirs, u, v, cov_px2, cx: float, cy: float, f0: float, R0, *, fit_k1: bool = True,
                fit_k2: bool = False, robust_start: bool = True) -> PlateSolution:
    """Least-squares attitude, focal length and radial distortion from identified stars.

    ``robust_start``: reach the least-squares basin by a soft-L1 pass first (a start from lost-in-space, where a
    misidentified star may sit far out); False starts the least-squares pass at ``R0``, ``f0`` directly (a start
    that is already a plate solution of nearly the same stars). Both end at the same least-squares minimum."""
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
    # the analytic Jacobian (finite differences took 80 % of a real image's plate solution); the robust pass only
    # has to reach the basin, the least-squares pass after it converges
    if robust_start:
        p0, _, _ = levenberg_marquardt(resid, jac, p0, robust=True, step_tol_sigma=STEP_TOL_SIGMA_ROBUST)
    x, fun, J = levenberg_marquardt(resid, jac, p0, robust=False, step_tol_sigma=STEP_TOL_SIGMA)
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
                         np.stack([u - pu, v - pv], 1), n, red, chi2, float(stats.chi2.sf(chi2, red)), names)
