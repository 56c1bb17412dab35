"""Many attitude solutions at once (Monte Carlo): the same Gauss-Newton as
:func:`~.attitude.solve_attitude`, vectorised over trials; no Python loop over trials or stars.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stellarframe.scenes.rotations import qian_angles, rotvec_matrix
from .attitude import design_rotvec, euler_jacobian

__all__ = ["BatchSolution", "solve_attitude_batch"]


@dataclass(frozen=True)
class BatchSolution:
    """T solutions. Angles (T, 3) = (alpha0, delta0, kappa0) rad; covariances (T, 3, 3) rad^2."""

    R_cam_from_icrs: np.ndarray
    angles_rad: np.ndarray
    cov_euler_apriori_rad2: np.ndarray
    cov_euler_rad2: np.ndarray
    chi2: np.ndarray
    redundancy: int
    iterations: int


def solve_attitude_batch(directions_icrs, xy_mm, sigma_mm, f_mm: float, R0, *, max_iter: int = 10,
                         tol_rad: float = 1e-13) -> BatchSolution:
    """Solve T attitude problems of n stars each.

    Parameters
    ----------
    directions_icrs : ndarray (T, n, 3) or (n, 3)
        Apparent unit directions (shared across trials when 2-D).
    xy_mm : ndarray (T, n, 2)
        Measured ideal film coordinates (Qian's x, y), mm.
    sigma_mm : float or ndarray (T, n)
        Isotropic standard error of each coordinate, mm.
    R0 : ndarray (3, 3) or (T, 3, 3)
        Starting attitudes.
    """
    xy = np.asarray(xy_mm, float)
    T, n = xy.shape[:2]
    s = np.broadcast_to(np.asarray(directions_icrs, float), (T, n, 3))
    w = np.broadcast_to(1.0 / np.asarray(sigma_mm, float) ** 2, (T, n))
    R = np.array(np.broadcast_to(np.asarray(R0, float), (T, 3, 3)))
    it = 0
    for it in range(1, max_iter + 1):
        X = np.einsum("tij,tnj->tni", R, s)
        pred = f_mm * X[..., :2] / X[..., 2:3]
        r = xy - pred
        A = design_rotvec(X, f_mm)  # (T, n, 2, 3)
        N = np.einsum("tnki,tn,tnkj->tij", A, w, A)
        b = np.einsum("tnki,tn,tnk->ti", A, w, r)
        step = np.linalg.solve(N, b[..., None])[..., 0]
        R = rotvec_matrix(step) @ R
        if np.max(np.linalg.norm(step, axis=-1)) < tol_rad:
            break
    X = np.einsum("tij,tnj->tni", R, s)
    r = xy - f_mm * X[..., :2] / X[..., 2:3]
    A = design_rotvec(X, f_mm)
    N = np.einsum("tnki,tn,tnkj->tij", A, w, A)
    chi2 = np.einsum("tnk,tn,tnk->t", r, w, r)
    red = 2 * n - 3
    J = euler_jacobian(R)
    Ninv = np.linalg.inv(N)
    cov_ap = J @ Ninv @ np.transpose(J, (0, 2, 1))
    return BatchSolution(R, qian_angles(R), cov_ap, cov_ap * (chi2 / red)[:, None, None], chi2, red, it)
