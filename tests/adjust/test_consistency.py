"""The campaign tests (adjust/consistency.py) on samples whose answer is known: they pass on honest
errors and fail on a bias, a wrong sigma or a wrong rate of the sizes campaigns must catch."""

import numpy as np

from stellarframe.adjust.consistency import TAIL_P, bias_test, rate_test, sigma_ratio_test

N = 4000


def test_honest_errors_pass():
    z = np.random.default_rng(11).standard_normal(N)
    assert sigma_ratio_test(z).passed
    t, mean, se = bias_test(z)
    assert t.passed and abs(se - 1 / np.sqrt(N)) < 0.05 / np.sqrt(N)


def test_a_bias_of_a_tenth_sigma_is_caught_at_4000_trials():
    # z = 0.1 sqrt(4000) = 6.3 standard errors
    z = np.random.default_rng(12).standard_normal(N) + 0.1
    t, _, _ = bias_test(z)
    assert not t.passed and t.value > 4


def test_sigmas_eight_percent_too_small_are_caught():
    # the 95 % band at 4000 trials is about +-2.2 %
    z = 1.08 * np.random.default_rng(13).standard_normal(N)
    t = sigma_ratio_test(z)
    assert not t.passed and t.band[1] < 1.03


def test_rates_against_their_binomial_band():
    assert rate_test(100, 2000, 0.05).passed
    t = rate_test(140, 2000, 0.05)  # 7 %: beyond 5 +- 1.46 %
    assert not t.passed and abs(t.band[1] - 0.0646) < 1e-3
    assert abs(TAIL_P - 0.001) < 2e-5
