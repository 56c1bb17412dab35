"""The combined (Gauss-Helmert) least-squares model with constrained parameters: GOPSS 3.3.

Conditions ``F(l, x) = 0`` between observations l (covariance Sigma_l) and parameters x, linearised
as ``A v + B delta + E = 0`` (GOPSS eq. 3.15-3.18); parameters may be *constrained* to prior estimates
with their covariance (eq. 3.19-3.22: a prior is a pseudo-observation ``x_prior = x + v_x``). The
solution minimises ``v' Sigma^-1 v`` (eq. 3.29-3.35): with ``W = (A Sigma_l A')^-1`` per condition
block, the normal equations are ``N delta = -C``, ``N = sum B' W B + W_prior``, ``C = sum B' W E +
W_prior (x - x_prior)`` (eq. 3.38-3.39, 3.48-3.49).

Parameters come in two groups, as in GOPSS 3.3.3.2: *global* ones (cameras, orbit, camera constants)
and *points* (ground points, 3 each). A condition block touches the global parameters and at most
one point, so the point block of N is block diagonal (3 x 3 per point) and is eliminated by the
Schur complement (eq. 3.51-3.63):

    M_dot = [(N_dot + W_dot) - N_bar (N_bar_bar + W_bar)^-1 N_bar']^-1          (3.58)
    delta_dot = -M_dot [C_dot - Q C_bar],  Q = N_bar (N_bar_bar + W_bar)^-1      (3.61-3.62)
    delta_bar_i = -(N_bar_bar + W_bar)_i^-1 (C_bar_i + N_bar_i' delta_dot)        (3.63)

and the covariances follow (eq. 3.64-3.65): ``Q_dot = M_dot``, ``Q_i = (N+W)_i^-1 + (N+W)_i^-1
N_bar_i' M_dot N_bar_i (N+W)_i^-1``. :func:`solve` iterates (relinearising at the updated
parameters and, for A != I, at the adjusted observations) until the corrections vanish.

Redundancy = conditions + constrained scalars - unknowns (GOPSS: the constraints count, the
observations do not); the a-posteriori variance factor ``s0^2 = (v' Sigma^-1 v) / r`` is tested with
``r s0^2 ~ chi^2(r)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy import stats

from stellarframe.scenes.errors import StellarframeInputError

__all__ = ["ConditionBlock", "Prior", "Solution", "solve", "normal_step", "check_covariance", "group_covariances"]


@dataclass
class ConditionBlock:
    """One group of conditions F(l, x) = 0 that share an observation vector.

    ``evaluate(l, x_global, x_point)`` returns ``(F (m,), A (m, n_l), B_global (m, n1), B_point (m, 3) or None)``.
    ``point``: index of the ground point it involves, or None.
    """

    l_obs: np.ndarray
    cov_l: np.ndarray
    evaluate: Callable | None = None
    point: int | None = None
    name: str = ""


@dataclass
class Prior:
    """A constraint of some global parameters (``index``) or of one point to a prior estimate."""

    mean: np.ndarray
    cov: np.ndarray
    index: np.ndarray | None = None   # global parameter indices
    point: int | None = None          # or a whole point (3)
    name: str = ""


@dataclass
class Solution:
    x_global: np.ndarray
    points: np.ndarray                 # (n_points, 3)
    cov_global: np.ndarray             # a-priori (sigma0 = 1) covariance
    cov_points: np.ndarray             # (n_points, 3, 3)
    cov_global_points: np.ndarray | None  # (n1, n_points, 3) cross covariances
    sigma0_sq: float
    redundancy: int
    chi2_pvalue: float
    iterations: int
    residuals: list = field(default_factory=list)  # per condition block: v (observation corrections)


def check_covariance(cov: np.ndarray, what: str) -> np.ndarray:
    """A symmetric positive-definite covariance, or a clear error naming it."""
    c = np.atleast_2d(np.asarray(cov, float))
    if c.shape[0] != c.shape[1] or not np.all(np.isfinite(c)):
        raise StellarframeInputError(f"{what}: a covariance must be a finite square matrix, got shape {c.shape}")
    if not np.allclose(c, c.T, rtol=1e-8, atol=1e-12 * float(np.max(np.abs(c)))):
        raise StellarframeInputError(f"{what}: the covariance is not symmetric")
    try:
        np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        w = np.linalg.eigvalsh(c)
        raise StellarframeInputError(f"{what}: the covariance is not positive definite (smallest eigenvalue "
                                     f"{w.min():.3g})") from None
    return 0.5 * (c + c.T)


def _normals(blocks, priors, x1, X, l_hat, linearise=None):
    n1, npts = x1.size, X.shape[0]
    evals = linearise(l_hat, x1, X) if linearise is not None else None
    N11 = np.zeros((n1, n1))
    C1 = np.zeros(n1)
    N12 = np.zeros((npts, n1, 3))
    N22 = np.zeros((npts, 3, 3))
    C2 = np.zeros((npts, 3))
    lin = []
    for k, b in enumerate(blocks):
        if evals is not None:
            F, A, B1, B2 = evals[k]
        else:
            F, A, B1, B2 = b.evaluate(l_hat[k], x1, X[b.point] if b.point is not None else None)
        # Gauss-Helmert misclosure at the adjusted observations: E = F(l_hat) + A (l - l_hat)
        E = F + A @ (b.l_obs - l_hat[k])
        W = np.linalg.inv(A @ b.cov_l @ A.T)
        BW = B1.T @ W
        N11 += BW @ B1
        C1 += BW @ E
        if b.point is not None:
            N12[b.point] += (B1.T @ W @ B2)
            N22[b.point] += B2.T @ W @ B2
            C2[b.point] += B2.T @ W @ E
        lin.append((E, A, W, B1, B2))
    for p in priors:
        Wp = np.linalg.inv(p.cov)
        if p.point is None:
            i = p.index
            N11[np.ix_(i, i)] += Wp
            C1[i] += Wp @ (x1[i] - p.mean)
        else:
            N22[p.point] += Wp
            C2[p.point] += Wp @ (X[p.point] - p.mean)
    return N11, C1, N12, N22, C2, lin


#: a ground point's 3 x 3 normal matrix this ill-conditioned is not determined (one ray gives rank 2: its
#: condition number is then ~1e16 or infinite; two rays about 1 / (their convergence angle)^2)
POINT_CONDITION_MAX = 1e12


def _schur(N11, C1, N12, N22, C2, *, covariance: bool):
    npts = N22.shape[0]
    cond = np.linalg.cond(N22) if npts else np.zeros(0)
    try:
        if np.any(~(cond < POINT_CONDITION_MAX)):
            raise np.linalg.LinAlgError
        N22i = np.linalg.inv(N22) if npts else N22
    except np.linalg.LinAlgError:
        bad = [i for i in range(npts) if not cond[i] < POINT_CONDITION_MAX]
        raise StellarframeInputError(f"singular geometry: ground point(s) {bad[:5]} are not determined (seen in "
                                     "fewer than two photographs and not constrained)") from None
    # Q_p = N12_p N22_p^-1, (n1, 3) per point (GOPSS eq. 3.61, transposed)
    Q = np.einsum("pij,pjk->pik", N12, N22i) if npts else np.zeros((0, N11.shape[0], 3))
    S = N11 - np.einsum("pik,pjk->ij", Q, N12) if npts else N11.copy()
    r1 = C1 - np.einsum("pik,pk->i", Q, C2) if npts else C1.copy()
    # equilibrate (metres of semi-major axis next to radians of attitude span 20 decades) before the
    # factorisation: D S D has a unit diagonal
    D = 1.0 / np.sqrt(np.maximum(np.diag(S), 1e-300))
    Ss = S * D[:, None] * D[None, :]
    try:
        Lc = np.linalg.cholesky(Ss)
    except np.linalg.LinAlgError:
        raise StellarframeInputError("singular geometry: the camera / orbit parameters are not determined by the "
                                     "observations and constraints (reduced normal matrix not positive definite)") from None
    from scipy.linalg import cho_solve

    d1 = -D * cho_solve((Lc, True), D * r1)
    M = (D[:, None] * cho_solve((Lc, True), np.diag(D))) if covariance else None
    d2 = -np.einsum("pij,pj->pi", N22i, C2 + np.einsum("pji,j->pi", N12, d1)) if npts else np.zeros((0, 3))
    if not covariance:
        return d1, d2, None, None, None
    if npts:
        # Q_i = N22_i^-1 + (Q_p' M Q_p) with Q_p = N12_i N22_i^-1 (eq. 3.64-3.65)
        cov2 = N22i + np.einsum("pki,kl,plj->pij", Q, M, Q)
        cov12 = -np.einsum("ik,pkj->ipj", M, Q)
    else:
        cov2, cov12 = np.zeros((0, 3, 3)), None
    return d1, d2, M, cov2, cov12


def solve(blocks: list[ConditionBlock], priors: list[Prior], x_global0: np.ndarray, points0: np.ndarray, *,
          max_iterations: int = 20, tol: float = 1e-10, covariance: bool = True, dense: bool = False,
          scale: np.ndarray | None = None, linearise: Callable | None = None, tol_points: float = 1e-6) -> Solution:
    """Iterate the combined adjustment to convergence (see the module docstring).

    Converged when every global correction is below ``tol`` times its ``scale`` (default 1) and every
    point correction below ``tol_points`` (point units). ``dense``
    solves the full normal equations instead of the partitioned ones (for tests). ``linearise(l_hats,
    x_global, points)``, when given, returns every block's ``(F, A, B_global, B_point)`` at once (a
    model that evaluates all its conditions together), instead of the blocks' own ``evaluate``.
    """
    x1 = np.array(x_global0, float)
    X = np.array(points0, float).reshape(-1, 3)
    n1, npts = x1.size, X.shape[0]
    for p in priors:
        p.cov = check_covariance(p.cov, f"constraint '{p.name or 'prior'}'")
        if p.point is not None and not 0 <= p.point < npts:
            raise StellarframeInputError(f"constraint '{p.name}': point {p.point} does not exist ({npts} points)")
    for b in blocks:
        b.cov_l = check_covariance(b.cov_l, f"observation '{b.name or 'block'}'")
        if b.point is not None and not 0 <= b.point < npts:
            raise StellarframeInputError(f"observation '{b.name}': point {b.point} does not exist ({npts} points)")
    sc = np.ones(n1) if scale is None else np.asarray(scale, float)
    l_hat = [b.l_obs.copy() for b in blocks]
    it = 0
    for it in range(1, max_iterations + 1):
        N11, C1, N12, N22, C2, lin = _normals(blocks, priors, x1, X, l_hat, linearise)
        if dense:
            d1, d2, M, cov2, cov12 = _dense(N11, C1, N12, N22, C2, covariance=False)
        else:
            d1, d2, M, cov2, cov12 = _schur(N11, C1, N12, N22, C2, covariance=False)
        x1 += d1
        X += d2
        # adjusted observations (A != I): v = -Sigma A' W (B delta + E)
        for k, (b, (E, A, W, B1, B2)) in enumerate(zip(blocks, lin)):
            Bd = B1 @ d1 + (B2 @ d2[b.point] if b.point is not None else 0.0)
            l_hat[k] = b.l_obs - b.cov_l @ A.T @ W @ (Bd + E)
        if np.max(np.abs(d1) / sc, initial=0.0) < tol and np.max(np.abs(d2), initial=0.0) < tol_points:
            break
    N11, C1, N12, N22, C2, lin = _normals(blocks, priors, x1, X, l_hat, linearise)
    solver = _dense if dense else _schur
    _, _, M, cov2, cov12 = solver(N11, C1, N12, N22, C2, covariance=covariance)
    # residuals and the variance factor
    vtpv = 0.0
    res = []
    n_cond = 0
    for b, (E, A, W, B1, B2) in zip(blocks, lin):
        v = -(b.cov_l @ A.T @ W @ E)
        res.append(v)
        vtpv += float(v @ np.linalg.solve(b.cov_l, v))
        n_cond += E.size
    n_con = 0
    for p in priors:
        vx = (p.mean - (x1[p.index] if p.point is None else X[p.point]))
        vtpv += float(vx @ np.linalg.solve(p.cov, vx))
        n_con += vx.size
    r = n_cond + n_con - (n1 + 3 * npts)
    if r < 0:
        raise StellarframeInputError(f"singular geometry: {n1 + 3 * npts} unknowns but only {n_cond} conditions and "
                                     f"{n_con} constraints (redundancy {r})")
    s0 = vtpv / r if r > 0 else math.nan
    p = float(stats.chi2.sf(vtpv, r)) if r > 0 else math.nan
    return Solution(x1, X, M, cov2, cov12, s0, int(r), p, it, res)


def normal_step(blocks, priors, x_global, points, *, dense: bool = False, linearise: Callable | None = None):
    """One linearisation at (x_global, points): the corrections and covariances from the partitioned
    normal equations (eq. 3.58-3.65) or, with ``dense``, from the full ones. Returns
    ``(delta_global, delta_points, cov_global, cov_points, cov_global_points)``."""
    x1 = np.asarray(x_global, float)
    X = np.asarray(points, float).reshape(-1, 3)
    l_hat = [b.l_obs.copy() for b in blocks]
    N11, C1, N12, N22, C2, _ = _normals(blocks, priors, x1, X, l_hat, linearise)
    return (_dense if dense else _schur)(N11, C1, N12, N22, C2, covariance=True)


def group_covariances(blocks, priors, x_global, points, groups: dict, *, linearise: Callable | None = None
                      ) -> tuple[np.ndarray, dict]:
    """Each group of observations' and constraints' share of the solution's covariance, linearised at
    (``x_global``, ``points``): ``groups`` maps a name to ``(block indices, prior indices)``; with
    ``W = (A Sigma_l A')^-1`` the solution moves by ``-N^-1 B' W A dl`` for an error ``dl`` of a block's
    observations (eq. 3.38-3.39, 3.48-3.49) and by ``N^-1 W_p dx_p`` for an error of a prior, so a group g
    contributes ``N^-1 N_g N^-1`` with ``N_g = sum_g B' W B (+ W_p)``, its own part of N. The groups' shares add
    up to ``N^-1`` when they cover every block and prior once. GOPSS 3.4.2's single-model analysis is this
    split: each error source on alone, at the weights of the whole adjustment.

    Returns the full covariance ``N^-1`` (n, n) (globals first, then each point's 3) and per group its share
    (n, n); a-priori (sigma0 = 1) units. Dense: n = globals + 3 points, a few hundred at most here."""
    x1 = np.asarray(x_global, float)
    X = np.asarray(points, float).reshape(-1, 3)
    l_hat = [b.l_obs.copy() for b in blocks]

    evals = linearise(l_hat, x1, X) if linearise is not None else None  # one linearisation for every group

    def part(bi, pi):
        bi = list(bi)
        sub = None if evals is None else (lambda *_: [evals[i] for i in bi])
        N11, _, N12, N22, _, _ = _normals([blocks[i] for i in bi], [priors[i] for i in pi], x1, X,
                                          [l_hat[i] for i in bi], sub)
        return _full_normals(N11, N12, N22, np.zeros(N11.shape[0]), np.zeros((N22.shape[0], 3)))[0]

    Ninv = _equilibrated_inverse(part(range(len(blocks)), range(len(priors))))
    shares = {name: Ninv @ part(bi, pi) @ Ninv for name, (bi, pi) in groups.items()}
    return Ninv, shares


def _full_normals(N11, N12, N22, C1, C2):
    """The full normal matrix (n, n) and right-hand side (n,) from the partitioned parts (globals first, then
    each point's 3)."""
    n1, npts = N11.shape[0], N22.shape[0]
    n = n1 + 3 * npts
    N = np.zeros((n, n))
    C = np.zeros(n)
    N[:n1, :n1] = N11
    C[:n1] = C1
    for p in range(npts):
        s = slice(n1 + 3 * p, n1 + 3 * p + 3)
        N[:n1, s] = N12[p]
        N[s, :n1] = N12[p].T
        N[s, s] = N22[p]
        C[s] = C2[p]
    return N, C


def _equilibrated_inverse(N):
    """N^-1 through the unit-diagonal D N D (metres next to radians span 20 decades)."""
    D = 1.0 / np.sqrt(np.maximum(np.diag(N), 1e-300))
    try:
        return D[:, None] * np.linalg.inv(N * D[:, None] * D[None, :]) * D[None, :]
    except np.linalg.LinAlgError:
        raise StellarframeInputError("singular geometry: the normal matrix is singular") from None


def _dense(N11, C1, N12, N22, C2, *, covariance: bool):
    """The full normal equations (for tests of the partitioned solution)."""
    n1, npts = N11.shape[0], N22.shape[0]
    N, C = _full_normals(N11, N12, N22, C1, C2)
    Ninv = _equilibrated_inverse(N)
    d = -Ninv @ C
    d1, d2 = d[:n1], d[n1:].reshape(npts, 3)
    if not covariance:
        return d1, d2, None, None, None
    M = Ninv[:n1, :n1]
    cov2 = np.array([Ninv[n1 + 3 * p:n1 + 3 * p + 3, n1 + 3 * p:n1 + 3 * p + 3] for p in range(npts)]).reshape(npts, 3, 3)
    cov12 = np.stack([Ninv[:n1, n1 + 3 * p:n1 + 3 * p + 3] for p in range(npts)], axis=1) if npts else None
    return d1, d2, M, cov2, cov12
