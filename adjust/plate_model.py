"""The plate model's whitened residuals and Jacobian, compiled (adjust/plate.py's least squares evaluates them).

The model is ``u = cx + f x_n (1 + k1 r^2 + k2 r^4)`` for x_n = X/Z, X = R d (adjust/plate.py); its parameters are
the rotation vector left of a reference attitude, f_rel (f = f0 (1 + f_rel)), k1 and k2. The residuals are whitened
by each star's ``L`` (W = L L^T, the inverse centroid covariance): r_w = L^T (measured - model).

The fit itself (:func:`fit_plate`) is Levenberg-Marquardt with Marquardt's diagonal scaling, with an optional
soft-L1 loss by iteratively reweighted least squares, compiled around the model.

Written by hand and compiled by Numba because the plate fit evaluates the model ~50 times a real image's solution
on 20-400 stars, where NumPy's ~40 small array operations an evaluation (0.1-0.15 ms) were most of the fit's time
and the arithmetic is a few microseconds; the Levenberg-Marquardt loop around it, written in NumPy, still cost ~15
small array operations an iteration, 1.0-1.3 ms of a solution's two fits (docs/star-path.md "Solve speed").
SciPy's ``least_squares`` is a general trust-region solver whose per-iteration bookkeeping is Python: its robust
TRF pass and LM pass took 2.7x as long on a 52-star plate as the NumPy loop. tests/adjust/test_plate.py checks the
Jacobian against finite differences of the projection and the fit's minimum against ``least_squares``'.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from stellarframe.scenes.small_linear import solve_small

__all__ = ["plate_residuals", "fit_plate"]

#: the damping a fit starts with, its factors after an accepted / a rejected step, its floor, and the damping beyond
#: which no step lowers the cost (the start is then the minimum to the arithmetic's precision)
LAM_START, LAM_DOWN, LAM_UP, LAM_MIN, LAM_GIVE_UP = 1e-3, 0.3, 10.0, 1e-12, 1e12


@numba.njit(cache=True)
def _skew(phi):
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2] = -phi[2], phi[1]
    K[1, 0], K[1, 2] = phi[2], -phi[0]
    K[2, 0], K[2, 1] = -phi[1], phi[0]
    return K


@numba.njit(cache=True)
def _rotvec_matrix(phi):
    """The active rotation of rotation vector ``phi`` (3,): scenes/rotations.py ``rotvec_matrix``'s Rodrigues
    formula, here to be called inside the compiled model."""
    theta = math.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    R = np.eye(3)
    if theta == 0.0:
        return R
    K = _skew(phi) / theta
    return R + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


@numba.njit(cache=True)
def _left_jacobian(phi):
    """SO(3)'s left Jacobian J_l(phi) (3, 3): exp([phi + d]x) = exp([J_l d]x) exp([phi]x) to first order in d."""
    theta = math.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    K = _skew(phi)
    if theta < 1e-6:  # series: the closed form's coefficients lose their digits to cancellation
        return np.eye(3) + 0.5 * K + (K @ K) / 6.0
    return np.eye(3) + (1 - math.cos(theta)) / theta**2 * K + (theta - math.sin(theta)) / theta**3 * (K @ K)


@numba.njit(cache=True)
def _plate(p, R0, dirs, f0, cx, cy, fit_k1, fit_k2, u, v, L, want_jac):
    n = dirs.shape[0]
    npar = 4 + int(fit_k1) + int(fit_k2)
    R = _rotvec_matrix(p[:3]) @ R0
    f = f0 * (1.0 + p[3])
    k1 = p[4] if fit_k1 else 0.0
    k2 = p[4 + int(fit_k1)] if fit_k2 else 0.0
    Jl = _left_jacobian(p[:3]) if want_jac else np.eye(3)
    r = np.empty(2 * n)
    J = np.zeros((2 * n, npar)) if want_jac else np.zeros((0, npar))
    dpix = np.empty((2, npar))
    for i in range(n):
        x0 = R[0, 0] * dirs[i, 0] + R[0, 1] * dirs[i, 1] + R[0, 2] * dirs[i, 2]
        x1 = R[1, 0] * dirs[i, 0] + R[1, 1] * dirs[i, 1] + R[1, 2] * dirs[i, 2]
        x2 = R[2, 0] * dirs[i, 0] + R[2, 1] * dirs[i, 1] + R[2, 2] * dirs[i, 2]
        inv_z = 1.0 / x2
        xn, yn = x0 * inv_z, x1 * inv_z
        r2 = xn * xn + yn * yn
        s = 1.0 + k1 * r2 + k2 * r2 * r2
        eu = u[i] - (cx + f * xn * s)
        ev = v[i] - (cy + f * yn * s)
        # whitened: L^T e
        r[2 * i] = L[i, 0, 0] * eu + L[i, 1, 0] * ev
        r[2 * i + 1] = L[i, 0, 1] * eu + L[i, 1, 1] * ev
        if not want_jac:
            continue
        g = 2.0 * (k1 + 2.0 * k2 * r2)                      # ds/dxn = g xn, ds/dyn = g yn
        # d(u, v)/d(xn, yn) @ d(xn, yn)/dX, row by row: M (2, 3)
        a, b, c = f * (s + g * xn * xn), f * g * xn * yn, f * (s + g * yn * yn)
        m00, m01, m02 = a * inv_z, b * inv_z, -(a * xn + b * yn) * inv_z
        m10, m11, m12 = b * inv_z, c * inv_z, -(b * xn + c * yn) * inv_z
        # dX/d(rotvec) = -[X]x J_l(rotvec), and m^T (-[X]x) = (X x m)^T for each row m of M
        c00, c01, c02 = x1 * m02 - x2 * m01, x2 * m00 - x0 * m02, x0 * m01 - x1 * m00
        c10, c11, c12 = x1 * m12 - x2 * m11, x2 * m10 - x0 * m12, x0 * m11 - x1 * m10
        for k in range(3):
            dpix[0, k] = c00 * Jl[0, k] + c01 * Jl[1, k] + c02 * Jl[2, k]
            dpix[1, k] = c10 * Jl[0, k] + c11 * Jl[1, k] + c12 * Jl[2, k]
        dpix[0, 3], dpix[1, 3] = f0 * s * xn, f0 * s * yn
        if fit_k1:
            dpix[0, 4], dpix[1, 4] = f * r2 * xn, f * r2 * yn
        if fit_k2:
            q = 4 + int(fit_k1)
            dpix[0, q], dpix[1, q] = f * r2 * r2 * xn, f * r2 * r2 * yn
        # the residual is measured - model: its Jacobian is -L^T d(pixel)
        for k in range(npar):
            J[2 * i, k] = -(L[i, 0, 0] * dpix[0, k] + L[i, 1, 0] * dpix[1, k])
            J[2 * i + 1, k] = -(L[i, 0, 1] * dpix[0, k] + L[i, 1, 1] * dpix[1, k])
    return r, J


def plate_residuals(p, R0, dirs, f0_px: float, cx: float, cy: float, fit_k1: bool, fit_k2: bool, u, v, L,
                    jacobian: bool):
    """Whitened residuals and, with ``jacobian``, their Jacobian.

    Parameters
    ----------
    p : ndarray (4 + fit_k1 + fit_k2,)
        Rotation vector left of ``R0`` (rad, 3), f_rel, then k1 and k2 where fitted.
    R0 : ndarray (3, 3)
        The reference attitude (camera from ICRS).
    dirs : ndarray (n, 3)
        Unit directions of the stars (ICRS).
    f0_px, cx, cy : float
        Reference focal length and principal point, px.
    u, v : ndarray (n,)
        Measured pixels.
    L : ndarray (n, 2, 2)
        Each star's whitening factor (W = L L^T, px^-1).

    Returns
    -------
    r : ndarray (2 n,)
        L^T (measured - model), interleaved (u, v) per star, in sigmas.
    J : ndarray (2 n, n_par), or (0, n_par) without ``jacobian``
        dr/dp.
    """
    return _plate(np.asarray(p, np.float64), np.ascontiguousarray(R0, np.float64), dirs, float(f0_px), float(cx),
                  float(cy), bool(fit_k1), bool(fit_k2), u, v, L, bool(jacobian))


@numba.njit(cache=True, nogil=True)
def _cost(r, robust, c2):
    """sum(rho(r_i^2)): soft-L1 ``2 c^2 (sqrt(1 + r^2 / c^2) - 1)`` or least squares."""
    acc = 0.0
    if robust:
        for x in r:
            acc += math.sqrt(1.0 + x * x / c2) - 1.0
        return 2.0 * c2 * acc
    for x in r:
        acc += x * x
    return acc


@numba.njit(cache=True, nogil=True)
def _fit(p0, R0, dirs, f0, cx, cy, fit_k1, fit_k2, u, v, L, robust, c2, step_tol, max_iter):
    npar = p0.size
    p = p0.copy()
    r, J = _plate(p, R0, dirs, f0, cx, cy, fit_k1, fit_k2, u, v, L, False)
    c = _cost(r, robust, c2)
    lam = LAM_START
    A = np.empty((npar, npar))
    g = np.empty(npar)
    d = np.empty(npar)
    M = np.empty((npar, npar))
    rhs = np.empty(npar)
    step = np.empty(npar)
    pn, rn, cn = p.copy(), r, c
    for _ in range(max_iter):
        r, J = _plate(p, R0, dirs, f0, cx, cy, fit_k1, fit_k2, u, v, L, True)
        # the normal equations J^T W J, J^T W r with the robust loss's weights W = rho'(r^2) = 1 / sqrt(1 + r^2 / c^2)
        A[:, :] = 0.0
        g[:] = 0.0
        for i in range(r.size):
            w = 1.0 / math.sqrt(1.0 + r[i] * r[i] / c2) if robust else 1.0
            for a in range(npar):
                ja = J[i, a] * w
                g[a] += ja * r[i]
                for b in range(npar):
                    A[a, b] += ja * J[i, b]
        for a in range(npar):
            d[a] = max(A[a, a], 1e-300)
        while True:
            for a in range(npar):
                for b in range(npar):
                    M[a, b] = A[a, b]
                M[a, a] += lam * d[a]
                rhs[a] = -g[a]
            if solve_small(M, rhs, step):
                pn = p + step
                rn = _plate(pn, R0, dirs, f0, cx, cy, fit_k1, fit_k2, u, v, L, False)[0]
                cn = _cost(rn, robust, c2)
                if cn <= c:
                    break
            lam *= LAM_UP
            if lam > LAM_GIVE_UP:
                return p, r, J
        p, r, c = pn, rn, cn
        lam = max(lam * LAM_DOWN, LAM_MIN)
        done = True
        for a in range(npar):
            done = done and abs(step[a]) * math.sqrt(d[a]) <= step_tol
        if done:
            break
    r, J = _plate(p, R0, dirs, f0, cx, cy, fit_k1, fit_k2, u, v, L, True)
    return p, r, J


def fit_plate(p0, R0, dirs, f0_px: float, cx: float, cy: float, fit_k1: bool, fit_k2: bool, u, v, L, *,
              robust: bool, robust_scale: float, step_tol_sigma: float, max_iter: int):
    """Minimise ``sum(rho(r_i^2))`` over the plate parameters for the whitened residuals of
    :func:`plate_residuals`: Levenberg-Marquardt with Marquardt's diagonal scaling; ``robust`` uses the soft-L1 loss
    ``rho(z) = 2 c^2 (sqrt(1 + z / c^2) - 1)`` (c = ``robust_scale``, sigmas) by iteratively reweighted least
    squares, otherwise least squares.

    Parameters
    ----------
    p0 : ndarray (4 + fit_k1 + fit_k2,)
        The start (rotation vector left of ``R0``, f_rel, k1, k2 as in :func:`plate_residuals`).
    R0, dirs, f0_px, cx, cy, fit_k1, fit_k2, u, v, L
        As in :func:`plate_residuals`.
    step_tol_sigma : float
        Stop when every parameter's step is below this fraction of its precision (``|step| sqrt(A_kk)``).
    max_iter : int
        Iterations (Jacobians) at most.

    Returns
    -------
    p (n_par,), r (2 n,), J (2 n, n_par)
        The solution and its residuals and Jacobian.
    """
    return _fit(np.asarray(p0, np.float64), np.ascontiguousarray(R0, np.float64), dirs, float(f0_px), float(cx),
                float(cy), bool(fit_k1), bool(fit_k2), u, v, L, bool(robust), float(robust_scale) ** 2,
                float(step_tol_sigma), int(max_iter))
