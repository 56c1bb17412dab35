"""The compiled Gaussian fit (measure/gauss_fit_kernel.py) against the batched NumPy Levenberg-Marquardt
(measure/centroid.py fit_windows_lm) with scenes/gaussian_psf.py's model: the same algorithm written twice, one
star at a time in machine code and all stars at once in array operations. They must reach the same minimum."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stellarframe.measure.centroid import (CENTRE_STEP_TOL_PX, CENTRE_STEP_TOL_SIGMA, _covariance, fit_windows_lm,
                                           measure_centroids)
from stellarframe.measure.detect import detect_stars
from stellarframe.measure.gauss_fit_kernel import fit_gaussian_windows
from stellarframe.measure.image_io import read_image
from stellarframe.scenes.gaussian_psf import pixel_integrated_gaussian

DATA = Path(__file__).resolve().parents[1] / "data" / "real" / "starfields"

#: the two fits' centres may differ by this fraction of the centre's sigma: rounding (a different summation order,
#: C's erf against Cephes') moves an accept/reject test at the last step at most, where the step left is
#: CENTRE_STEP_TOL_SIGMA (1e-3 sigma); 1e-3 would pass a fit that stopped one step early, which is the point
#: of the stopping rule, so the test asks for a tenth of it
CENTRE_AGREEMENT_SIGMA = 1e-4
#: the covariances' agreement, each element relative to sqrt(C_ii C_jj) (a correlation near zero is a difference of
#: large sums): rounding over ~120 pixels' sums, far above it
COV_AGREEMENT_REL = 1e-6


def _assert_cov_close(a, b):
    d = np.sqrt(np.einsum("nii->ni", b))
    assert np.max(np.abs(a - b) / (d[:, :, None] * d[:, None, :])) < COV_AGREEMENT_REL


def _numpy_gauss_fit(data, wts_b, p, half, npar, gain, max_iter):
    """The reference: fit_windows_lm with the pixel-integrated Gaussian written as array operations."""
    size = 2 * half + 1
    P = size * size
    edges = np.arange(-half, half + 1, dtype=float) - 0.5

    def model_and_jac(q):
        k = len(q)
        Ex, dEx_du, dEx_ds = pixel_integrated_gaussian(q[:, 0, None], q[:, 4, None], edges, derivatives=True,
                                                       adjacent=True)
        Ey, dEy_dv, dEy_ds = pixel_integrated_gaussian(q[:, 1, None], q[:, 4, None], edges, derivatives=True,
                                                       adjacent=True)
        F = q[:, 2][:, None, None]
        psf = Ey[:, :, None] * Ex[:, None, :]
        m = (F * psf + q[:, 3][:, None, None]).reshape(k, P)
        J = np.empty((k, npar, P))
        J[:, 0] = (F * Ey[:, :, None] * dEx_du[:, None, :]).reshape(k, P)
        J[:, 1] = (F * dEy_dv[:, :, None] * Ex[:, None, :]).reshape(k, P)
        J[:, 2] = psf.reshape(k, P)
        J[:, 3] = 1.0
        if npar == 5:
            J[:, 4] = (F * (dEy_ds[:, :, None] * Ex[:, None, :] + Ey[:, :, None] * dEx_ds[:, None, :])).reshape(k, P)
        return m, J

    def clip(q):
        q[:, 4] = np.clip(q[:, 4], 0.25, 3 * half)
        q[:, 0:2] = np.clip(q[:, 0:2], -half, half)

    return fit_windows_lm(data, wts_b, p, model_and_jac, clip, npar, gain, max_iter)


def _synthetic(n, half, seed):
    """Gaussian stars of random centre, width and flux on a sky, with Poisson + read noise, some pixels masked."""
    rng = np.random.default_rng(seed)
    size = 2 * half + 1
    edges = np.arange(-half, half + 1, dtype=float) - 0.5
    c = rng.uniform(-0.5, 0.5, (n, 2))
    s = rng.uniform(0.6, 2.0, n)
    F = 10 ** rng.uniform(2.5, 5.0, n)
    B, rms = 100.0, 5.0
    Ex = pixel_integrated_gaussian(c[:, 0, None], s[:, None], edges, adjacent=True)
    Ey = pixel_integrated_gaussian(c[:, 1, None], s[:, None], edges, adjacent=True)
    truth = F[:, None, None] * Ey[:, :, None] * Ex[:, None, :] + B
    img = rng.poisson(truth).astype(float) + rng.normal(0, rms, truth.shape)
    wts = np.full(truth.shape, 1 / rms**2)
    wts[rng.random(truth.shape) < 0.02] = 0.0  # a few saturated / outside pixels
    p = np.stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), img.sum(axis=(1, 2)) - B * size**2,
                  np.full(n, B), np.full(n, 1.2)], 1)
    return img.reshape(n, -1), wts.reshape(n, -1), p


@pytest.mark.parametrize("npar", [4, 5])
@pytest.mark.parametrize("gain", [None, 2.0])
def test_kernel_matches_numpy_fit_on_synthetic_stars(npar, gain):
    half = 5
    data, wts, p0 = _synthetic(300, half, seed=11 + npar)
    p_ref, cov_ref, good_ref = _numpy_gauss_fit(data, wts, p0.copy(), half, npar, gain, 30)
    p_k, A_k, failed = fit_gaussian_windows(data, wts, p0.copy(), half, npar, gain, 30, CENTRE_STEP_TOL_SIGMA,
                                            CENTRE_STEP_TOL_PX)
    cov_k, good_k = _covariance(A_k, failed)
    np.testing.assert_array_equal(good_k, good_ref)
    assert good_k.sum() > 290
    sig = np.sqrt(cov_ref[good_ref][:, [0, 1], [0, 1]])
    assert np.max(np.abs(p_k[good_k, :2] - p_ref[good_ref, :2]) / sig) < CENTRE_AGREEMENT_SIGMA
    _assert_cov_close(cov_k[good_k], cov_ref[good_ref])


def test_kernel_matches_numpy_fit_on_a_real_photograph():
    """A JPEG's stars are not Gaussians (the fit converges linearly, some run to the iteration cap): the two fits
    still stop at the same place."""
    img = read_image(DATA / "test_5mp_g100_e50ms.jpg", keep_integer=True)
    det = detect_stars(img.data, psf_sigma_px=1.5, threshold_sigma=5.0, saturation_adu=img.saturation_adu)
    cen = measure_centroids(img.data, det.u_px, det.v_px, rms=det.rms, background=det.background, psf_sigma_px=1.5,
                            saturation_adu=img.saturation_adu)
    # the same windows and start measure_centroids hands the kernel, through the NumPy reference
    from stellarframe.measure.centroid import extract_windows, moment_centre

    half, s0 = 5, 1.5
    win = extract_windows(img.data, det.u_px, det.v_px, half)
    bkg0 = extract_windows(det.background, det.u_px, det.v_px, half, fill=0.0)[:, half, half]
    var_b = extract_windows(det.rms, det.u_px, det.v_px, half, fill=np.inf) ** 2
    valid = np.isfinite(win) & (win < img.saturation_adu if img.saturation_adu is not None else True)
    n = len(det.u_px)
    data = np.where(valid, win, 0.0).reshape(n, -1)
    hm = 3
    core = np.where(valid, win, bkg0[:, None, None])[:, half - hm:half + hm + 1, half - hm:half + hm + 1]
    _, F, du, dv = moment_centre(core, bkg0[:, None, None], hm)
    p0 = np.stack([np.clip(du, -1, 1), np.clip(dv, -1, 1), np.maximum(F, 1e-3), bkg0, np.full(n, s0)], 1)
    wts = np.where(valid & np.isfinite(var_b), 1.0 / np.where(var_b > 0, var_b, np.inf), 0.0).reshape(n, -1)
    p_ref, cov_ref, good_ref = _numpy_gauss_fit(data, wts, p0, half, 5, None, 30)
    ok_ref = good_ref & (p_ref[:, 2] > 0) & (np.abs(p_ref[:, 0]) < half - 0.5) & (np.abs(p_ref[:, 1]) < half - 0.5)
    np.testing.assert_array_equal(cen.ok, ok_ref)
    sig = np.sqrt(cov_ref[ok_ref][:, [0, 1], [0, 1]])
    err = np.abs(np.stack([cen.u_px - det.u_px - p_ref[:, 0], cen.v_px - det.v_px - p_ref[:, 1]], 1))[ok_ref] / sig
    assert err.max() < CENTRE_AGREEMENT_SIGMA
    _assert_cov_close(cen.cov_px2[ok_ref], cov_ref[ok_ref][:, :2, :2])
