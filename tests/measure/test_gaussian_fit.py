"""The compiled Gaussian fit (measure/gaussian_fit.py) against the batched NumPy Levenberg-Marquardt
(measure/centroid.py ``fit_windows_lm``) driven by the shared model function (scenes/gaussian_psf.py).

Both run the same iteration; they differ only in rounding (the C library's erf against SciPy's, and the order of
the sums), so a star ends at the same iterate unless the stopping rule's comparison falls the other way at
rounding level, which moves the centre by less than the rule's own tolerance."""

from __future__ import annotations

import numpy as np
import pytest

from stellarframe.measure.centroid import CENTRE_STEP_TOL_PX, CENTRE_STEP_TOL_SIGMA, fit_windows_lm
from stellarframe.measure.gaussian_fit import fit_gaussian_windows
from stellarframe.scenes.gaussian_psf import pixel_integrated_gaussian

#: the same iterate, up to rounding: parameters agree to this (relative)
SAME_ITERATE_RTOL = 1e-7
#: the centre's covariance at the same iterate, for the stars whose centre is determined at all (sigma below
#: DETERMINED_SIGMA_PX): the inverse of a normal matrix of condition up to 1e9 carries the sums' rounding times that
COV_RTOL = 1e-6
#: a pure-noise window's "centre" has a sigma of 1e4 px and a normal matrix at the edge of singular: not compared
DETERMINED_SIGMA_PX = 1.0
#: a star whose last step's comparison fell the other way stops one step apart: within two steps of the tolerance
STOP_APART_TOL_SIGMA = 2 * CENTRE_STEP_TOL_SIGMA
#: at most this fraction of stars may stop apart (rounding-level ties are rare)
STOP_APART_MAX_FRACTION = 0.02


def numpy_reference(data, wts_b, p, half, npar, gain, max_iter):
    """The batched fit with the model built from :func:`pixel_integrated_gaussian` (the renderer's function)."""
    size = 2 * half + 1
    P = size * size
    edges_row = np.arange(-half, half + 1, dtype=float) - 0.5

    def model_and_jac(q):
        k = len(q)
        edges = np.broadcast_to(edges_row, (k, size))
        Ex, dEx_du, dEx_ds = pixel_integrated_gaussian(q[:, 0, None], q[:, 4, None], edges, derivatives=True)
        Ey, dEy_dv, dEy_ds = pixel_integrated_gaussian(q[:, 1, None], q[:, 4, None], edges, derivatives=True)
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


def star_windows(rng, n, half, sigma_px, gain):
    """n noisy windows of pixel-integrated Gaussian stars (flux 300-30000 ADU on 100 ADU, read 5 ADU), some with a
    saturated core (zero weight) and a few of pure noise, and the fit's start (a pixel off, width 20 % off)."""
    size = 2 * half + 1
    edges = np.arange(-half, half + 1, dtype=float) - 0.5
    c = rng.uniform(-0.5, 0.5, (n, 2))
    flux = 10 ** rng.uniform(2.5, 4.5, n)
    flux[: n // 20] = 0.0
    Ex = pixel_integrated_gaussian(c[:, 0, None], sigma_px, edges[None, :])
    Ey = pixel_integrated_gaussian(c[:, 1, None], sigma_px, edges[None, :])
    mean = flux[:, None, None] * Ey[:, :, None] * Ex[:, None, :] + 100.0
    var = 25.0 + (mean - 100.0) / (gain or 1.0)
    data = mean + rng.normal(0, 1, mean.shape) * np.sqrt(var)
    wts = np.full(data.shape, 1 / 25.0)
    wts[data > 3000.0] = 0.0
    data = np.where(wts > 0, data, 0.0)
    p = np.stack([c[:, 0] + rng.uniform(-0.5, 0.5, n), c[:, 1] + rng.uniform(-0.5, 0.5, n), np.maximum(flux, 1.0),
                  np.full(n, 100.0), np.full(n, sigma_px * 1.2)], 1)
    return data.reshape(n, size * size), wts.reshape(n, size * size), p


@pytest.mark.parametrize("npar, gain, sigma_px", [(5, None, 1.5), (5, 2.0, 0.7), (4, 2.0, 1.2)])
def test_compiled_fit_is_the_numpy_fit(npar, gain, sigma_px):
    rng = np.random.default_rng(5 + npar)
    half = max(3, int(np.ceil(3 * sigma_px)))
    data, wts, p0 = star_windows(rng, 400, half, sigma_px, gain)
    p_ref, cov_ref, good_ref = numpy_reference(data, wts, p0.copy(), half, npar, gain, 30)
    p, cov, good = fit_gaussian_windows(data, wts, p0.copy(), half, npar, gain, 30, CENTRE_STEP_TOL_SIGMA,
                                        CENTRE_STEP_TOL_PX)
    np.testing.assert_array_equal(good, good_ref)
    same = np.all(np.isclose(p, p_ref, rtol=SAME_ITERATE_RTOL, atol=1e-9), axis=1)
    assert np.mean(~same) <= STOP_APART_MAX_FRACTION
    sig = np.sqrt(np.where(good_ref, cov_ref[:, 0, 0], np.inf))
    apart = np.abs(p[:, :2] - p_ref[:, :2]).max(axis=1)
    assert np.all(apart[good_ref] <= STOP_APART_TOL_SIGMA * sig[good_ref] + CENTRE_STEP_TOL_PX)
    g = good_ref & same & (sig < DETERMINED_SIGMA_PX)
    np.testing.assert_allclose(cov[g, :2, :2], cov_ref[g, :2, :2], rtol=COV_RTOL, atol=0)
    # the fits found the stars: the bright ones' centres within 5 of their sigmas of the truth is the fit's job,
    # tested in test_centroid.py; here only that most converged
    assert good_ref.mean() > 0.9
