"""The centroid Cramer-Rao bound against closed forms."""

import numpy as np
import pytest

from stellarframe.measure.crlb import crlb_centroid, fisher_information, snr


def test_photon_limited_limit_is_sigma2_over_n():
    """B = r = 0 and sigma >> 1 px: sigma_u^2 -> sigma^2 / N; pixelisation adds ~1/12 px^2."""
    for sigma in (3.0, 5.0, 8.0):
        for N in (1e3, 1e5):
            su, sv = crlb_centroid(N, sigma, 0.0, 0.0)
            closed = sigma / np.sqrt(N)
            assert su == pytest.approx(closed, rel=1.0 / (24 * sigma**2) + 2e-3)
            assert sv == pytest.approx(su, rel=1e-9)


def test_background_limited_limit():
    """B >> peak: var(u) -> 8 pi sigma^4 B / N^2 (Thomas et al. 2006; well-sampled Gaussian)."""
    sigma, N, B = 4.0, 1e3, 1e4
    su, _ = crlb_centroid(N, sigma, B, 0.0)
    closed = np.sqrt(8 * np.pi * sigma**4 * B / N**2)
    assert su == pytest.approx(closed, rel=0.02)


def test_read_noise_acts_as_background():
    a = crlb_centroid(2000, 1.0, 100.0, 5.0)[0]
    b = crlb_centroid(2000, 1.0, 125.0, 0.0)[0]
    assert a == pytest.approx(b, rel=1e-9)


def test_fisher_is_symmetric_positive_and_estimating_sigma_costs_little_at_the_centre():
    I = fisher_information(5000, 1.0, 50, 3, 0.3, -0.2, fit_sigma=True)
    assert np.allclose(I, I.T) and np.all(np.linalg.eigvalsh(I) > 0)
    s4 = crlb_centroid(5000, 1.0, 50, 3, 0.0, 0.0)[0]
    s5 = crlb_centroid(5000, 1.0, 50, 3, 0.0, 0.0, fit_sigma=True)[0]
    assert s5 == pytest.approx(s4, rel=1e-6)  # at a pixel centre, by symmetry


def test_snr_definition():
    assert snr(100.0, 1.0, 0.0) == pytest.approx(10.0)
