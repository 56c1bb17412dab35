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


def test_a_shared_draw_of_stated_sigma_is_in_the_bias_tests_null_and_an_unstated_one_is_caught():
    """A calibration drawn once per campaign: every trial shares one draw c ~ N(0, s_c^2). Over many campaigns the
    bias test against the trials alone rejects far beyond its 0.3 %; with s_c in its standard error it holds its
    false-alarm rate; and a shared error far beyond the stated s_c still fails."""
    rng = np.random.default_rng(14)
    s_c, campaigns, trials = 0.1, 400, 2000  # s_c / (1 / sqrt(2000)) = 4.5 standard errors of the trials alone
    alone = with_c = 0
    for _ in range(campaigns):
        z = rng.standard_normal(trials) + s_c * rng.standard_normal()
        alone += not bias_test(z)[0].passed
        with_c += not bias_test(z, common_sigma=s_c)[0].passed
    # with the shared draw stated: 0.27 % expected, 1.2 false alarms in 400 campaigns; 8 is beyond its 0.99999 quantile
    assert with_c <= 8
    assert alone > campaigns / 3  # P(|N(0, 1 + 4.5^2)| > 3) = 0.51
    big = rng.standard_normal(trials) + 5 * s_c
    assert not bias_test(big, common_sigma=s_c)[0].passed
