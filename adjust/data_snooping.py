"""Baarda's data snooping on the combined adjustment's photo observations (docs/mission.md "Data snooping").

A photo coordinate's residual ``v`` (GOPSS eq. 3.29-3.35: ``v = -E`` at convergence, A = I) is Gaussian with mean
zero when the model holds, and its covariance is what the adjustment's errors leave in it:

    Q_vv = Sigma_l - B N^-1 B'                          the observations' own and the priors' errors
         + G S G',  G = I - B N^-1 B' W                 the errors the observations share

where ``Sigma_l`` is each observation's booked covariance (its own part and its shares of the shared sources),
``B`` the design rows over all parameters (points included), ``N^-1`` the inverse normal matrix, and ``S`` the
shared sources' cross terms between different observations (adjust/shared_errors.py: the reseau's calibration,
one pattern in every exposure, and each cross's measurement, common to the points of its cell). The first line is
the textbook ``Q_vv`` of a block-diagonal adjustment (Baarda 1968; the adjustment's residual errors
``v = -(I - B N^-1 B' W) e`` for photo errors ``e``); the second is what the estimate, which weights the
observations as independent, does to the cross terms. The test statistic of coordinate i is the normalised
residual ``w_i = v_i / sqrt(Q_vv,ii)``, standard normal under the model: Baarda's w for a diagonal weight matrix,
written with the residuals' own covariance (their weights here are block-diagonal and the errors are not).

Data snooping removes, one at a time, the observation (a point in a frame: both coordinates, which a misread
target moves together) whose largest ``|w|`` exceeds the critical value of ``alpha0`` (two-sided), and adjusts
again, until none does. An observation whose removal would leave its landmark on one frame is not removed (a
second ray cannot be told from the first): the test reports it and snooping stops there.

Written here because no least-squares library tests the residuals of an adjustment whose covariance couples the
eliminated points' blocks (the same reason as adjust/shared_errors.py).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy import special

from stellarframe.scenes.errors import StellarframeInputError

from .frame_adjustment import FrameDesign, Observations, build_and_solve, photo_gains
from .gauss_helmert import Solution
from .shared_errors import SharedErrors

__all__ = ["PhotoTests", "Rejection", "Snooped", "photo_w_tests", "snoop", "SNOOPING_ALPHA0", "w_critical"]

#: Baarda's significance level of one w-test (the chain's stellar snooping uses the same: adjust/attitude.py)
SNOOPING_ALPHA0 = 0.001
#: a coordinate whose residual variance is below this fraction of its booked variance has no redundancy to test
#: (the adjustment reproduces it whatever it is): its w is NaN, not tested
MIN_REDUNDANCY = 1e-6


def w_critical(alpha0: float) -> float:
    """The two-sided critical value of a standard normal w at significance ``alpha0``."""
    if not 0.0 < alpha0 < 1.0:
        raise ValueError(f"data snooping alpha0 {alpha0}: expected a probability in (0, 1)")
    return float(-special.ndtri(alpha0 / 2.0))


@dataclass(frozen=True)
class PhotoTests:
    """The w-tests of the photo observations (n_obs, in ``design.visible`` order).

    Attributes
    ----------
    w : ndarray (n_obs, 2)
        Normalised residuals of x and y; NaN where a coordinate has no redundancy.
    sigma_v_mm : ndarray (n_obs, 2)
        The residuals' standard deviations (mm), shared errors included.
    residual_mm : ndarray (n_obs, 2)
        The residuals ``v`` (mm).
    redundancy : ndarray (n_obs, 2)
        Each coordinate's redundancy number ``Q_vv,ii / Sigma_l,ii`` (0-1; the shared errors' term included).
    alpha0, critical : float
        The significance of one test and its critical |w|.
    """

    w: np.ndarray
    sigma_v_mm: np.ndarray
    residual_mm: np.ndarray
    redundancy: np.ndarray
    alpha0: float
    critical: float

    def worst(self) -> tuple[int, float]:
        """The observation with the largest |w| and that |w| (-1, 0.0 where nothing is testable)."""
        a = np.abs(self.w)
        if not np.any(np.isfinite(a)):
            return -1, 0.0
        m = np.nanmax(a, axis=1, initial=0.0)
        k = int(np.argmax(m))
        return k, float(m[k])


def _shared_cross_terms(shared: SharedErrors | None, n_obs: int) -> np.ndarray:
    """The shared sources' covariance (n_obs, n_obs) between different observations, per axis (zero diagonal: each
    observation's own share is in its booked covariance)."""
    if shared is None:
        return np.zeros((n_obs, n_obs))
    L = np.zeros((n_obs, len(shared.names)))
    s = np.asarray(shared.sigma_mm, float)
    for k, load in enumerate(shared.loadings):
        for src, weight in load:
            L[k, src] += weight * s[src]
    S = L @ L.T
    np.fill_diagonal(S, 0.0)
    return S


def photo_w_tests(design: FrameDesign, obs: Observations, solution: Solution, *, alpha0: float = SNOOPING_ALPHA0,
                  parts: dict | None = None) -> PhotoTests:
    """The w-test of every photo coordinate of a solved adjustment (the module docstring).

    Parameters
    ----------
    design, obs : the adjustment's problem (adjust/frame_adjustment.py); ``obs.shared`` enters ``Q_vv``.
    solution : its solution (:func:`~.frame_adjustment.build_and_solve`).
    alpha0 : float
        Significance of one test.
    """
    n_obs = len(design.visible)
    Ninv, B, T = photo_gains(design, obs, solution, parts)
    cov_l = (np.broadcast_to(np.eye(2) * design.sigma_image_mm**2, (n_obs, 2, 2)) if obs.photo_cov_mm2 is None
             else np.asarray(obs.photo_cov_mm2, float))
    Bs = B.reshape(2 * n_obs, -1)                     # (2 n_obs, n)
    Ts = np.transpose(T, (0, 2, 1)).reshape(2 * n_obs, -1)  # (2 n_obs, n): rows W B
    BN = Bs @ Ninv
    own = np.einsum("kaa->ka", cov_l).ravel() - np.einsum("in,in->i", BN, Bs)
    # the shared cross terms through G = I - B N^-1 B' W, per axis (the sources are independent between axes)
    S = np.kron(_shared_cross_terms(obs.shared, n_obs), np.eye(2))
    G = np.eye(2 * n_obs) - BN @ Ts.T
    q = own + np.einsum("ij,jk,ik->i", G, S, G)
    booked = np.einsum("kaa->ka", cov_l).ravel()
    v = np.array([np.asarray(solution.residuals[k], float) for k in range(n_obs)]).reshape(-1)
    red = q / booked
    testable = red > MIN_REDUNDANCY
    sig = np.sqrt(np.where(testable, q, np.nan))
    w = np.where(testable, v / np.where(testable, sig, 1.0), np.nan)
    return PhotoTests(w.reshape(n_obs, 2), sig.reshape(n_obs, 2), v.reshape(n_obs, 2), red.reshape(n_obs, 2),
                      float(alpha0), w_critical(alpha0))


@dataclass(frozen=True)
class Rejection:
    """An observation removed by data snooping: ``point_id`` in ``frame``, its |w| and which coordinate."""

    frame: int
    point_id: str
    w: float
    axis: str


@dataclass(frozen=True)
class Snooped:
    """The adjustment after data snooping: the problem without the rejected observations, its solution and its
    final tests; ``kept`` the surviving observations' indices into the input's ``visible``; ``stopped`` why
    snooping ended with a test above its critical value (an empty string when every test passes)."""

    design: FrameDesign
    observations: Observations
    solution: Solution
    tests: PhotoTests
    first: PhotoTests  # the first adjustment's tests, every observation in (the model's test: no removal yet)
    rejected: tuple
    kept: np.ndarray
    stopped: str

    def record(self) -> dict:
        """The solution record's "data_snooping" entry."""
        k, wmax = self.tests.worst()
        return {"test": "Baarda w-test on each photo coordinate, the shared reseau terms in Q_vv (adjust/data_snooping.py)",
                "alpha0": self.tests.alpha0, "critical_w": self.tests.critical,
                "max_abs_w": wmax, "max_abs_w_observation": (
                    {"frame": int(self.design.visible[k][0]), "id": str(self.design.point_ids[self.design.visible[k][1]])}
                    if k >= 0 else None),
                "rejected": [dataclasses.asdict(r) for r in self.rejected], "stopped": self.stopped,
                # the w's mean square before any removal: 1 in expectation where the stated covariances hold (a
                # campaign tests it over its trials; after snooping it is biased low, having lost its largest)
                "mean_w2_before": float(np.nanmean(self.first.w**2)),
                "tested_coordinates": int(np.isfinite(self.first.w).sum())}


def without_observation(design: FrameDesign, obs: Observations, k: int) -> tuple[FrameDesign, Observations]:
    """The problem without photo observation ``k`` (both coordinates)."""
    keep = [i for i in range(len(design.visible)) if i != k]
    d = dataclasses.replace(design, visible=[design.visible[i] for i in keep])
    o = dataclasses.replace(
        obs, photo_mm=np.asarray(obs.photo_mm)[keep],
        photo_cov_mm2=None if obs.photo_cov_mm2 is None else np.asarray(obs.photo_cov_mm2)[keep],
        shared=None if obs.shared is None else dataclasses.replace(
            obs.shared, loadings=tuple(obs.shared.loadings[i] for i in keep)))
    return d, o


def snoop(design: FrameDesign, obs: Observations, *, alpha0: float = SNOOPING_ALPHA0,
          solution: Solution | None = None) -> Snooped:
    """Baarda's data snooping (the module docstring): adjust, test, remove the worst observation beyond the
    critical value, again until every test passes. ``solution``: the first adjustment's, when the caller has it."""
    kept = np.arange(len(design.visible))
    sol = solution if solution is not None else build_and_solve(design, obs)
    rejected: list = []
    first = None
    while True:
        tests = photo_w_tests(design, obs, sol, alpha0=alpha0)
        if first is None:
            first = tests
        k, wmax = tests.worst()
        if k < 0 or wmax <= tests.critical:
            return Snooped(design, obs, sol, tests, first, tuple(rejected), kept, "")
        frame, point = design.visible[k]
        rays = sum(1 for _, p in design.visible if p == point)
        if rays <= 2 and not design.control[point]:
            why = (f"{design.point_ids[point]} in frame {frame}: |w| {wmax:.2f} > {tests.critical:.2f}, but its "
                   f"landmark is on {rays} frames: removing one would leave it undetermined")
            return Snooped(design, obs, sol, tests, first, tuple(rejected), kept, why)
        d2, o2 = without_observation(design, obs, k)
        try:
            s2 = build_and_solve(d2, o2)
        except StellarframeInputError as exc:  # the geometry without it is singular
            why = (f"{design.point_ids[point]} in frame {frame}: |w| {wmax:.2f} > {tests.critical:.2f}, but the "
                   f"adjustment without it cannot be solved ({exc})")
            return Snooped(design, obs, sol, tests, first, tuple(rejected), kept, why)
        axis = "xy"[int(np.nanargmax(np.abs(tests.w[k])))]
        rejected.append(Rejection(int(frame), str(design.point_ids[point]), wmax, axis))
        design, obs, sol, kept = d2, o2, s2, np.delete(kept, k)
