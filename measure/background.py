"""Background and noise maps (SExtractor-style mesh: sigma-clipped statistics in boxes).

The image is cut into ``box_px`` boxes; in each, a 3-sigma-clipped mode and rms are computed, the
mesh is median-filtered (3 x 3) against boxes spoilt by bright stars, and interpolated to full
resolution by a bicubic spline through the box centres (SExtractor's scheme).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .clipped_histogram import histogram_clipped_stats
from .kernel_threads import KernelThreads
from .mesh_median import median3x3_nearest
from .mesh_spline import natural_curvature, spline_map

__all__ = ["background_maps", "background_mesh", "BackgroundMesh"]


#: std of a unit Gaussian truncated at +-3 sigma (the clipped std is divided by it)
_TRUNC3 = 0.98658
#: the rms of rounding to whole counts (a uniform error over one count): the floor of an integer image's noise
QUANTUM_RMS_ADU = 1.0 / np.sqrt(12.0)
#: at most this many pixels per box enter the statistics (a regular subsample: 1024 values give
#: the rms to ~2 %, and sorting 16 M pixels would dominate the detection time)
_MAX_SAMPLES = 1024
#: boxes whose statistics are computed together (bounds the sorted samples' memory: 512 x 1024 float64 values)
MESH_CHUNK_BOXES = 512
#: the rms map's floor (image units): a flat float sky clips to an rms of 0, whose threshold would pass every pixel
RMS_FLOOR = 1e-6


def _clipped_stats(blocks: np.ndarray, rounds: int = 5, k: float = 3.0, max_samples: int = _MAX_SAMPLES,
                   truncation_correction: bool = True, integer: bool = False, threads: KernelThreads | None = None):
    """Background and rms of each row of ``blocks`` (M, n) after k-sigma clipping.

    Rows are sorted once; clipping then only moves the [lo, hi) index range, and the clipped mean
    and std come from cumulative sums in O(1) per row. The background is SExtractor's mode
    estimate ``2.5 median - 1.5 mean`` (the median where the two disagree by > 0.3 sigma, a
    crowded box); the rms is the clipped std corrected for the truncation.

    ``integer``: the values are whole counts, and the median is the grouped data's, interpolated
    within its count (``m - 1/2 + (n/2 - below) / at``): the plain median of counts is a whole number,
    up to half a count off, and the mode estimate multiplies that by 2.5 (an 8-bit sky of rms one count
    had its background a count low in whole meshes, and 500 false detections).

    ``threads``: the histogram path's boxes on these threads (measure/kernel_threads.py); the sorted path runs in
    this thread.
    """
    step = max(1, blocks.shape[1] // max_samples)
    if integer:
        hist = _histogram_stats(blocks[:, ::step], rounds, k, truncation_correction, threads)
        if hist is not None:
            return hist
    return _sorted_stats(blocks[:, ::step], rounds, k, truncation_correction, integer)


def _sorted_stats(values: np.ndarray, rounds: int, k: float, truncation_correction: bool, integer: bool):
    """:func:`_clipped_stats` on sorted rows (any values)."""
    s = np.sort(values, axis=1).astype(np.float64)
    m, n = s.shape
    rows = np.arange(m)
    c1 = np.concatenate([np.zeros((m, 1)), np.cumsum(s, axis=1)], 1)
    c2 = np.concatenate([np.zeros((m, 1)), np.cumsum(s * s, axis=1)], 1)
    lo = np.zeros(m, np.int64)
    hi = np.full(m, n, np.int64)
    cols = np.arange(n)

    def stats(lo, hi, clipped):
        cnt = np.maximum(hi - lo, 1)
        med = 0.5 * (s[rows, lo + (cnt - 1) // 2] + s[rows, np.minimum(lo + cnt // 2, n - 1)])
        if integer:
            inside = (cols[None, :] >= lo[:, None]) & (cols[None, :] < hi[:, None])
            mid = np.round(med)
            below = np.sum(inside & (s < mid[:, None] - 0.5), axis=1)
            at = np.maximum(np.sum(inside & (np.abs(s - mid[:, None]) < 0.5), axis=1), 1)
            med = mid - 0.5 + (0.5 * cnt - below) / at
        mean = (c1[rows, hi] - c1[rows, lo]) / cnt
        var = np.maximum((c2[rows, hi] - c2[rows, lo]) / cnt - mean**2, 0.0)
        std = np.sqrt(var) / (_TRUNC3 if clipped and truncation_correction else 1.0)
        return med, mean, std

    return _clip_and_mode(stats, lo, hi, lambda x: np.sum(s < x[:, None], axis=1),
                          lambda x: np.sum(s <= x[:, None], axis=1), rounds, k)


def _clip_and_mode(stats, lo, hi, count_less, count_at_most, rounds: int, k: float):
    """The k-sigma clipping rounds and SExtractor's mode estimate, on either form of the sorted rows.

    ``stats(lo, hi, clipped) -> (median, mean, std)`` of each row's index range [lo, hi);
    ``count_less(x)`` / ``count_at_most(x)``: per row, how many values are < x / <= x.
    Returns (background, rms) per row."""
    med, mean, std = stats(lo, hi, False)
    for _ in range(rounds):
        half = k * np.maximum(std, 1e-12)
        nlo = np.asarray(count_less(med - half), np.int64)
        nhi = np.maximum(np.asarray(count_at_most(med + half), np.int64), nlo + 1)
        if np.array_equal(nlo, lo) and np.array_equal(nhi, hi):
            break
        lo, hi = nlo, nhi
        med, mean, std = stats(lo, hi, True)
    crowded = np.abs(mean - med) > 0.3 * np.maximum(std, 1e-12)
    return np.where(crowded, med, 2.5 * med - 1.5 * mean), std


#: the histogram path is taken while the per-box histograms hold at most this many bins per sample (an 8-bit
#: or narrow 16-bit sky; a 16-bit frame spanning 60,000 counts in 4,096 boxes would need 2.5e8 bins)
_MAX_BINS_PER_SAMPLE = 4


def _histogram_stats(values: np.ndarray, rounds: int, k: float, truncation_correction: bool,
                     threads: KernelThreads | None = None):
    """:func:`_clipped_stats` for whole counts from per-row histograms (measure/clipped_histogram.py: the same
    statistics on the same sorted rows, without sorting), or None where the histograms would be too large."""
    m, n = values.shape
    lo_v = float(values.min())
    span = int(values.max() - lo_v) + 1
    if m * (span + 1) > _MAX_BINS_PER_SAMPLE * m * n + 65536:
        return None
    return histogram_clipped_stats(values, lo_v, span, rounds, k, truncation_correction, threads)


@dataclass(frozen=True)
class BackgroundMesh:
    """The box statistics of an image before interpolation: ``background`` and ``rms`` (ny, nx), median-filtered,
    in the image's units, for an (H, W) image whose boxes cover its central (hh, ww) region from (y0, x0).

    Its full-resolution maps (:meth:`background_map`, :meth:`rms_map`) are made on demand, each the same array
    every time it is asked for: the detection holds one of them at a time beside its filtered image."""

    background: np.ndarray
    rms: np.ndarray
    shape: tuple[int, int]
    covered: tuple[int, int, int, int]  # hh, ww, y0, x0
    interpolant: MeshInterpolant

    def background_map(self, threads: KernelThreads | None = None) -> np.ndarray:
        """The background level (H, W), float32; ``threads``: the spline's rows on these threads."""
        return _upsample(self.background, self.interpolant, threads)

    def subtracted(self, image: np.ndarray, threads: KernelThreads | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The background map (H, W) and ``image`` minus it (H, W), both float32 (``cv2.subtract(image, map,
        dtype=cv2.CV_32F)``): one pass over the frame where the spline is evaluated at every pixel."""
        bkg, sub = _upsample(self.background, self.interpolant, threads, minuend=image)
        return bkg, sub

    def rms_map(self, threads: KernelThreads | None = None) -> np.ndarray:
        """The noise rms (H, W), float32, at least :data:`RMS_FLOOR`; ``threads``: the spline's rows on these
        threads."""
        return _upsample(self.rms, self.interpolant, threads, floor=RMS_FLOOR)

    def rms_map_and_lowest(self, threads: KernelThreads | None = None) -> tuple[np.ndarray, np.float32]:
        """:meth:`rms_map` and its smallest value (``map.min()``, float32; NaN where the map has one), found while
        the map is made: the detection's threshold floor without another pass over the frame."""
        return _upsample(self.rms, self.interpolant, threads, floor=RMS_FLOOR, lowest=True)


def background_mesh(image: np.ndarray, box_px: int = 64, *, truncation_correction: bool = True,
                    threads: KernelThreads | None = None) -> BackgroundMesh:
    """The box statistics of ``image`` (H, W) (:class:`BackgroundMesh`); :func:`background_maps` interpolates them.
    ``threads``: an integer image's boxes on these threads (measure/kernel_threads.py)."""
    H, W = image.shape
    box = int(max(8, min(box_px, H // 2 or 1, W // 2 or 1)))
    ny, nx = max(1, H // box), max(1, W // box)
    hh, ww = ny * box, nx * box
    # boxes over the central hh x ww region; the remainder at the edges is filled by replication
    y0, x0 = (H - hh) // 2, (W - ww) // 2
    sub = image[y0:y0 + hh, x0:x0 + ww]
    # a regular subsample of each box (rows and columns strided alike) before any copy is made;
    # small images (< 4 Mpx) use every pixel: there the subsample's noise would show
    max_samples = _MAX_SAMPLES if H * W > 4_000_000 else box * box
    st = max(1, int(np.sqrt(box * box / max_samples)))
    view = np.asarray(sub).reshape(ny, box, nx, box)[:, ::st, :, ::st]
    blocks = view.transpose(0, 2, 1, 3).reshape(ny * nx, -1)
    # an 8- or 16-bit file's counts are whole by their type; a float image is tested (a rendered frame in ADU)
    integer = bool(np.issubdtype(blocks.dtype, np.integer) or np.array_equal(blocks, np.round(blocks)))
    # a chunk of boxes at a time (each box's statistics are its own): a 4096^2 frame's 4096 boxes at once held
    # 170 MB of sorted samples and their cumulative sums, more than the frame's maps
    stats = [_clipped_stats(blocks[i:i + MESH_CHUNK_BOXES], max_samples=max_samples,
                            truncation_correction=truncation_correction, integer=integer, threads=threads)
             for i in range(0, len(blocks), MESH_CHUNK_BOXES)]
    med = np.concatenate([m for m, _ in stats])
    rms = np.concatenate([r for _, r in stats])
    if integer:
        # integer counts (an 8-bit or 16-bit file): the noise cannot be measured below the quantum, and a flat sky
        # of one value clips to an rms of 0 (an 8-bit frame gave thousands of detections at SNR 1e8); the
        # rounding itself is uniform noise of 1/sqrt(12) ADU
        rms = np.maximum(rms, QUANTUM_RMS_ADU)
    med = med.reshape(ny, nx)
    rms = rms.reshape(ny, nx)
    if ny >= 3 and nx >= 3:
        med = median3x3_nearest(med)
        rms = median3x3_nearest(rms)
    return BackgroundMesh(med, rms, (H, W), (hh, ww, y0, x0), mesh_interpolant(ny, nx, H, W, hh, ww, y0, x0))


def background_maps(image: np.ndarray, box_px: int = 64, *, truncation_correction: bool = True
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Background level and rms maps of ``image`` (H, W), same shape, same units (float32).

    ``truncation_correction`` divides the clipped std by 0.98658 (the std of a unit Gaussian cut
    at +-3 sigma), which makes the rms unbiased; SExtractor does not, so its emulation
    (:mod:`.isophotal`) turns it off.
    """
    mesh = background_mesh(image, box_px, truncation_correction=truncation_correction)
    return mesh.background_map(), mesh.rms_map()


@dataclass(frozen=True)
class MeshInterpolant:
    """How a mesh's box values become its full-resolution map: natural bicubic splines through the box centres
    (measure/mesh_spline.py), evaluated on the pixels (``step`` 1) or on the centres of ``step`` x ``step`` cells
    and resampled bilinearly; ``curvature`` None for a single box, a single row or a single column of boxes
    (interpolated directly). Made once per mesh: the background and the rms maps are the same map of different
    values."""

    nodes: tuple[np.ndarray, np.ndarray]  # the box centres (cy (ny,), cx (nx,)), px
    spacing: tuple[float, float]          # box_y, box_x, px
    curvature: tuple[np.ndarray, np.ndarray] | None  # natural_curvature of each axis ((ny, ny), (nx, nx))
    queries: tuple[np.ndarray, np.ndarray]  # the rows and columns the spline is evaluated at, px
    step: int
    shape: tuple[int, int]


def mesh_interpolant(ny: int, nx: int, H: int, W: int, hh: int, ww: int, y0: int, x0: int) -> MeshInterpolant:
    """:class:`MeshInterpolant` of an (ny, nx) mesh whose boxes cover the (hh, ww) region from (y0, x0) of an
    (H, W) image: natural bicubic splines through the box centres, extrapolated to the edges (as SExtractor
    does); evaluated on a grid of 8 px and resampled bilinearly for images above 4 Mpx."""
    box_y, box_x = hh / ny, ww / nx
    cy = y0 + (np.arange(ny) + 0.5) * box_y - 0.5
    cx = x0 + (np.arange(nx) + 0.5) * box_x - 0.5
    step = 1 if H * W <= 4_000_000 else 8
    if step == 1:
        yq, xq = np.arange(H, dtype=float), np.arange(W, dtype=float)
    else:
        yq = (np.arange(-(-H // step)) + 0.5) * step - 0.5  # centres of 8 x 8 cells
        xq = (np.arange(-(-W // step)) + 0.5) * step - 0.5
    curvature = None
    if ny >= 2 and nx >= 2:
        curvature = (natural_curvature(ny, box_y), natural_curvature(nx, box_x))
    return MeshInterpolant((cy, cx), (box_y, box_x), curvature, (yq, xq), step, (H, W))


def _upsample(mesh: np.ndarray, it: MeshInterpolant, threads: KernelThreads | None = None, floor: float | None = None,
              minuend: np.ndarray | None = None, lowest: bool = False):
    """The full-resolution (H, W) float32 map of the box values ``mesh`` (ny, nx) by the interpolant ``it``, raised
    to ``floor`` where below it; with ``minuend`` (H, W) also ``minuend - map`` (float32); with ``lowest`` also the
    map's smallest value (``map.min()``, float32), last. The spline evaluated at every pixel does all of it in its
    own pass (measure/mesh_spline.py), its rows on ``threads``."""
    if it.step == 1 and it.curvature is not None:
        cy, cx = it.nodes
        return spline_map(mesh, (cy[0], it.spacing[0], it.curvature[0]), (cx[0], it.spacing[1], it.curvature[1]),
                          *it.queries, threads=threads, floor=floor, minuend=minuend, lowest=lowest)
    out = _upsample_map(mesh, it, threads)
    # the floor only where the map reaches it: NumPy's float32 maximum took a 1.2 Mpx map 1.0-1.5 ms, its
    # minimum 0.12 ms (a NaN map stays NaN either way)
    # the minimum only where it is wanted (a 4096^2 map is 67 MB to read)
    least = (out.min() if out.size else np.float32(np.inf)) if floor is not None or lowest else None
    if floor is not None and least < floor:
        np.maximum(out, np.float32(floor), out=out)
        least = np.float32(floor)  # the map's minimum after the floor (no NaN: a NaN minimum is not below it)
    result = (out,) if minuend is None else (out, cv2.subtract(minuend, out, dtype=cv2.CV_32F))
    if lowest:
        result = result + (np.float32(least),)
    return result[0] if len(result) == 1 else result


def _upsample_map(mesh: np.ndarray, it: MeshInterpolant, threads: KernelThreads | None) -> np.ndarray:
    """:func:`_upsample`'s map alone."""
    H, W = it.shape
    ny, nx = mesh.shape
    if ny * nx == 1:
        return np.full((H, W), float(mesh[0, 0]), np.float32)
    cy, cx = it.nodes
    if ny == 1 or nx == 1:  # a single row or column of boxes: 1-D interpolation
        if ny == 1:
            row = np.interp(np.arange(W), cx, mesh[0])
            return np.broadcast_to(row[None, :], (H, W)).astype(np.float32)
        col = np.interp(np.arange(H), cy, mesh[:, 0])
        return np.broadcast_to(col[:, None], (H, W)).astype(np.float32)
    assert it.curvature is not None
    grid = spline_map(mesh, (cy[0], it.spacing[0], it.curvature[0]), (cx[0], it.spacing[1], it.curvature[1]),
                      *it.queries, threads=threads)
    if it.step == 1:
        return grid
    # cv2.resize samples the coarse grid at (x + 0.5) / 8 - 0.5: exactly the cell centres of the grid
    full = cv2.resize(grid, (grid.shape[1] * it.step, grid.shape[0] * it.step), interpolation=cv2.INTER_LINEAR)
    return full[:H, :W]
