"""The background mesh's 3 x 3 median filter (SExtractor's filtering of the box statistics, measure/background.py and
measure/noise_excess.py), compiled.

``scipy.ndimage.median_filter(grid, size=3, mode="nearest")``: each cell becomes the median of its 3 x 3
neighbourhood, the grid's edge rows and columns repeated beyond it. The median of nine values is one of them, so
any exact selection gives SciPy's value to the bit (tests/measure/test_mesh_median.py). Written by hand because
SciPy's filter costs ~90 us a call on a 1.2 Mpx frame's 15 x 20 mesh, nearly all of it the call's set-up (three
calls a detection), where the loop over 300 cells takes a few microseconds. A grid with a NaN goes to SciPy: the
order of NaN among the nine is SciPy's own.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["median3x3_nearest"]


def median3x3_nearest(grid: np.ndarray) -> np.ndarray:
    """``scipy.ndimage.median_filter(grid, size=3, mode="nearest")`` of a 2-D grid (ny, nx), in its dtype (float64
    compiled, any other by SciPy)."""
    g = np.asarray(grid)
    if g.ndim != 2 or g.dtype != np.float64 or np.isnan(g).any():
        from scipy.ndimage import median_filter  # imported where it is used (a campaign worker's imports)

        return median_filter(g, size=3, mode="nearest")
    return _median3x3(np.ascontiguousarray(g))


@numba.njit(cache=True, nogil=True)
def _median3x3(g):
    ny, nx = g.shape
    out = np.empty((ny, nx))
    w = np.empty(9)
    for i in range(ny):
        for j in range(nx):
            n = 0
            for di in range(-1, 2):
                r = min(max(i + di, 0), ny - 1)
                for dj in range(-1, 2):
                    w[n] = g[r, min(max(j + dj, 0), nx - 1)]
                    n += 1
            # insertion sort of the nine (no NaN: a total order), the fifth is the median
            for a in range(1, 9):
                v = w[a]
                b = a - 1
                while b >= 0 and w[b] > v:
                    w[b + 1] = w[b]
                    b -= 1
                w[b + 1] = v
            out[i, j] = w[4]
    return out
