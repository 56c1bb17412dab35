"""The pixel-integrated Gaussian (scenes/gaussian_psf.py): its adjacent-pixel evaluation is the per-pixel one to the
bit, and both integrate the Gaussian (closed-form limits)."""

from __future__ import annotations

import numpy as np
from scipy import integrate, stats

from stellarframe.scenes.gaussian_psf import pixel_integrated_gaussian

#: quad's absolute error on a pixel's share of a unit Gaussian (its own estimate is below 1e-14)
QUAD_ABS_TOL = 1e-12


def test_adjacent_edges_give_the_same_bits():
    rng = np.random.default_rng(3)
    c = rng.uniform(-1, 1, (50, 1))
    s = rng.uniform(0.3, 4.0, (50, 1))
    edges = np.arange(-6, 7, dtype=float) - 0.5
    per_pixel = pixel_integrated_gaussian(c, s, np.broadcast_to(edges, (50, edges.size)), derivatives=True)
    adjacent = pixel_integrated_gaussian(c, s, edges, derivatives=True, adjacent=True)
    for a, b in zip(per_pixel, adjacent):
        assert a.shape == b.shape == (50, edges.size)
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pixel_integrated_gaussian(c, s, edges), pixel_integrated_gaussian(c, s, edges, adjacent=True))


def test_pixel_shares_are_the_gaussians_integrals():
    c, s = 0.23, 0.8
    edges = np.arange(-4, 5, dtype=float) - 0.5
    E = pixel_integrated_gaussian(np.array([[c]]), np.array([[s]]), edges, adjacent=True)[0]
    ref = [integrate.quad(lambda x: stats.norm.pdf(x, c, s), e, e + 1)[0] for e in edges]
    np.testing.assert_allclose(E, ref, rtol=0, atol=QUAD_ABS_TOL)
