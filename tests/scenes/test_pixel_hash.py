"""The place-addressed deviates (scenes/pixel_hash.py): the right distribution, no correlation between
neighbouring places or between salts and keys, and the same number for the same place in any crop."""

from __future__ import annotations

import numpy as np
from scipy import stats

from stellarframe.scenes.pixel_hash import hash_normal, hash_uniform

#: places per test grid (512^2): a moment's standard error is ~1 / 512
SIDE = 512
#: z beyond which a moment or a correlation is a failure (two-sided p ~ 6e-5 per check; a few dozen checks)
Z_FAIL = 4.0
#: KS p-value below which the distribution is rejected
KS_ALPHA = 1e-4


def _grid(key=7, salt=1, u0=-40, v0=1000):
    rows = np.arange(v0, v0 + SIDE)[:, None]
    cols = np.arange(u0, u0 + SIDE)[None, :]
    return hash_normal(rows, cols, salt, key)


def test_normal_deviates_are_standard_normal_and_uncorrelated():
    g = _grid()
    n = g.size
    assert abs(g.mean()) * np.sqrt(n) < Z_FAIL
    # the variance's standard error for a normal sample is sqrt(2 / n)
    assert abs(g.var() - 1.0) / np.sqrt(2.0 / n) < Z_FAIL
    assert stats.kstest(g.ravel(), "norm").pvalue > KS_ALPHA
    for a, b in ((g[:, 1:], g[:, :-1]), (g[1:, :], g[:-1, :]), (g[1:, 1:], g[:-1, :-1])):
        r = np.corrcoef(a.ravel(), b.ravel())[0, 1]
        assert abs(r) * np.sqrt(a.size) < Z_FAIL
    for other in (_grid(key=8), _grid(salt=2)):  # another key or salt: an independent field
        r = np.corrcoef(g.ravel(), other.ravel())[0, 1]
        assert abs(r) * np.sqrt(n) < Z_FAIL


def test_uniform_deviates_are_uniform_and_a_crop_draws_the_same_numbers():
    rows, cols = np.arange(300)[:, None], np.arange(200)[None, :]
    u = hash_uniform(rows, cols, 3, 11)
    assert u.min() >= 0.0 and u.max() < 1.0
    assert stats.kstest(u.ravel(), "uniform").pvalue > KS_ALPHA
    crop = hash_uniform(np.arange(120, 140)[:, None], np.arange(50, 90)[None, :], 3, 11)
    assert np.array_equal(crop, u[120:140, 50:90])
