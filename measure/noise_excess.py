"""The matched-filter image's noise excess over white noise, box by box (measure/detect.py raises its threshold by it).

A star field's matched filter has white-noise output rms ``rms * sum(k^2)`` only where the pixels' noise is white;
an 8-bit JPEG's blocks, an interpolated or quantised sky leave more in the filter's pass band than the pixels' rms
says, and the threshold has to rise with it there, not over the whole sky. :func:`filtered_noise_excess` measures it
in the background mesh's boxes; :class:`NoiseExcess` holds the boxes' ratios and evaluates them over the frame
bilinearly, as ``cv2.resize(ratio, (W, H), interpolation=cv2.INTER_LINEAR)`` does (the grid stretched over the
frame, half-pixel centres, clamped at the edges; tests/measure/test_detect.py compares the two). It is evaluated at
the pixels that need it (the peak kernel's candidates above the frame's lowest threshold, the peaks), not as a
full-resolution map: making that map took 0.5 ms of a 1.2 Mpx frame's 10 ms detection, and the peak kernel's search
read it at every candidate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .kernel_threads import KernelThreads, part_range, run_parts
from .mesh_median import median3x3_nearest

__all__ = ["NoiseExcess", "filtered_noise_excess", "excess_at", "NOISE_SAMPLE_STEP_PX", "NOISE_EXCESS_TOLERANCE",
           "NOISE_BOX_PX"]


#: the filtered image is sampled every this many pixels in each box for its spread (its correlation length is
#: the kernel's)
NOISE_SAMPLE_STEP_PX = 2
#: below this excess the white-noise threshold stands: a detector frame's filtered spread is 1.005-1.018 of it
#: (the stars' light and the mesh's own error in the MAD, scenes/qian-stellar.toml at PSF sigma 1-2 px)
NOISE_EXCESS_TOLERANCE = 1.1
#: the boxes over which the excess is measured: the background mesh's (measure/background.py)
NOISE_BOX_PX = 64
#: the filtered image's samples are taken this many bytes of box rows at a time (a 1.2 Mpx frame's 1.2 MB at once)
NOISE_CHUNK_BYTES = 2 * 1024 * 1024


def _median_last_axis(a: np.ndarray, keepdims: bool = False, in_place: bool = False) -> np.ndarray:
    """``np.median(a, axis=-1)`` of finite values, equal to it to the bit, by one single-``kth`` partition: for an
    even count NumPy's median partitions at two ``kth`` at once, which took 4.1 ms on the (15, 20, 1024) float32
    boxes of a 1.2 Mpx frame where one ``kth`` and the lower part's maximum take 0.9 ms (numpy/numpy#18298: median's
    overhead over ``partition``). ``in_place``: reorder ``a`` itself along the last axis instead of a copy (a
    4096^2 frame's samples are 16 MB, at the detection's peak memory)."""
    n = a.shape[-1]
    k = n // 2
    if in_place:
        a.partition(k, axis=-1)
        part = a
    else:
        part = np.partition(a, k, axis=-1)
    hi = part[..., k].copy()  # not a view of ``a``: the caller may subtract the median from ``a`` in place
    med = hi if n % 2 else (part[..., :k].max(axis=-1) + hi) / a.dtype.type(2)
    return med[..., None] if keepdims else med


def filtered_noise_excess(filt: np.ndarray, rms: np.ndarray, white_gain: float, box_px: int = NOISE_BOX_PX,
                          threads: KernelThreads | None = None):
    """How much noisier the matched-filter image is than white noise of the pixels' rms would make it, box by
    box: a :class:`NoiseExcess`, or None where nothing exceeds the tolerance.

    In each ``box_px`` box the ratio of the filtered image's robust spread (1.4826 MAD, sampled every
    :data:`NOISE_SAMPLE_STEP_PX` px; the stars are too few to move a median) to ``median(rms) * white_gain``; 1
    below :data:`NOISE_EXCESS_TOLERANCE` (the detector's own frames); median-filtered over 3 x 3 boxes and
    interpolated bilinearly over the frame (:class:`NoiseExcess`). Measured box by box so that a foreground (a roof,
    trees) raises the threshold where it is, not over the sky. An 8-bit JPEG of a star field measured 5-30 (its
    blocks keep the low frequencies the filter passes while its smoothing lowers the pixels' rms). ``threads``: the
    boxes' medians on these threads."""
    H, W = filt.shape
    box = int(max(8, min(box_px, H // 2 or 1, W // 2 or 1)))
    ny, nx = max(1, H // box), max(1, W // box)
    y0, x0 = (H - ny * box) // 2, (W - nx * box) // 2
    st = NOISE_SAMPLE_STEP_PX

    def boxes(a, step, b0=0, b1=ny):
        # box rows [b0, b1); strided view first, one float32 copy of the samples only (converting the whole frame
        # first cost a 4096^2 frame 1.7 s; float64 samples cost 100 MB at the chain's peak memory)
        v = np.asarray(a)[y0 + b0 * box:y0 + b1 * box, x0:x0 + nx * box].reshape(b1 - b0, box, nx, box)
        b = v[:, ::step, :, ::step].transpose(0, 2, 1, 3).reshape(b1 - b0, nx, -1)
        # the reshape has copied the strided samples (a second float32 copy cost a 4096^2 frame 16 MB at the
        # detection's peak memory); a single column of boxes sampled at every pixel is still a view of the frame,
        # and the medians below reorder their samples in place
        return b.astype(np.float32) if b.dtype != np.float32 or np.may_share_memory(b, a) else b

    # a band of box rows at a time, each box's spread its own: a 4096^2 frame's samples were 16 MB together, at the
    # detection's peak memory
    samples = ((box + st - 1) // st) ** 2
    band = max(1, NOISE_CHUNK_BYTES // (4 * samples * nx))
    spread = np.empty((ny, nx))

    def spread_rows(k, parts):
        # part k's box rows, the gathering, both medians and the deviations in one thread (NumPy's copies, ufuncs
        # and partitions release the GIL): one hand-over to the pool instead of one for each step
        lo, hi = part_range(k, parts, ny)
        for b0 in range(lo, hi, band):
            b1 = min(hi, b0 + band)
            f = boxes(filt, st, b0, b1)
            # the samples are this function's own copy and their order does not matter to a median: partitioned
            # in place
            f -= _median_last_axis(f, keepdims=True, in_place=True)
            np.abs(f, out=f)
            spread[b0:b1] = 1.4826 * _median_last_axis(f, in_place=True).astype(np.float64)

    run_parts(threads, spread_rows, ny)
    # the rms map is the background mesh's interpolation, smooth over a box: 16 samples a side give its median
    expected = _median_last_axis(boxes(rms, max(st, box // 16)), in_place=True).astype(np.float64) * white_gain
    ratio = np.where(expected > 0, spread / np.where(expected > 0, expected, 1.0), 1.0)
    ratio = np.where(ratio > NOISE_EXCESS_TOLERANCE, ratio, 1.0)
    if not np.any(ratio > 1.0):
        return None
    if ny >= 3 and nx >= 3:
        ratio = median3x3_nearest(ratio)
        if not np.any(ratio > 1.0):
            return None
    return NoiseExcess(ratio.astype(np.float32), _linear_axis(H, ny), _linear_axis(W, nx))


@dataclass(frozen=True)
class NoiseExcess:
    """The boxes' noise excess ``ratio`` (ny, nx), float32, >= 1, over an (H, W) frame, and each axis's bilinear
    pieces (:func:`_linear_axis`): ``rows`` (i0 (H,), i1 (H,), t (H,)), ``cols`` likewise for the W columns."""

    ratio: np.ndarray
    rows: tuple[np.ndarray, np.ndarray, np.ndarray]
    cols: tuple[np.ndarray, np.ndarray, np.ndarray]

    def at(self, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The excess at pixels (row ``v``, column ``u``) (N,), float32: :func:`excess_at`, as the peak kernel
        evaluates it."""
        return _at_points(np.ascontiguousarray(self.ratio, np.float64), *self.rows, *self.cols,
                          np.asarray(v, np.int64).ravel(), np.asarray(u, np.int64).ravel())

    def full_map(self) -> np.ndarray:
        """The excess at every pixel (H, W), float32 (for plots and tests; the detection evaluates it where it
        needs it)."""
        H, W = self.rows[0].size, self.cols[0].size
        v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
        return self.at(v.ravel(), u.ravel()).reshape(H, W)

    def lowest(self) -> float:
        """A lower bound of the excess at any pixel: the boxes' smallest ratio (a bilinear value is a convex
        combination of four box values, and rounding it to float32 cannot pass below a float32 bound)."""
        return float(self.ratio.min())


def _linear_axis(n_px: int, n_boxes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """OpenCV's INTER_LINEAR source positions for ``n_px`` pixels from ``n_boxes`` values along one axis: pixel x is
    at ``(x + 0.5) n_boxes / n_px - 0.5`` in box units, between boxes i0 = floor of it and i1 = i0 + 1 at the
    fraction t; clamped to the first and last box beyond their centres. Returns (i0, i1, t), each (n_px,)."""
    f = (np.arange(n_px) + 0.5) * (n_boxes / n_px) - 0.5
    i0 = np.floor(f).astype(np.int64)
    t = f - i0
    below, beyond = i0 < 0, i0 >= n_boxes - 1
    i0 = np.clip(i0, 0, n_boxes - 1)
    t[below | beyond] = 0.0
    i1 = np.minimum(i0 + 1, n_boxes - 1)
    return i0, i1, t


@numba.njit(cache=True, nogil=True)
def excess_at(grid, r0, r1, ty, c0, c1, tx, y, x):
    """The excess at pixel (row ``y``, column ``x``), float32: the bilinear combination of the four boxes' ratios
    ``grid`` (float64) with :func:`_linear_axis`'s pieces of each axis, in float64, rounded once. One formula for
    :meth:`NoiseExcess.at` and the peak kernel's threshold (measure/peak_kernel.py)."""
    t, u = ty[y], tx[x]
    top = grid[r0[y], c0[x]] * (1.0 - u) + grid[r0[y], c1[x]] * u
    bottom = grid[r1[y], c0[x]] * (1.0 - u) + grid[r1[y], c1[x]] * u
    return np.float32(top * (1.0 - t) + bottom * t)


@numba.njit(cache=True, nogil=True)
def _at_points(grid, r0, r1, ty, c0, c1, tx, v, u):
    out = np.empty(v.size, np.float32)
    for i in range(v.size):
        out[i] = excess_at(grid, r0, r1, ty, c0, c1, tx, v[i], u[i])
    return out

