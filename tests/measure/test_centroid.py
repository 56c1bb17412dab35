"""Centroids: sub-pixel recovery, honest covariance, the CRLB, flags for saturated and edge stars."""

import numpy as np
import pytest

from stellarframe.measure.centroid import measure_centroids
from stellarframe.measure.detect import FLAG_EDGE, FLAG_SATURATED, detect_stars
from stellarframe.pipeline.centroid_test import accuracy_cell, phase_bias
from stellarframe.render.psf import splat_gaussian

#: docs/targets.md, Centroids and identification: normalised errors (error / stated sigma) have unit variance within 5 %
NORMALISED_STD_BAND = 0.05
#: best estimator within 1.05 x CRLB; a cell of 1000 spots measures the ratio to +-1.1 %
CRLB_RATIO_MAX = 1.05 + 3 * 0.011
#: docs/targets.md, Centroids and identification: pixel-phase bias <= 0.002 px
PHASE_BIAS_PX = 0.002


def test_noise_free_subpixel_recovery():
    rng = np.random.default_rng(3)
    gu, gv = np.meshgrid(np.arange(20, 231, 30), np.arange(20, 231, 30))  # isolated: 30 px apart
    u = gu.ravel() + rng.uniform(-0.5, 0.5, gu.size)
    v = gv.ravel() + rng.uniform(-0.5, 0.5, gu.size)
    img = splat_gaussian((250, 250), u, v, np.full(u.size, 5e4), 1.2, out=np.full((250, 250), 10.0))
    c = measure_centroids(img, np.rint(u).astype(int), np.rint(v).astype(int), rms=np.full(img.shape, 1.0),
                          background=np.full(img.shape, 10.0), psf_sigma_px=1.0)
    assert np.max(np.hypot(c.u_px - u, c.v_px - v)) < 1e-6  # the exact model: no phase error
    assert np.allclose(c.sigma_psf_px, 1.2, atol=1e-6)


@pytest.mark.parametrize("sigma,snr", [(0.5, 50), (1.0, 20), (1.0, 300), (1.5, 100)])
def test_gaussian_fit_is_at_the_bound_and_its_sigmas_are_honest(sigma, snr):
    cell = accuracy_cell(sigma, snr, 1000, seed=int(sigma * 100) + snr, estimators=("gaussian-fit",))["gaussian-fit"]
    assert cell["failed"] == 0
    assert cell["ratio"] <= CRLB_RATIO_MAX, cell
    assert abs(cell["normalised_std"] - 1) <= NORMALISED_STD_BAND, cell


@pytest.mark.parametrize("sigma", [0.5, 0.7, 1.0, 1.5])
def test_gaussian_fit_has_no_pixel_phase_bias(sigma):
    _, err = phase_bias(sigma, "gaussian-fit")
    assert np.max(np.abs(err)) <= PHASE_BIAS_PX


def test_moments_have_the_known_s_curve():
    # the centre of mass in a 2.5-sigma window is biased towards the pixel centre (a real effect,
    # and the reason the fit is the default)
    _, err = phase_bias(1.0, "moments")
    assert 0.002 < np.max(np.abs(err)) < 0.02


def test_saturated_and_edge_stars_are_flagged():
    shape = (200, 200)
    u = np.array([100.3, 2.2, 150.0])
    v = np.array([100.7, 80.0, 50.0])
    img = splat_gaussian(shape, u, v, np.array([5e6, 2e4, 2e4]), 1.0, out=np.full(shape, 100.0))
    img = np.minimum(img, 60000.0)
    img = img + np.random.default_rng(0).normal(0, 3, shape)
    d = detect_stars(img, psf_sigma_px=1.0, saturation_adu=60000.0)
    c = measure_centroids(img, d.u_px, d.v_px, rms=d.rms, background=d.background, psf_sigma_px=1.0,
                          saturation_adu=60000.0)
    def at(uu, vv):
        return int(np.argmin(np.hypot(d.u_px - uu, d.v_px - vv)))
    assert d.flags[at(100, 101)] & FLAG_SATURATED
    assert d.flags[at(2, 80)] & FLAG_EDGE
    assert d.flags[at(150, 50)] == 0
    # the saturated star's fit uses its unsaturated wings and still finds the centre
    k = at(100, 101)
    assert abs(c.u_px[k] - 100.3) < 0.05 and abs(c.v_px[k] - 100.7) < 0.05


def test_bad_arrays_are_refused():
    from stellarframe.measure.image_io import check_image
    from stellarframe.scenes.errors import DataError

    with pytest.raises(DataError, match="same value"):
        check_image(np.zeros((32, 32)), "z")
    with pytest.raises(DataError, match="NaN"):
        check_image(np.full((32, 32), np.nan), "n")
    with pytest.raises(DataError, match="3-channel"):
        check_image(np.ones((32, 32, 3)), "rgb")


def test_an_8_bit_flat_sky_keeps_a_noise_floor():
    """An 8-bit frame whose sky rounds to one value clips to an rms of 0, and every pixel above it became a
    detection (6,664 on a real-looking PNG); the rounding's own noise (1/sqrt 12 ADU) floors the rms, so the
    detections are the stars and a few noise peaks. A float frame keeps its own rms."""
    rng = np.random.default_rng(3)
    S, N = 1024, 60
    u, v = rng.uniform(20, S - 20, N), rng.uniform(20, S - 20, N)
    img = splat_gaussian((S, S), u, v, np.full(N, 400.0), 1.2, out=np.full((S, S), 10.0))
    noisy = img + rng.normal(0, 0.3, img.shape)
    quantised = np.clip(np.round(noisy), 0, 255).astype(np.uint8).astype(np.float64)
    d = detect_stars(quantised, psf_sigma_px=1.2, threshold_sigma=5.0)
    assert N <= len(d.u_px) <= 1.25 * N and np.median(d.rms) == pytest.approx(1 / np.sqrt(12), rel=1e-6)
    f = detect_stars(noisy, psf_sigma_px=1.2, threshold_sigma=5.0)
    assert np.median(f.rms) == pytest.approx(0.3, rel=0.05) and N - 2 <= len(f.u_px) <= N + 5
