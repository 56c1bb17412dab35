"""The mesh's 3 x 3 median filter (measure/mesh_median.py) against ``scipy.ndimage.median_filter(size=3,
mode="nearest")``: to the bit on grids of every small shape, with ties (whole counts) and without, and a grid with
a NaN handed to SciPy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import median_filter

from stellarframe.measure.mesh_median import median3x3_nearest


@pytest.mark.parametrize("shape", [(3, 3), (3, 7), (8, 3), (15, 20), (64, 64)])
def test_equals_scipys_median_filter(shape):
    rng = np.random.default_rng(sum(shape))
    for grid in (rng.normal(100.0, 5.0, shape), np.round(rng.normal(20.0, 2.0, shape))):  # distinct values; ties
        got = median3x3_nearest(grid)
        assert got.dtype == np.float64 and np.array_equal(got, median_filter(grid, size=3, mode="nearest"))


def test_a_nan_grid_and_other_dtypes_are_scipys():
    rng = np.random.default_rng(2)
    grid = rng.normal(0.0, 1.0, (6, 9))
    grid[2, 4] = np.nan
    assert np.array_equal(median3x3_nearest(grid), median_filter(grid, size=3, mode="nearest"), equal_nan=True)
    g32 = rng.normal(0.0, 1.0, (5, 5)).astype(np.float32)
    got = median3x3_nearest(g32)
    assert got.dtype == np.float32 and np.array_equal(got, median_filter(g32, size=3, mode="nearest"))
