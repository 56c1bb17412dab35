"""The detection's threshold, local maxima and minimum area in one compiled pass (measure/detect.py).

A pixel of the matched-filter image ``filt`` is a candidate where ``filt >= rms * c * scale`` (the threshold: the
rms map times the white-noise factor, times the noise excess where there is one (measure/noise_excess.py, evaluated
at the pixel), all float32 as NumPy forms them); a peak where it is also the maximum of ``filt`` over its (2r + 1)^2
box clipped to the image (the ``filt >= cv2.dilate(filt, box)`` formulation, plateaus included); kept where at least
``min_area`` pixels of its (2a + 1)^2 neighbourhood, indices clipped to the image as NumPy's fancy indexing with
``np.clip`` does, are candidates too. Peaks come out in row-major order. tests/measure/test_detect.py checks them
against that formulation built from OpenCV's dilation and comparison.

Written by hand, compiled by Numba, because the array form made four frame-sized passes (the threshold map, the
comparison, the dilation or the candidates' windows, the area's gathers: ~3-4 ms of a 1.2 Mpx frame's detection),
where one pass needs to read only ``filt`` wherever it is below the frame's lowest threshold (float32 products are
monotonic, so that bound never passes a pixel the exact test would keep): the sky, almost everywhere.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from .kernel_threads import KernelThreads, part_range, run_parts
from .noise_excess import NoiseExcess, excess_at

__all__ = ["threshold_peaks"]


class _Excess(NamedTuple):
    """The noise excess as the kernel reads it (a NamedTuple: Numba compiles its fields' access); ``has`` False and
    one-element arrays for none."""

    has: bool
    grid: np.ndarray  # (ny, nx) float64
    r0: np.ndarray
    r1: np.ndarray
    ty: np.ndarray
    c0: np.ndarray
    c1: np.ndarray
    tx: np.ndarray

    @staticmethod
    def of(excess: NoiseExcess | None) -> "_Excess":
        if excess is None:
            i, t = np.zeros(1, np.int64), np.zeros(1)
            return _Excess(False, np.ones((1, 1)), i, i, t, i, i, t)
        return _Excess(True, np.ascontiguousarray(excess.ratio, np.float64), *excess.rows, *excess.cols)


@numba.njit(cache=True, nogil=True)
def _above(filt, rms, ex, c, y, x):
    thr = rms[y, x] * c
    if ex.has:
        thr *= excess_at(ex.grid, ex.r0, ex.r1, ex.ty, ex.c0, ex.c1, ex.tx, y, x)
    return filt[y, x] >= thr


@numba.njit(cache=True, nogil=True)
def _peaks(filt, rms, ex, c, floor, r, a, min_area, y_lo, y_hi):
    # the peaks in rows [y_lo, y_hi); their boxes and neighbourhoods read the rows around them
    H, W = filt.shape
    us = np.empty(1024, np.int64)
    vs = np.empty(1024, np.int64)
    n = 0
    for y in range(y_lo, y_hi):
        for x in range(W):
            f = filt[y, x]
            if f < floor or not _above(filt, rms, ex, c, y, x):
                continue
            peak = True
            for yy in range(max(y - r, 0), min(y + r + 1, H)):
                for xx in range(max(x - r, 0), min(x + r + 1, W)):
                    g = filt[yy, xx]
                    if g > f or g != g:  # a NaN in the box: its maximum is NaN, and no pixel equals it
                        peak = False
                        break
                if not peak:
                    break
            if not peak:
                continue
            area = 0
            for dy in range(-a, a + 1):
                yy = min(max(y + dy, 0), H - 1)
                for dx in range(-a, a + 1):
                    xx = min(max(x + dx, 0), W - 1)
                    if filt[yy, xx] >= floor and _above(filt, rms, ex, c, yy, xx):
                        area += 1
            if area < min_area:
                continue
            if n == us.size:
                us = np.concatenate((us, np.empty(n, np.int64)))
                vs = np.concatenate((vs, np.empty(n, np.int64)))
            us[n], vs[n] = x, y
            n += 1
    return us[:n], vs[:n]


#: a thread's band of the frame is at least this many rows
MIN_ROWS_PER_THREAD = 64


def threshold_peaks(filt: np.ndarray, rms: np.ndarray, excess: NoiseExcess | None, threshold_factor: float, r: int,
                    a: int, min_area: int, threads: KernelThreads | None = None, *, rms_lowest: float | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Peaks of ``filt`` above ``rms * threshold_factor * excess`` with at least ``min_area`` such pixels near
    them.

    Parameters
    ----------
    filt, rms : ndarray (H, W), float32
        The matched-filter image and the noise map (the image's units).
    excess : NoiseExcess, optional
        The noise excess (measure/noise_excess.py); None for none.
    threshold_factor : float
        The threshold in units of ``rms`` (threshold_sigma times the filter's white-noise gain), rounded to float32
        as the array form rounds it.
    r : int
        The local maximum's box half-size, px.
    a, min_area : int
        The area's neighbourhood half-size (px) and the candidates it must hold.
    threads : KernelThreads, optional
        Search bands of rows on these threads (their peaks joined in band order: the same row-major list).
    rms_lowest : float, optional
        ``rms.min()`` when the caller has it (the background mesh finds it while it makes the map,
        measure/background.py ``rms_map_and_lowest``: a 1.2 Mpx map's pass 0.1-0.2 ms, a 4096^2 one's 67 MB).

    Returns
    -------
    u, v : ndarray (N,) int64
        Peak columns and rows, row-major.
    """
    filt = np.ascontiguousarray(filt, np.float32)
    rms = np.ascontiguousarray(rms, np.float32)
    c = np.float32(threshold_factor)
    ex = _Excess.of(excess)
    # the lowest threshold anywhere: float32 products are monotonic, so min(rms) c min(excess) <= rms c excess at
    # every pixel, and a pixel below it is below its own threshold
    floor = np.float32(rms.min() if rms_lowest is None else rms_lowest) * c
    if excess is not None:
        floor = floor * np.float32(excess.lowest())
    H = filt.shape[0]

    def band(k, parts):
        return _peaks(filt, rms, ex, c, np.float32(floor), int(r), int(a), int(min_area), *part_range(k, parts, H))

    found = run_parts(threads, band, H, MIN_ROWS_PER_THREAD)
    if len(found) == 1:
        return found[0]
    return np.concatenate([u for u, _ in found]), np.concatenate([v for _, v in found])
