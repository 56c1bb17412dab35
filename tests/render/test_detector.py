"""The detector model (render/detector.py): the photon noise is Poisson, the read noise Gaussian, the
blocks independent, the image the same whatever the number of cores, saturation flagged."""

import dataclasses

import numpy as np
import pytest
from scipy import stats

from stellarframe.render import detector as detector_module
from stellarframe.render.detector import NOISE_BLOCK_ROWS, apply_detector
from stellarframe.scenes.loader import load_scene

from ..conftest import SCENES

#: false-alarm rate of each statistical assertion here (the images are seeded: a failure is a change)
ALPHA = 1e-3
Z = float(stats.norm.isf(ALPHA / 2))


def _detector(**kw):
    d = load_scene(SCENES / "qian-stellar.toml").detector
    base = dict(hot_pixel_fraction=0.0, cosmic_rays=0, bits=16, full_well_e=1e9, bias_adu=0.0)
    return dataclasses.replace(d, **{**base, **kw})


def test_photon_counts_are_poisson_over_several_blocks():
    """Read noise 0, gain 1: the counts of a flat lambda = 40 frame follow Poisson(40) (chi-square goodness of
    fit over the bins holding >= 5 expected counts), in every block alike."""
    det = _detector(read_noise_e=0.0, gain_e_per_adu=1.0)
    lam = 40.0
    shape = (4 * NOISE_BLOCK_ROWS, 512)
    adu = apply_detector(np.full(shape, lam), det, np.random.default_rng(11)).adu.astype(np.int64)
    k = np.arange(adu.max() + 1)
    expected = stats.poisson.pmf(k, lam) * adu.size
    observed = np.bincount(adu.ravel(), minlength=k.size)
    use = expected >= 5
    # the tails pooled into the first and last bins kept, so the counts add up
    obs = observed[use].astype(float)
    exp = expected[use].copy()
    lo, hi = np.flatnonzero(use)[[0, -1]]
    obs[0] += observed[:lo].sum()
    obs[-1] += observed[hi + 1:].sum()
    exp[0] += stats.poisson.cdf(lo - 1, lam) * adu.size
    exp[-1] += stats.poisson.sf(hi, lam) * adu.size
    assert stats.chisquare(obs, exp).pvalue > ALPHA
    # each block's mean against Poisson's standard error
    n_block = NOISE_BLOCK_ROWS * shape[1]
    for b in range(4):
        m = adu[b * NOISE_BLOCK_ROWS:(b + 1) * NOISE_BLOCK_ROWS].mean()
        assert abs(m - lam) <= Z * np.sqrt(lam / n_block), b


def test_read_noise_and_gain_give_the_calibrated_variance():
    """Poisson(100) + N(0, 5^2) e-, gain 2 e-/ADU, rounded: the variance is (100 + 25) / 4 + 1/12 ADU^2 (chi-square
    band of the sample variance), the mean 100 / 2 + bias."""
    det = _detector(read_noise_e=5.0, gain_e_per_adu=2.0, bias_adu=300.0)
    shape = (3 * NOISE_BLOCK_ROWS, 1024)
    adu = apply_detector(np.full(shape, 100.0), det, np.random.default_rng(5)).adu.astype(float)
    n = adu.size
    var = (100.0 + 25.0) / 4.0 + 1.0 / 12.0
    lo, hi = (var * stats.chi2.ppf(q, n - 1) / (n - 1) for q in (ALPHA / 2, 1 - ALPHA / 2))
    assert lo <= adu.var(ddof=1) <= hi
    assert abs(adu.mean() - 350.0) <= Z * np.sqrt(var / n)


def test_blocks_draw_independent_noise():
    """Each block has its own stream: the noise of one block is uncorrelated with the next's (correlation
    within Z / sqrt(N) of zero), not a copy of it."""
    det = _detector(read_noise_e=5.0, gain_e_per_adu=1.0)
    shape = (2 * NOISE_BLOCK_ROWS, 1024)
    adu = apply_detector(np.full(shape, 100.0), det, np.random.default_rng(3)).adu.astype(float)
    a, b = adu[:NOISE_BLOCK_ROWS].ravel(), adu[NOISE_BLOCK_ROWS:].ravel()
    assert abs(np.corrcoef(a, b)[0, 1]) <= Z / np.sqrt(a.size)


def test_the_image_depends_on_the_seed_not_on_the_cores(monkeypatch):
    det = _detector(read_noise_e=5.0, gain_e_per_adu=1.0)
    expected = np.random.default_rng(0).uniform(50, 5000, (5 * NOISE_BLOCK_ROWS + 17, 300))
    many = apply_detector(expected, det, np.random.default_rng(42)).adu
    monkeypatch.setattr(detector_module.os, "sched_getaffinity", lambda pid: {0})
    one = apply_detector(expected, det, np.random.default_rng(42)).adu
    assert np.array_equal(many, one)
    assert not np.array_equal(many, apply_detector(expected, det, np.random.default_rng(43)).adu)


@pytest.mark.parametrize("noise", [True, False])
def test_saturation_is_flagged_at_the_well_and_the_adc_top(noise):
    det = _detector(read_noise_e=2.0, gain_e_per_adu=1.0, full_well_e=1000.0, bits=12)
    expected = np.full((2 * NOISE_BLOCK_ROWS, 64), 100.0)
    expected[5, 5] = 5000.0            # beyond the well (1000 e-)
    expected[NOISE_BLOCK_ROWS + 3, 7] = 900.0  # below it
    r = apply_detector(expected, det, np.random.default_rng(1) if noise else None, noise=noise)
    assert r.saturated[5, 5] and not r.saturated[NOISE_BLOCK_ROWS + 3, 7]
    assert r.saturated.sum() == 1
    assert r.adu.dtype == np.uint16 and r.adu.max() <= 4095
    if not noise:  # the expected values, quantised
        assert r.adu[NOISE_BLOCK_ROWS + 3, 7] == 900 and r.adu[0, 0] == 100
