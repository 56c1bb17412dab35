"""Many attitude solutions at once (Monte Carlo): the same Gauss-Newton as
:func:`~.attitude.solve_attitude`, vectorised over trials; no Python loop over trials or stars.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stellarframe.scenes.rotations import FLIP_XY
from .attitude import design_rotvec, euler_jacobian

__all__ = ["BatchSolution", "solve_attitude_batch", "rotvec_matrices", "euler_from_R"]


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


def rotvec_matrices(theta) -> np.ndarray:
    """Rodrigues for a batch of rotation vectors (T, 3) -> (T, 3, 3)."""
    theta = np.asarray(theta, float)
    a = np.linalg.norm(theta, axis=-1)
    K = np.zeros(theta.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -theta[..., 2], theta[..., 1]
    K[..., 1, 0], K[..., 1, 2] = theta[..., 2], -theta[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -theta[..., 1], theta[..., 0]
    small = a < 1e-8
    s = np.where(small, 1.0 - a**2 / 6, np.sin(a) / np.where(small, 1.0, a))
    c = np.where(small, 0.5 - a**2 / 24, (1 - np.cos(a)) / np.where(small, 1.0, a) ** 2)
    return np.eye(3) + s[..., None, None] * K + c[..., None, None] * (K @ K)


def euler_from_R(R) -> np.ndarray:
    """(alpha0, delta0, kappa0) of a batch of R_cam_from_icrs (T, 3, 3) -> (T, 3)."""
    M = FLIP_XY @ np.asarray(R, float)
    b = M[..., 2, :]
    a = np.arctan2(b[..., 1], b[..., 0]) % (2 * np.pi)
    d = np.arcsin(np.clip(b[..., 2], -1, 1))
    k = np.arctan2(M[..., 0, 2], M[..., 1, 2])
    return np.stack([a, d, k], -1)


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
        R = rotvec_matrices(step) @ R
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
    return BatchSolution(R, euler_from_R(R), cov_ap, cov_ap * (chi2 / red)[:, None, None], chi2, red, it)
