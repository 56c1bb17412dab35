"""The pixel-integrated Gaussian centroid fit, compiled: one star at a time, in machine code.

The fit is :func:`~.centroid.fit_windows_lm`'s Levenberg-Marquardt with :mod:`~stellarframe.scenes.gaussian_psf`'s
model (parameters u, v offsets, flux F, background B, width sigma; measure/centroid.py), step for step:
the same start, damping, acceptance, clip and stopping rule, so the two reach the same minimum
(tests/measure/test_gauss_fit_kernel.py compares them star by star). Written by hand, compiled by Numba, because no
library fits a batch of small windows quickly: the batched NumPy form spends its time in ~30 array operations an
iteration over 60-700 stars' 11 x 11 windows (a real photograph's centroids took 12-30 ms of a 30-90 ms solution,
docs/star-path.md "Solve speed"), while the arithmetic of one star's iteration is ~10^4 flops, a few microseconds.

Per pixel the model and its Jacobian are formed on the fly from the two axes' 1-D fractions (each edge's erf
evaluated once, as ``pixel_integrated_gaussian(..., adjacent=True)`` does, and its density by a recurrence along the
axis), so nothing of size (N, 5, P) is stored; a rejected trial step costs only the model, not its Jacobian.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from stellarframe.scenes.small_linear import solve_small

from .kernel_threads import KernelThreads, run_parts

__all__ = ["fit_gaussian_windows"]

_SQRT2 = math.sqrt(2.0)
_INV_SQRT2PI = 1.0 / math.sqrt(2.0 * math.pi)
#: the Levenberg-Marquardt damping a fit starts with, its factors on an accepted / rejected step, and the damping at
#: which a fit gives up: one set for this kernel and centroid.py's fit_windows_lm
LAM_START, LAM_DOWN, LAM_UP, LAM_MAX = 1e-3, 0.3, 10.0, 1e8
#: the edges' |t| (in sigmas) below which their densities follow by recurrence: exp(-30^2 / 2) = 1e-196 keeps every
#: product of the recurrence far from float64's underflow (1e-308) and its ratios below 1e+197 (s >= 0.25 px)
_RECURRENCE_MAX_T = 30.0
#: the pixel sums' floating-point freedom: reassociation lets LLVM vectorise the sums over a window's row,
#: contraction fuses their multiply-adds (18 % of the fit's time on the 13 photographs). No finite-math
#: assumption: a NaN or infinite pixel still propagates as IEEE arithmetic says
_SUM_FASTMATH = ("reassoc", "contract")


@numba.njit(cache=True, nogil=True)
def _axis(c, s, half, E, dE_dc, dE_ds):
    """One axis's pixel fractions of a Gaussian (centre ``c``, width ``s``, px) over the pixels -half..half and
    their derivatives, into E, dE_dc, dE_ds (2 half + 1,): scenes/gaussian_psf.py's formula, edges at i - 1/2.

    The edges are 1 px apart, so the density at edge i + 1 is the one at edge i times a ratio that itself changes
    by the factor exp(-1/s^2) from edge to edge: two exponentials an axis instead of one an edge (the exponentials
    were 45 % of an axis's time, the erfs the rest). The products' rounding grows by an ulp an edge, ~1e-15 of the
    density over a window; where the edges reach |t| >= :data:`_RECURRENCE_MAX_T` the densities would underflow
    before the ratio lifts them again, and each is evaluated directly."""
    s2 = _SQRT2 * s
    e = -half - 0.5
    erf0 = math.erf((e - c) / s2)
    t0 = (e - c) / s
    d = 1.0 / s  # the edges' step in t
    n = 2 * half + 1
    recur = abs(t0) < _RECURRENCE_MAX_T and abs(t0 + n * d) < _RECURRENCE_MAX_T
    p0 = _INV_SQRT2PI * math.exp(-0.5 * t0 * t0)
    # exp(-(t + d)^2 / 2) = exp(-t^2 / 2) * exp(-t d - d^2 / 2), and that ratio times exp(-d^2) is the next one
    ratio = math.exp(-t0 * d - 0.5 * d * d) if recur else 0.0
    ratio_step = math.exp(-d * d) if recur else 0.0
    for i in range(n):
        e = i - half + 0.5
        erf1 = math.erf((e - c) / s2)
        t1 = (e - c) / s
        if recur:
            p1 = p0 * ratio
            ratio *= ratio_step
        else:
            p1 = _INV_SQRT2PI * math.exp(-0.5 * t1 * t1)
        E[i] = 0.5 * erf1 - 0.5 * erf0
        dE_dc[i] = -(p1 - p0) / s
        dE_ds[i] = -(t1 * p1 - t0 * p0) / s
        erf0, t0, p0 = erf1, t1, p1


@numba.njit(cache=True, nogil=True, fastmath=set(_SUM_FASTMATH))
def _chi2(p, data, wb, gain, half, Ex, Ey, dEx, dEy, dsx, dsy):
    """The weighted sum of squares at ``p`` (the axes' fractions are left in the work arrays). The weights are
    centroid.photon_weights': the background's ``wb`` plus the photon noise of the model above the fitted sky."""
    _axis(p[0], p[4], half, Ex, dEx, dsx)
    _axis(p[1], p[4], half, Ey, dEy, dsy)
    size = 2 * half + 1
    c2 = 0.0
    for r in range(size):
        for q in range(size):
            k = r * size + q
            if wb[k] <= 0.0:
                continue
            m = p[2] * Ey[r] * Ex[q] + p[3]
            w = wb[k]
            if gain > 0.0:
                w = 1.0 / (1.0 / wb[k] + max(m - p[3], 0.0) / gain)
            d = data[k] - m
            c2 += w * d * d
    return c2


@numba.njit(cache=True, nogil=True, fastmath=set(_SUM_FASTMATH))
def _normal(p, data, wb, gain, half, npar, Ex, Ey, dEx, dEy, dsx, dsy, A, g):
    """Normal matrix ``J W J^T`` (npar, npar) and gradient ``J W (d - m)`` (npar,) at ``p``, from the axes'
    fractions that :func:`_chi2` left for this ``p``."""
    size = 2 * half + 1
    F = p[2]
    # the sums in scalars, not in A and g: the compiler cannot keep an array's elements in registers across a loop
    # that also reads other arrays (they might alias), so every += was a load and a store
    g0 = g1 = g2 = g3 = g4 = 0.0
    a00 = a10 = a11 = a20 = a21 = a22 = a30 = a31 = a32 = a33 = 0.0
    a40 = a41 = a42 = a43 = a44 = 0.0
    for r in range(size):
        ey, dey, dsy_r = Ey[r], dEy[r], dsy[r]
        for q in range(size):
            k = r * size + q
            if wb[k] <= 0.0:
                continue
            psf = ey * Ex[q]
            m = F * psf + p[3]
            w = wb[k]
            if gain > 0.0:
                w = 1.0 / (1.0 / wb[k] + max(m - p[3], 0.0) / gain)
            j0 = F * ey * dEx[q]
            j1 = F * dey * Ex[q]
            res = w * (data[k] - m)
            wj0, wj1, wp = w * j0, w * j1, w * psf
            g0 += res * j0
            g1 += res * j1
            g2 += res * psf
            g3 += res
            a00 += wj0 * j0
            a10 += wj1 * j0
            a11 += wj1 * j1
            a20 += wp * j0
            a21 += wp * j1
            a22 += wp * psf
            a30 += wj0
            a31 += wj1
            a32 += wp
            a33 += w
            if npar == 5:
                j4 = F * (dsy_r * Ex[q] + ey * dsx[q])
                wj4 = w * j4
                g4 += res * j4
                a40 += wj4 * j0
                a41 += wj4 * j1
                a42 += wj4 * psf
                a43 += wj4
                a44 += wj4 * j4
    g[0], g[1], g[2], g[3] = g0, g1, g2, g3
    A[0, 0], A[1, 0], A[1, 1] = a00, a10, a11
    A[2, 0], A[2, 1], A[2, 2] = a20, a21, a22
    A[3, 0], A[3, 1], A[3, 2], A[3, 3] = a30, a31, a32, a33
    if npar == 5:
        g[4] = g4
        A[4, 0], A[4, 1], A[4, 2], A[4, 3], A[4, 4] = a40, a41, a42, a43, a44
    for a in range(npar):
        for b in range(a):
            A[b, a] = A[a, b]


@numba.njit(cache=True, nogil=True)
def _fit_one(p, data, wb, gain, half, npar, max_iter, centre_tol_sigma, centre_tol_px, A, work, small, pn):
    """One star's fit from ``p`` (5,), in place; its normal matrix at the solution left in ``A`` (npar, npar).
    ``work`` (6, 2 half + 1), ``small`` (npar + 4, npar) and ``pn`` (5,) are scratch. Returns False where a step's
    system was singular (fit_windows_lm's ``failed``; the fit stays at its last accepted point)."""
    Ex, Ey, dEx, dEy, dsx, dsy = work[0], work[1], work[2], work[3], work[4], work[5]
    M = small[:npar]
    g, rhs, step, diag = small[npar], small[npar + 1], small[npar + 2], small[npar + 3]
    lam = LAM_START
    c2 = _chi2(p, data, wb, gain, half, Ex, Ey, dEx, dEy, dsx, dsy)
    _normal(p, data, wb, gain, half, npar, Ex, Ey, dEx, dEy, dsx, dsy, A, g)
    for _ in range(max_iter):
        for a in range(npar):
            diag[a] = max(A[a, a], 1e-30)
            for b in range(npar):
                M[a, b] = A[a, b]
            M[a, a] += lam * diag[a]
            rhs[a] = g[a]
        if not solve_small(M, rhs, step):
            return False
        pn[:] = p
        for a in range(npar):
            pn[a] += step[a]
        pn[4] = min(max(pn[4], 0.25), 3.0 * half)
        pn[0] = min(max(pn[0], -half), half)
        pn[1] = min(max(pn[1], -half), half)
        c2n = _chi2(pn, data, wb, gain, half, Ex, Ey, dEx, dEy, dsx, dsy)
        better = c2n <= c2
        if better:
            p[:] = pn
            c2 = c2n
            _normal(p, data, wb, gain, half, npar, Ex, Ey, dEx, dEy, dsx, dsy, A, g)
            lam *= LAM_DOWN
        else:
            lam *= LAM_UP
        moved = max(abs(step[0]), abs(step[1]))
        tol = max(centre_tol_px, centre_tol_sigma / math.sqrt(max(diag[0], diag[1])))
        if (better and moved < tol) or lam >= LAM_MAX:
            break
    return True


@numba.njit(cache=True, nogil=True)
def _fit_all(p, data, wb, gain, half, npar, max_iter, centre_tol_sigma, centre_tol_px, A, ok):
    work = np.empty((6, 2 * half + 1))
    small = np.empty((npar + 4, npar))
    pn = np.empty(5)
    for i in range(p.shape[0]):
        ok[i] = _fit_one(p[i], data[i], wb[i], gain, half, npar, max_iter, centre_tol_sigma, centre_tol_px, A[i],
                         work, small, pn)


#: a thread's share of a fit is at least this many stars (a part costs ~25 us to hand over; a star ~30 us to fit)
MIN_STARS_PER_THREAD = 8


def fit_gaussian_windows(data, wts_b, p, half: int, npar: int, gain, max_iter: int, centre_tol_sigma: float,
                         centre_tol_px: float, threads: KernelThreads | None = None):
    """Fit every window's pixel-integrated Gaussian.

    Parameters
    ----------
    data, wts_b : ndarray (N, (2 half + 1)^2)
        Window pixels (row-major, rows along v) and the background's inverse variance (0: pixel not used), ADU.
    p : ndarray (N, 5)
        Start (u offset px, v offset px, flux ADU, background ADU, sigma px); updated in place. With ``npar`` 4
        the width stays at its start.
    half : int
        Window half-size, px.
    npar : {4, 5}
        Parameters fitted (the first ``npar`` columns).
    gain : float or None
        e-/ADU for the photon-noise weights (None: the background's noise only).
    max_iter : int
        Iterations per star at most.
    centre_tol_sigma, centre_tol_px : float
        The stopping rule: the centre's step below this fraction of its precision, or below this many pixels.
    threads : KernelThreads, optional
        Fit the stars on these threads, every ``parts``-th star to a thread (the stars come brightest first, and
        a faint star takes more iterations than a bright one: interleaved shares take about as long).

    Returns
    -------
    p (N, 5), A (N, npar, npar), failed (N,)
        The solution, the normal matrix ``J^T W J`` there and where a step's system was singular.
    """
    n = len(p)
    A = np.zeros((n, npar, npar))
    ok = np.ones(n, np.bool_)
    data = np.ascontiguousarray(data, np.float64)
    wts_b = np.ascontiguousarray(wts_b, np.float64)
    g = float(gain) if gain else 0.0

    def share(k, parts):
        # every parts-th star from the k-th: strided views, each star's rows its own
        _fit_all(p[k::parts], data[k::parts], wts_b[k::parts], g, int(half), int(npar), int(max_iter),
                 float(centre_tol_sigma), float(centre_tol_px), A[k::parts], ok[k::parts])

    run_parts(threads, share, n, MIN_STARS_PER_THREAD)
    return p, A, ~ok
