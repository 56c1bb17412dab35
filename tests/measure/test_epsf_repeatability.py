"""The ePSF's unstated error from the repeatability of centroids between exposures
(measure/epsf_repeatability.py), on synthetic centroid sets whose extra error is known."""

import numpy as np
import pytest

from stellarframe.measure.centroid import Centroids
from stellarframe.measure.epsf_repeatability import repeatability_floor

#: stars per exposure and exposures per half: a star tracker's calibration sequence
N_STARS = 150
N_FRAMES = 4
#: the extra error (px) the exposures carry beyond their stated one, per axis
FLOOR_PX = (0.004, 0.0)
#: draws of the whole calibration (each a new sky, new noise); the estimate's sampling spread is ~18 % of the
#: floor (measured over 50 draws), so its mean over 40 draws is good to ~3 %
DRAWS = 40
#: two-sided 99.9 % normal quantile: the mean estimate within this many standard errors of the true floor
Z_BAND = 3.29
#: the estimate's relative spread must stay below this (18 % measured: a worse estimator fails)
SPREAD_MAX = 0.25
#: with no extra error, a truncated estimate is zero in about half the draws (binomial bound at 99.9 %
#: for 80 estimates: 0.5 + 3.29 sqrt(0.25 / 80) = 0.68) and its mean small against the floor above
ZERO_POSITIVE_MAX = 0.68
ZERO_MEAN_MAX_PX = 0.25 * FLOOR_PX[0]


def _exposure(rng, truth_uv, shift, rot_rad, sigma_px, floor_px):
    c, s = np.cos(rot_rad), np.sin(rot_rad)
    centre = np.array([2048.0, 2048.0])
    p = (truth_uv - centre) @ np.array([[c, -s], [s, c]]).T + centre + shift
    # a differential distortion between the pointings: a small quadratic term
    p = p + 2e-8 * (p - centre) ** 2
    err = rng.normal(0, 1, p.shape) * sigma_px[:, None] + rng.normal(0, 1, p.shape) * np.asarray(floor_px)
    q = p + err
    n = len(q)
    cov = np.zeros((n, 2, 2))
    cov[:, 0, 0] = cov[:, 1, 1] = sigma_px**2
    cen = Centroids(q[:, 0], q[:, 1], cov, np.ones(n), np.ones(n), np.zeros(n), np.ones(n), np.ones(n, bool))
    return cen, np.ones(n, bool)


def _halves(seed, floor_px, n_bright=None):
    rng = np.random.default_rng(seed)
    truth = rng.uniform(100, 4000, (N_STARS, 2))
    # stated sigmas of a field: most stars faint (0.02-0.03 px), a fifth bright (0.003 px) or ``n_bright`` of them
    bright = rng.uniform(size=N_STARS) < 0.2 if n_bright is None else np.arange(N_STARS) < n_bright
    sigma = np.where(bright, 0.003, rng.uniform(0.02, 0.03, N_STARS))
    frames = [_exposure(rng, truth, rng.normal(0, 2, 2), rng.normal(0, 1e-3), sigma, floor_px) for _ in range(2 * N_FRAMES)]
    return frames[0::2], frames[1::2]


def test_the_floor_of_known_size_is_recovered_without_bias():
    est = np.array([repeatability_floor(*_halves(100 + k, FLOOR_PX))[0] for k in range(DRAWS)])
    su = est[:, 0]
    assert abs(su.mean() - FLOOR_PX[0]) <= Z_BAND * su.std(ddof=1) / np.sqrt(DRAWS), su.mean()
    assert su.std(ddof=1) / FLOOR_PX[0] <= SPREAD_MAX


def test_no_extra_error_gives_a_floor_near_zero():
    est = np.concatenate([repeatability_floor(*_halves(300 + k, (0.0, 0.0)))[0] for k in range(DRAWS)])
    assert np.mean(est > 0) <= ZERO_POSITIVE_MAX
    assert est.mean() <= ZERO_MEAN_MAX_PX


def test_too_few_repeating_stars_measure_nothing():
    a, b = _halves(2, FLOOR_PX)
    few = [(c, ok & (np.arange(len(ok)) < 3)) for c, ok in a]
    assert repeatability_floor(few, b) is None


#: the faint stars' share of the count: each weighs ((2 x 0.003^2) / (2 x 0.02^2))^2 ~ 5e-4 of a bright one, the
#: hundred of a pair together ~0.05 of one, which adds ~0.1 to a count of one or two stars
CARRIERS_ABS_TOL = 0.15


def test_the_stars_that_carry_the_floor_are_counted():
    """Each pair's information on the floor is its bright stars' (the score weights a residual by 1 / var^2): the
    count is theirs however many pairs there are, so that two stars are not taken for an ePSF's error."""
    from stellarframe.measure.epsf_repeatability import FLOOR_STARS_MIN
    from stellarframe.measure.exposure_pairs import match_exposures

    counts = []
    for n_bright in (2, 30):
        a, b = _halves(5, FLOOR_PX, n_bright)
        # the bright stars each pair matched (the median pair's; the random field's close pairs do not match)
        matched = np.median([np.sum(match_exposures(ca, cb, oka, okb)[0] < n_bright) for ca, oka in a for cb, okb in b])
        counts.append(repeatability_floor(a, b)[2])
        assert counts[-1] == pytest.approx(matched, abs=CARRIERS_ABS_TOL)
    # the gate tells the two fields apart
    assert counts[0] < FLOOR_STARS_MIN <= counts[1]
