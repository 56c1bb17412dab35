"""The pixel-integrated Gaussian fit's Levenberg-Marquardt iteration, compiled (Numba), one star at a time.

This is :func:`~.centroid.fit_windows_lm` specialised to the model of :mod:`~stellarframe.scenes.gaussian_psf`
(docs/star-path.md, "Centroids"): the same parameters (u, v offsets from the window's centre pixel, flux F,
background B, width sigma; px and ADU), the same weights (the background's inverse variance plus the star's
photon noise at the model, :func:`~.centroid.photon_weights`), the same damping schedule (lambda from 1e-3,
x 0.3 on a step that lowers chi-square, x 10 on one that does not), the same domain (sigma in [0.25, 3 half],
the centre within the window) and the same stopping rule (the centre's step below
:data:`~.centroid.CENTRE_STEP_TOL_SIGMA` of its precision or :data:`~.centroid.CENTRE_STEP_TOL_PX`, lambda at
1e8, or a singular system). The batched NumPy version iterates all stars together and spends its time in
NumPy's per-call overhead on small arrays (40 calls of a few microseconds per iteration, 30 iterations for a
JPEG's stars: 13 ms for 60 stars); here a star's 5 x 5 normal equations are summed over its pixels in one loop
(0.4 ms for the same stars). Numba is used because no library fits many small windows with a model of our own;
tests/measure/test_gaussian_fit.py holds the compiled fit to the NumPy one.

The model per axis is ``E_i = [erf((e_i + 1 - c) / (sqrt2 s)) - erf((e_i - c) / (sqrt2 s))] / 2`` with
``e_i = i - half - 1/2`` (scenes/gaussian_psf.py); ``math.erf`` is the C library's, which agrees with SciPy's
to a few ulp.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["fit_gaussian_windows"]

_SQRT2 = math.sqrt(2.0)
_INV_SQRT2PI = 1.0 / math.sqrt(2.0 * math.pi)


@numba.njit(cache=True, nogil=True)
def _axis(c, s, half, E, dEc, dEs):
    """One axis's pixel fractions ``E`` (S,) and their derivatives in centre and width, in place."""
    s2 = _SQRT2 * s
    size = 2 * half + 1
    e0 = -half - 0.5
    erf_lo = math.erf((e0 - c) / s2)
    t_lo = (e0 - c) / s
    p_lo = _INV_SQRT2PI * math.exp(-0.5 * t_lo * t_lo)
    for i in range(size):
        # the upper edge of pixel i is the lower edge of pixel i + 1: each erf and exp is evaluated once
        t_hi = (e0 + i + 1.0 - c) / s
        erf_hi = math.erf((e0 + i + 1.0 - c) / s2)
        p_hi = _INV_SQRT2PI * math.exp(-0.5 * t_hi * t_hi)
        E[i] = 0.5 * erf_hi - 0.5 * erf_lo
        dEc[i] = -(p_hi - p_lo) / s
        dEs[i] = -(t_hi * p_hi - t_lo * p_lo) / s
        erf_lo, t_lo, p_lo = erf_hi, t_hi, p_hi


@numba.njit(cache=True, nogil=True)
def _model(q, half, npar, Ex, Ey, dx, dy, sx, sy, m, J):
    """Model ``m`` (P,) and Jacobian ``J`` (npar, P) at parameters ``q`` (5,), in place."""
    _axis(q[0], q[4], half, Ex, dx, sx)
    _axis(q[1], q[4], half, Ey, dy, sy)
    size = 2 * half + 1
    F, B = q[2], q[3]
    k = 0
    for r in range(size):
        for c in range(size):
            psf = Ey[r] * Ex[c]
            m[k] = F * psf + B
            J[0, k] = F * Ey[r] * dx[c]
            J[1, k] = F * dy[r] * Ex[c]
            J[2, k] = psf
            J[3, k] = 1.0
            if npar == 5:
                J[4, k] = F * (sy[r] * Ex[c] + Ey[r] * sx[c])
            k += 1


@numba.njit(cache=True, nogil=True)
def _weights(m, B, wb, gain, w):
    """:func:`~.centroid.photon_weights` for one star, in place."""
    for k in range(m.size):
        if gain > 0.0:
            star = max(m[k] - B, 0.0) / gain
            w[k] = 1.0 / (1.0 / wb[k] + star) if wb[k] > 0.0 else 0.0
        else:
            w[k] = wb[k]


@numba.njit(cache=True, nogil=True)
def _chi2(d, m, w):
    acc = 0.0
    for k in range(m.size):
        r = d[k] - m[k]
        acc += w[k] * r * r
    return acc


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _normal(J, w, d, m, npar, A, g):
    """A = J W J^T (npar, npar) and g = J W (d - m) (npar,), in place. Each entry is one sum over the pixels, which
    the compiler may reassociate (vector lanes): only the sums' rounding changes."""
    P = m.size
    for a in range(npar):
        acc = 0.0
        for k in range(P):
            acc += J[a, k] * w[k] * (d[k] - m[k])
        g[a] = acc
        for b in range(a + 1):
            acc = 0.0
            for k in range(P):
                acc += J[a, k] * w[k] * J[b, k]
            A[a, b] = acc
            A[b, a] = acc


@numba.njit(cache=True, nogil=True)
def _solve_in_place(M, b, n):
    """Solve ``M x = b`` for the leading n x n block by Gaussian elimination with partial pivoting (LAPACK's
    dgesv's algorithm; its call cost more than the 5 x 5 elimination itself); ``b`` becomes x, ``M`` is spoilt.
    Returns False for an exactly singular matrix (a zero pivot), as dgesv does."""
    for k in range(n):
        piv = k
        for i in range(k + 1, n):
            if abs(M[i, k]) > abs(M[piv, k]):
                piv = i
        if M[piv, k] == 0.0:
            return False
        if piv != k:
            for j in range(n):
                M[k, j], M[piv, j] = M[piv, j], M[k, j]
            b[k], b[piv] = b[piv], b[k]
        for i in range(k + 1, n):
            f = M[i, k] / M[k, k]
            for j in range(k + 1, n):
                M[i, j] -= f * M[k, j]
            b[i] -= f * b[k]
    for k in range(n - 1, -1, -1):
        acc = b[k]
        for j in range(k + 1, n):
            acc -= M[k, j] * b[j]
        b[k] = acc / M[k, k]
    return True


@numba.njit(cache=True, nogil=True)
def _fit_one(data, wb, q, half, npar, gain, max_iter, tol_sigma, tol_px, cov):
    """One star's Levenberg-Marquardt; ``q`` (5,) is updated in place, ``cov`` (npar, npar) filled. Returns
    whether the covariance is defined (finite, the normal matrix's condition below 1e14, no singular step)."""
    size = 2 * half + 1
    P = size * size
    Ex = np.empty(size); Ey = np.empty(size); dx = np.empty(size); dy = np.empty(size)
    sx = np.empty(size); sy = np.empty(size)
    m = np.empty(P); J = np.empty((npar, P)); w = np.empty(P)
    mn = np.empty(P); Jn = np.empty((npar, P)); wn = np.empty(P)
    A = np.empty((npar, npar)); g = np.empty(npar); Ad = np.empty((npar, npar)); diag = np.empty(npar)
    qn = np.empty(5)
    step = np.empty(npar)
    _model(q, half, npar, Ex, Ey, dx, dy, sx, sy, m, J)
    _weights(m, q[3], wb, gain, w)
    c2 = _chi2(data, m, w)
    lam = 1e-3
    failed = False
    for _ in range(max_iter):
        _normal(J, w, data, m, npar, A, g)
        for a in range(npar):
            diag[a] = max(A[a, a], 1e-30)
            for b in range(npar):
                Ad[a, b] = A[a, b]
            Ad[a, a] += lam * diag[a]
        for a in range(npar):
            step[a] = g[a]
        if not _solve_in_place(Ad, step, npar):
            failed = True
            break
        for a in range(5):
            qn[a] = q[a]
        for a in range(npar):
            qn[a] += step[a]
        qn[4] = min(max(qn[4], 0.25), 3.0 * half)
        qn[0] = min(max(qn[0], -half), half)
        qn[1] = min(max(qn[1], -half), half)
        _model(qn, half, npar, Ex, Ey, dx, dy, sx, sy, mn, Jn)
        _weights(mn, qn[3], wb, gain, wn)
        c2n = _chi2(data, mn, wn)
        better = c2n <= c2
        if better:
            for a in range(5):
                q[a] = qn[a]
            m, mn = mn, m
            J, Jn = Jn, J
            w, wn = wn, w
            c2 = c2n
            lam *= 0.3
        else:
            lam *= 10.0
        moved = max(abs(step[0]), abs(step[1]))
        tol = max(tol_px, tol_sigma / math.sqrt(max(diag[0], diag[1])))
        if (better and moved < tol) or lam >= 1e8:
            break
    _normal(J, w, data, m, npar, A, g)
    if failed:
        return False
    ev = np.linalg.eigvalsh(A)
    lo, hi = abs(ev[0]), abs(ev[0])
    for e in ev:
        lo = min(lo, abs(e))
        hi = max(hi, abs(e))
    if not (lo > 0.0 and hi / lo < 1e14):
        return False
    inv = np.linalg.inv(A)
    for a in range(npar):
        for b in range(npar):
            cov[a, b] = inv[a, b]
    return True


@numba.njit(cache=True, nogil=True)
def _fit_all(data, wts_b, p, half, npar, gain, max_iter, tol_sigma, tol_px, cov, good):
    for i in range(p.shape[0]):
        good[i] = _fit_one(data[i], wts_b[i], p[i], half, npar, gain, max_iter, tol_sigma, tol_px, cov[i])


def fit_gaussian_windows(data: np.ndarray, wts_b: np.ndarray, p: np.ndarray, half: int, npar: int,
                         gain: float | None, max_iter: int, tol_sigma: float, tol_px: float):
    """Fit the pixel-integrated Gaussian to every star's window.

    Parameters
    ----------
    data, wts_b : ndarray (N, P), P = (2 half + 1)^2
        Window pixels (ADU, row-major) and the background's inverse variance (ADU^-2; 0: pixel not used).
    p : ndarray (N, 5)
        Start (u, v offsets in px, F and B in ADU, sigma in px); updated in place.
    half : int
        The window's half-width (px).
    npar : {4, 5}
        5 fits sigma too; 4 holds it at the start.
    gain : float or None
        e-/ADU for the star's photon noise in the weights (None: the background's only).
    max_iter : int
    tol_sigma, tol_px : float
        The stopping rule's fractions of the centre's precision and pixels.

    Returns
    -------
    p, cov (N, npar, npar), good (N,)
        As :func:`~.centroid.fit_windows_lm` returns them.
    """
    n = len(p)
    data = np.ascontiguousarray(data, np.float64)
    wts_b = np.ascontiguousarray(wts_b, np.float64)
    q = np.ascontiguousarray(p, np.float64)
    cov = np.full((n, npar, npar), np.nan)
    good = np.zeros(n, np.bool_)
    if n:
        _fit_all(data, wts_b, q, int(half), int(npar), float(gain or 0.0), int(max_iter), float(tol_sigma),
                 float(tol_px), cov, good)
    if q is not p:
        p[...] = q
    return p, cov, good
