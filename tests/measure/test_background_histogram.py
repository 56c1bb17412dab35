"""The background mesh's histogram path (whole counts) gives the sorted path's statistics.

measure/background.py computes an integer image's clipped statistics from per-box histograms instead of
sorted boxes; every quantity (the grouped median, the clipped mean and std, the clipping ranges) must be
the sorted form's, so the two paths are compared on skies that exercise each branch: an 8-bit JPEG's,
a Poisson sky of a few counts (the grouped median's half-count cases), a 16-bit sky with stars (the
clipping rounds) and a crowded box (the median fallback).
"""

from __future__ import annotations

import numpy as np
import pytest

from stellarframe.measure import background

from ..conftest import real_data

#: the two paths sum the same whole numbers in another order: float64 rounding only
ROUNDING_ADU = 1e-9


def _boxes(img: np.ndarray, box: int = 64) -> np.ndarray:
    ny, nx = img.shape[0] // box, img.shape[1] // box
    return img[:ny * box, :nx * box].reshape(ny, box, nx, box).transpose(0, 2, 1, 3).reshape(ny * nx, -1)


def _skies():
    from stellarframe.measure.image_io import read_image

    rng = np.random.default_rng(11)
    yield "8-bit JPEG", read_image(real_data("starfields") / "orion_belt.jpg").data
    yield "Poisson 2 counts", rng.poisson(2.0, (256, 320)).astype(float)
    # an odd lowest count: the histogram's bins start there, and half-way medians must still round to the
    # even count, not the even bin
    yield "Poisson 2 counts + 1", rng.poisson(2.0, (256, 320)).astype(float) + 1.0
    # counts 1-4 in equal numbers: the two middle values are 2 and 3, the median half-way
    yield "halves 1-4", rng.permutation(np.repeat([1.0, 2.0, 3.0, 4.0], 128 * 128 // 4)).reshape(128, 128)
    sky = rng.normal(1000.0, 8.0, (256, 256))
    yy, xx = np.mgrid[:256, :256]
    for u, v in rng.uniform(5, 250, (30, 2)):
        sky += 8e3 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / 4.5)
    yield "16-bit with stars", np.round(np.minimum(sky, 65535))
    crowded = rng.normal(200.0, 3.0, (128, 128))
    crowded[:64, :64] += rng.exponential(40.0, (64, 64))
    yield "crowded box", np.round(crowded)


@pytest.mark.parametrize("truncation", [True, False])
def test_histogram_path_equals_sorted_path(truncation):
    for name, img in _skies():
        blocks = _boxes(np.asarray(img, np.float32))
        fast = background._histogram_stats(blocks, 5, 3.0, truncation)
        assert fast is not None, name
        slow = background._sorted_stats(blocks, 5, 3.0, truncation, integer=True)
        np.testing.assert_allclose(fast[0], slow[0], rtol=0, atol=ROUNDING_ADU, err_msg=name)
        np.testing.assert_allclose(fast[1], slow[1], rtol=0, atol=ROUNDING_ADU, err_msg=name)


def test_wide_span_falls_back():
    """A 16-bit box spanning more bins than four per sample takes the sorted path (None here)."""
    rng = np.random.default_rng(3)
    blocks = rng.integers(0, 60000, (4, 256)).astype(np.float32)
    assert background._histogram_stats(blocks, 5, 3.0, True) is None
