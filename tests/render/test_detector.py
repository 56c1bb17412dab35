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


@pytest.mark.parametrize("read_noise_e, gain", [(5.0, 2.0), (0.0, 1.0), (0.0, 2.0), (8.0, 0.5)])
def test_the_sky_table_draws_what_the_general_path_draws(read_noise_e, gain):
    """A flat sky takes the table (render/detector.py, sky_distribution); the same sky moved by 1e-9 e- per pixel
    (no majority at its minimum) takes the general path, Poisson then normal deviates. Their ADU histograms
    are one distribution (two-sample chi-square over the bins both fill, p > ALPHA), and gain 2 without
    read noise rounds half-counts to even in both."""
    det = _detector(read_noise_e=read_noise_e, gain_e_per_adu=gain, bias_adu=50.0)
    shape = (2 * NOISE_BLOCK_ROWS, 512)
    flat = np.full(shape, 60.0)
    assert detector_module.sky_distribution(flat, det) is not None
    graded = flat + 1e-9 * np.arange(flat.size).reshape(shape)
    assert detector_module.sky_distribution(graded, det) is None
    a = apply_detector(flat, det, np.random.default_rng(1)).adu.astype(np.int64).ravel()
    b = apply_detector(graded, det, np.random.default_rng(2)).adu.astype(np.int64).ravel()
    lo = min(a.min(), b.min())
    ha, hb = np.bincount(a - lo), np.bincount(b - lo)
    n = max(ha.size, hb.size)
    ha, hb = np.pad(ha, (0, n - ha.size)), np.pad(hb, (0, n - hb.size))
    use = (ha + hb) >= 10
    assert stats.chi2_contingency(np.stack([ha[use], hb[use]])).pvalue > ALPHA


def test_lit_pixels_take_the_general_path_beside_the_sky_table():
    """A star's pixels (5000 e-) among a flat sky: the sky still takes the table, the lit pixels get their own
    Poisson + read noise (mean and variance within their bands), and a lit pixel beyond the well is flagged."""
    det = _detector(read_noise_e=4.0, gain_e_per_adu=1.0, full_well_e=20000.0)
    expected = np.full((3 * NOISE_BLOCK_ROWS, 256), 30.0)
    expected[10:200:2, 7:250:3] = 5000.0
    expected[300, 100] = 50000.0
    assert detector_module.sky_distribution(expected, det) is not None
    r = apply_detector(expected, det, np.random.default_rng(8))
    lit = r.adu[10:200:2, 7:250:3].astype(float).ravel()
    n = lit.size
    var = 5000.0 + 16.0 + 1.0 / 12.0
    assert abs(lit.mean() - 5000.0) <= Z * np.sqrt(var / n)
    lo, hi = (var * stats.chi2.ppf(q, n - 1) / (n - 1) for q in (ALPHA / 2, 1 - ALPHA / 2))
    assert lo <= lit.var(ddof=1) <= hi
    assert r.saturated[300, 100] and r.saturated.sum() == 1
    sky = r.adu[320:].astype(float)  # no lit pixel below row 300
    assert abs(sky.mean() - 30.0) <= Z * np.sqrt((30.0 + 16.0 + 1 / 12) / sky.size)


def test_a_sky_that_could_saturate_takes_the_general_path():
    det = _detector(read_noise_e=2.0, gain_e_per_adu=1.0, full_well_e=1000.0)
    assert detector_module.sky_distribution(np.full((64, 64), 990.0), det) is None
    assert detector_module.sky_distribution(np.full((64, 64), 100.0), det) is not None
    # an ADC that the sky's spread could reach takes the general path too
    assert detector_module.sky_distribution(np.full((64, 64), 100.0), _detector(read_noise_e=2.0, bits=8,
                                                                                 gain_e_per_adu=0.5)) is None
