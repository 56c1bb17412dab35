"""The pixel-phase bias of an ePSF's centroids, measured from dithered calibration exposures and removed.

An ePSF and the star positions it is built from are degenerate (Anderson & King 2000, sect. 4): if every
position carries a bias b(phase) that depends on the star's sub-pixel phase, the ePSF built from those
positions is warped so that fitting it returns the same biased positions, a fixed point of the build-refit
iteration. The builder's first positions come from a free-width Gaussian fit, whose phase bias on a defocused
ring is ~10 mpx: the ePSF kept ~4 mpx of it (at SNR 300 that doubled the centroid error over the Cramer-Rao
bound). Nothing within one exposure can see it; dithers can. The same star in two exposures at different
pointings has different phases, so the difference of its two centroids, beyond the smooth map between the
exposures (measure/exposure_pairs.py), is b(phase_2) - b(phase_1) plus noise.

``measure_phase_bias``: per axis, one weighted linear least-squares fit of every observation of every star
that repeats: an unknown place per star, a cubic map per exposure (each against the first of its group), and
the shared bias model (:func:`~.epsf.phase_basis`: the lowest harmonics of an odd function of the phase),
residuals beyond ``CLIP_SIGMA`` dropped, the coefficients' covariance scaled by the fit's variance factor when that exceeds 1.
The coefficients are kept only when they differ from zero at ``PHASE_TEST_ALPHA`` (chi-square of the
coefficient vector): an Airy core's bias is below the estimate's noise (~1 mpx per coefficient from 8
exposures of 144 stars) and correcting it with noise made it worse.

The centroids that measure it come from ePSFs that did not see their stars (alternate exposures build two
half ePSFs, each fits the other half's exposures: out of sample), so a star's own noise in the ePSF does not
enter; the bias of the degenerate warp is the same in the halves and in the whole. Hand-written: no library
fits a phase-dependent centroid bias from dithers.
"""

from __future__ import annotations

import numpy as np
from scipy import special

from .centroid import Centroids
from .epsf import PHASE_HARMONICS, PhaseBias, phase_basis
from .exposure_pairs import map_monomials, match_exposures

__all__ = ["measure_phase_bias", "corrected", "combined", "PHASE_TEST_ALPHA", "CLIP_SIGMA", "PHASE_PAIRS_MIN"]

#: the bias coefficients are kept when their chi-square against zero has p below this
PHASE_TEST_ALPHA = 1e-3
#: displacements beyond this many sigmas are mismatches or blends
CLIP_SIGMA = 5.0
#: fewer matched displacements than this per axis: no bias is measured
PHASE_PAIRS_MIN = 60


def _axis_fit(groups: list, axis: int) -> tuple[np.ndarray, np.ndarray, float, int]:
    """(coefficients, covariance, chi2 against zero, observations used) of the bias along ``axis``.

    Every observation is its own row: exposure e of star s at ``X_s + P_e(x_s) + B(phase) c``, with X_s the
    star's place in its group's first exposure (an unknown per star), P_e the cubic map of exposure e (none
    for the first) evaluated at the star's measured place there, and c the shared bias coefficients; each
    observation's noise is its own, so the rows are independent (pairs against a common exposure are not:
    their shared noise made the test claim a bias in 5 % of bias-free draws at p < 0.01)."""
    K2 = 2 * PHASE_HARMONICS
    npoly = map_monomials(np.zeros((3, 2))).shape[1]
    along, across = (0, 1) if axis == 0 else (1, 0)
    blocks = []  # per group: (ref centroids, [(exposure centroids, ia, ib), ...], stars used)
    n_star = n_map = 0
    for ref, others in groups:
        blocks.append((ref, others, n_star, n_map))
        n_star += len(np.unique(np.concatenate([ia for _, ia, _ in others])))
        n_map += len(others)
    rows = sum(len(np.unique(np.concatenate([ia for _, ia, _ in others]))) + sum(len(ia) for _, ia, _ in others)
               for _, others in groups)
    A = np.zeros((rows, n_star + npoly * n_map + K2))
    y = np.zeros(rows)
    var = np.zeros(rows)
    r0 = 0

    def put(c: Centroids, idx: np.ndarray, star_col: np.ndarray, map_col: int | None, ref_pos: np.ndarray):
        nonlocal r0
        n = len(idx)
        rr = np.arange(r0, r0 + n)
        A[rr, star_col] = 1.0
        if map_col is not None:
            A[r0:r0 + n, map_col:map_col + npoly] = map_monomials(ref_pos)
        ph = (c.u_px[idx] - np.rint(c.u_px[idx]), c.v_px[idx] - np.rint(c.v_px[idx]))
        A[r0:r0 + n, -K2:] = phase_basis(ph[along], ph[across])
        y[r0:r0 + n] = (c.u_px if axis == 0 else c.v_px)[idx]
        var[r0:r0 + n] = c.cov_px2[idx, axis, axis]
        r0 += n

    for ref, others, s0, m0 in blocks:
        stars = np.unique(np.concatenate([ia for _, ia, _ in others]))
        col = {int(i): s0 + k for k, i in enumerate(stars)}
        ref_pos = np.c_[ref.u_px, ref.v_px]
        put(ref, stars, np.array([col[int(i)] for i in stars]), None, ref_pos[stars])
        for k, (c, ia, ib) in enumerate(others):
            put(c, ib, np.array([col[int(i)] for i in ia]), n_star + npoly * (m0 + k), ref_pos[ia])
    keep = np.isfinite(y) & np.isfinite(var) & (var > 0)
    # each row's star: its one unit entry among the first n_star columns
    sid = np.argmax(A[:, :n_star] != 0, axis=1)
    B = A[:, n_star:]  # the maps' and the bias's columns
    wt = 1.0 / np.where(var > 0, var, np.inf)

    def solve(keep):
        """The weighted fit with every star's place eliminated (Frisch-Waugh-Lovell: within each star, the rows
        less their weighted mean): the same estimate and the same covariance of the other parameters as the
        whole design, whose per-star columns made it a dense (rows x stars) least squares of ~1 min at 32
        exposures instead of a (rows x maps) one. Returns the other parameters, the stars' places and the
        reduced normal matrix."""
        wk = np.where(keep, wt, 0.0)
        sw = np.bincount(sid, wk, minlength=n_star)
        sw_safe = np.where(sw > 0, sw, 1.0)
        mean_y = np.bincount(sid, wk * np.where(keep, y, 0.0), minlength=n_star) / sw_safe
        Bk = np.where(keep[:, None], B, 0.0)  # a row left out may hold NaN (0 x NaN would reach its star's mean)
        mean_B = np.stack([np.bincount(sid, wk * Bk[:, j], minlength=n_star) for j in range(B.shape[1])], 1) / sw_safe[:, None]
        sq = np.sqrt(wk[keep])
        Bw = (B[keep] - mean_B[sid[keep]]) * sq[:, None]
        yw = (y[keep] - mean_y[sid[keep]]) * sq
        # the normal equations: the columns are polynomials of coordinates normalised to +-0.5 and sines, well
        # conditioned, and (rows x maps) SVDs took 3 s each at 32 exposures
        N = Bw.T @ Bw
        xb = np.linalg.lstsq(N, Bw.T @ yw, rcond=None)[0]
        places = mean_y - mean_B @ xb
        return xb, places, N

    for _ in range(5):
        xb, places, _N = solve(keep)
        z = np.abs(y - places[sid] - B @ xb) / np.sqrt(np.where(var > 0, var, np.inf))
        nk = keep & (z < CLIP_SIGMA)
        if np.array_equal(nk, keep):
            break
        keep = nk
    xb, places, N = solve(keep)
    res = (y[keep] - places[sid[keep]] - B[keep] @ xb) * np.sqrt(wt[keep])
    dof = max(int(keep.sum()) - A.shape[1], 1)
    # a fit worse than its weights (the ePSF's noise, which the stated variances leave out) widens the
    # coefficients' covariance; a better one does not narrow it
    C = np.linalg.pinv(N)[-K2:, -K2:] * max(1.0, float(res @ res) / dof)
    c = xb[-K2:]
    return c, C, float(c @ np.linalg.solve(C, c)), int(keep.sum())


def measure_phase_bias(groups: list[list[tuple[Centroids, np.ndarray]]]) -> PhaseBias | None:
    """The pixel-phase bias from groups of exposures (each a list of (centroids, usable stars) of exposures
    fitted with one ePSF that did not see them); each exposure is matched to its group's first. None when
    too few stars repeat."""
    fitted = []
    n_obs = 0
    for g in groups:
        if len(g) < 2:
            continue
        ref, ok_ref = g[0]
        others = []
        for c, ok in g[1:]:
            ia, ib = match_exposures(ref, c, ok_ref, ok)
            if len(ia) > 2 * map_monomials(np.zeros((3, 2))).shape[1]:
                others.append((c, ia, ib))
                n_obs += len(ia)
        if others:
            fitted.append((ref, others))
    if n_obs < PHASE_PAIRS_MIN:
        return None
    fits = [_axis_fit(fitted, axis) for axis in (0, 1)]
    K2 = 2 * PHASE_HARMONICS
    pvalues = tuple(float(special.chdtrc(K2, chi2)) for _, _, chi2, _ in fits)
    coefs = tuple(c if p < PHASE_TEST_ALPHA else np.zeros(K2) for (c, _, _, _), p in zip(fits, pvalues))
    return PhaseBias(coefs, tuple(C for _, C, _, _ in fits), tuple(f[2] for f in fits), pvalues,
                     min(f[3] for f in fits))


def corrected(c: Centroids, bias: PhaseBias | None) -> Centroids:
    """Centroids with a phase bias taken off (the measurement's next round works on these)."""
    import dataclasses

    if bias is None:
        return c
    bu, bv, _ = bias.bias_px(c.u_px, c.v_px)
    return dataclasses.replace(c, u_px=c.u_px - bu, v_px=c.v_px - bv)


def combined(first: PhaseBias | None, second: PhaseBias | None) -> PhaseBias | None:
    """The bias of ``first`` with a second round's, measured on centroids ``first`` corrected: the coefficients
    add; the covariance and the test stay the first's (the estimate), the second's p-values are the residual
    test."""
    import dataclasses

    if first is None or second is None:
        return first or second
    return dataclasses.replace(first, coefficients_px=tuple(np.asarray(a) + np.asarray(b) for a, b in
                                                            zip(first.coefficients_px, second.coefficients_px)),
                               residual_pvalue=second.pvalue)
