"""The background mesh's clipped statistics of whole counts, from per-box histograms, compiled.

measure/background.py's boxes of an integer image (an 8- or 16-bit file, a rendered frame in whole ADU) get their
k-sigma-clipped grouped median, mean and std from histograms instead of sorted samples: a box's i-th smallest
value is the bin where its cumulative count passes i, and the sum of its i smallest values is the bins' cumulative
sum below that bin plus the rest of it, so every index-range quantity of the sorted form is two look-ups
(measure/background.py `_clipped_stats`). The clipping rounds and SExtractor's mode estimate are background.py's
``_clip_and_mode``, step for step, including its stopping rule: the rounds stop when no box of the chunk moves its
range, so a box is clipped (and its std corrected for the truncation) for as long as any box of its chunk is.
tests/measure/test_background_histogram.py checks the result against the sorted path to 1e-9 ADU.

Hand-written, compiled by Numba: no library clips by histogram, and the same computation in NumPy (one
``np.bincount`` over all boxes, then searches over the cumulative tables, ~40 array operations a round) took
10 ms of a 1.2 Mpx frame's 28 ms detection, where the histogram's ~1 M increments and the rounds' few thousand
look-ups take ~1 ms.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .kernel_threads import KernelThreads, part_range, run_parts

__all__ = ["histogram_clipped_stats"]

#: std of a unit Gaussian truncated at +-3 sigma (background.py's _TRUNC3; the clipped std is divided by it)
_TRUNC3 = 0.98658


@numba.njit(cache=True, nogil=True)
def _tables(values, lo_v, span):
    """Per row: the cumulative count below each bin ``C[v] = #{t < v}`` and the cumulative sums of the values and
    their squares below it (m, span + 1), in bins (the value minus ``lo_v``). All are whole numbers below 2^53:
    exact in float64, whatever the order of the sums."""
    m, n = values.shape
    C = np.zeros((m, span + 1))
    S1 = np.zeros((m, span + 1))
    S2 = np.zeros((m, span + 1))
    lo = int(lo_v)
    # four interleaved histograms: consecutive samples of a sky fall in the same few bins, and one histogram's
    # increments wait on each other (1.3 ms against 0.9 for a 1.2 Mpx frame's 300 x 4096 samples)
    h = np.zeros((4, span), np.int64)
    for r in range(m):
        h[:, :] = 0
        j = 0
        while j + 4 <= n:
            h[0, int(values[r, j]) - lo] += 1
            h[1, int(values[r, j + 1]) - lo] += 1
            h[2, int(values[r, j + 2]) - lo] += 1
            h[3, int(values[r, j + 3]) - lo] += 1
            j += 4
        while j < n:
            h[0, int(values[r, j]) - lo] += 1
            j += 1
        for v in range(span):
            count = h[0, v] + h[1, v] + h[2, v] + h[3, v]
            C[r, v + 1] = C[r, v] + count
            S1[r, v + 1] = S1[r, v] + count * float(v)
            S2[r, v + 1] = S2[r, v] + count * float(v) * float(v)
    return C, S1, S2


@numba.njit(cache=True, nogil=True)
def _value_bin(C, r, i):
    """The bin of row r's i-th smallest value (i in [0, n]; n gives the bin past the last): the number of bins v
    with C[v + 1] <= i."""
    return np.searchsorted(C[r, 1:], i, side="right")


@numba.njit(cache=True, nogil=True)
def _prefix(C, T, r, i, power):
    """Sum of row r's i smallest values' ``power``: whole bins below, then the part of bin v."""
    v = _value_bin(C, r, i)
    return T[r, v] + (i - C[r, v]) * float(v) ** power


@numba.njit(cache=True, nogil=True)
def _count_below(C, r, x, span):
    """#{t < x} in row r for real x (whole counts: t < x is t < ceil x)."""
    return C[r, int(min(max(math.ceil(x), 0), span))]


@numba.njit(cache=True, nogil=True)
def _stats(C, S1, S2, r, lo, hi, n, span, lo_v, clipped, truncation):
    """(grouped median, mean, std) of row r's sorted index range [lo, hi), in bins: background.py's
    ``_sorted_stats`` quantities."""
    cnt = max(hi - lo, 1)
    a = _value_bin(C, r, min(lo + (cnt - 1) // 2, n - 1))
    b = _value_bin(C, r, min(lo + cnt // 2, n - 1))
    # rounded in counts, not bins: half-way cases go to the even count, as in the sorted path
    mid = np.rint(0.5 * (a + b) + lo_v) - lo_v
    c_mid = min(max(_count_below(C, r, mid, span), lo), hi)
    at = max(min(max(_count_below(C, r, mid + 1, span), lo), hi) - c_mid, 1)
    med = mid - 0.5 + (0.5 * cnt - (c_mid - lo)) / at
    s1 = _prefix(C, S1, r, hi, 1) - _prefix(C, S1, r, lo, 1)
    s2 = _prefix(C, S2, r, hi, 2) - _prefix(C, S2, r, lo, 2)
    mean = s1 / cnt
    var = max(s2 / cnt - mean * mean, 0.0)
    std = math.sqrt(var) / (_TRUNC3 if clipped and truncation else 1.0)
    return med, mean, std


@numba.njit(cache=True, nogil=True)
def _clip(values, lo_v, span, rounds, k, truncation):
    m, n = values.shape
    C, S1, S2 = _tables(values, lo_v, span)
    lo = np.zeros(m, np.int64)
    hi = np.full(m, n, np.int64)
    nlo = np.zeros(m, np.int64)
    nhi = np.zeros(m, np.int64)
    med, mean, std = np.empty(m), np.empty(m), np.empty(m)
    for r in range(m):
        med[r], mean[r], std[r] = _stats(C, S1, S2, r, 0, n, n, span, lo_v, False, truncation)
    for _ in range(rounds):
        moved = False
        for r in range(m):
            half = k * max(std[r], 1e-12)
            nlo[r] = int(_count_below(C, r, med[r] - half, span))
            # t <= y is t < floor(y) + 1 for whole counts
            nhi[r] = max(int(_count_below(C, r, math.floor(med[r] + half) + 1, span)), nlo[r] + 1)
            moved = moved or nlo[r] != lo[r] or nhi[r] != hi[r]
        if not moved:
            break
        for r in range(m):
            lo[r], hi[r] = nlo[r], nhi[r]
            med[r], mean[r], std[r] = _stats(C, S1, S2, r, lo[r], hi[r], n, span, lo_v, True, truncation)
    bkg = np.empty(m)
    for r in range(m):
        crowded = abs(mean[r] - med[r]) > 0.3 * max(std[r], 1e-12)
        bkg[r] = (med[r] if crowded else 2.5 * med[r] - 1.5 * mean[r]) + lo_v
    return bkg, std


#: a thread's share of the mesh is at least this many boxes
MIN_BOXES_PER_THREAD = 32


def histogram_clipped_stats(values: np.ndarray, lo_v: float, span: int, rounds: int, k: float,
                            truncation_correction: bool, threads: KernelThreads | None = None
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Clipped background (SExtractor's mode estimate, the median in a crowded box) and rms of each row.

    Parameters
    ----------
    values : ndarray (M, n), integer or whole-valued float
        The boxes' samples, in the image's counts.
    lo_v : float
        The smallest value over all rows (bin 0).
    span : int
        Bins: the largest value minus ``lo_v``, plus one.
    rounds, k : int, float
        Clipping rounds at most, and the clip at ``k`` std about the median.
    truncation_correction : bool
        Divide a clipped std by the std of a unit Gaussian cut at +-3 sigma.
    threads : KernelThreads, optional
        Rows in contiguous shares on these threads. The same statistics: the rounds stop when no row of a share
        moves, and a row that did not move computes the same range again in any later round.

    Returns
    -------
    background, rms : ndarray (M,), float64, in the image's counts
    """
    def share(j, parts):
        lo, hi = part_range(j, parts, len(values))
        return _clip(values[lo:hi], float(lo_v), int(span), int(rounds), float(k), bool(truncation_correction))

    found = run_parts(threads, share, len(values), MIN_BOXES_PER_THREAD)
    if len(found) == 1:
        return found[0]
    return np.concatenate([b for b, _ in found]), np.concatenate([r for _, r in found])
