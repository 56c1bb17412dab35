"""Monte Carlo consistency of the attitude adjustment: do the stated sigmas match the scatter?

For a star layout (film coordinates), a true attitude and a centroid noise sigma, each trial adds
Gaussian noise to the exact film coordinates and solves (:func:`~.batch.solve_attitude_batch`).
Reported per angle (alpha0 cos delta0, delta0, kappa0): empirical sigma / predicted (a-priori)
sigma with its standard error 1/sqrt(2 (T - 1)), and the rate at which the chi-square test of the
variance factor rejects at 5 %.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stellarframe.scenes.units import ARCSEC_PER_RAD
from scipy import stats

from stellarframe.scenes.rotations import R_cam_from_icrs_qian
from .batch import solve_attitude_batch

__all__ = ["ConsistencyResult", "consistency"]


@dataclass(frozen=True)
class ConsistencyResult:
    """Empirical / predicted sigma per angle, its uncertainty, and the chi-square rejection rate."""

    ratio: dict
    ratio_sigma: float
    predicted_arcsec: dict
    chi2_reject_rate: float
    chi2_reject_sigma: float
    trials: int
    time_s: float


def consistency(xy_mm, f_mm: float, alpha0: float, delta0: float, kappa0: float, sigma_um: float,
                trials: int, seed: int = 0, start_offset_rad: float = 1e-3) -> ConsistencyResult:
    """Run ``trials`` noisy solutions of the layout ``xy_mm`` (n, 2) and compare scatter with sigma."""
    import time

    rng = np.random.default_rng(seed)
    xy = np.asarray(xy_mm, float)
    n = len(xy)
    R = R_cam_from_icrs_qian(alpha0, delta0, kappa0)
    X = np.concatenate([xy / f_mm, np.ones((n, 1))], 1)
    s = (X / np.linalg.norm(X, axis=1, keepdims=True)) @ R
    sig = sigma_um * 1e-3
    obs = xy[None] + rng.normal(0.0, sig, (trials, n, 2))
    # start each trial a little off (1 mrad ~ 3.4 arcmin) so the iteration is exercised
    from stellarframe.scenes.rotations import rotvec_matrix

    R0 = rotvec_matrix(rng.normal(0, start_offset_rad, (trials, 3))) @ R
    t0 = time.perf_counter()
    sol = solve_attitude_batch(s, obs, sig, f_mm, R0)
    dt = time.perf_counter() - t0
    err = sol.angles_rad - np.array([alpha0, delta0, kappa0])
    err[:, [0, 2]] = (err[:, [0, 2]] + np.pi) % (2 * np.pi) - np.pi
    err[:, 0] *= np.cos(delta0)
    pred = np.sqrt(np.stack([sol.cov_euler_apriori_rad2[:, i, i] for i in range(3)], 1))
    pred[:, 0] *= np.cos(delta0)
    z = err / pred
    names = ("ra_cosdec", "dec", "swing")
    ratio = {k: float(np.std(z[:, i], ddof=1)) for i, k in enumerate(names)}
    crit = stats.chi2.isf(0.05, sol.redundancy)
    rej = float(np.mean(sol.chi2 > crit))
    k = ARCSEC_PER_RAD
    return ConsistencyResult(ratio, float(1 / np.sqrt(2 * (trials - 1))),
                             {nm: float(np.median(pred[:, i]) * k) for i, nm in enumerate(names)},
                             rej, float(np.sqrt(0.05 * 0.95 / trials)), trials, dt)
