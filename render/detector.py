"""Detector model: expected electrons -> digital numbers (ADU), deterministic by seed.

Order of operations (a CCD/CMOS pipeline): hot pixels and cosmic-ray tracks (optional) add to the
expected charge; photo-electrons and sky ~ Poisson(expected); the well
saturates at ``full_well_e``; read noise ~ Normal(0, read_noise_e) is added; divide by the gain,
add the bias; round and clip to the ADC range [0, 2^bits - 1].

The frame is converted in blocks of ``NOISE_BLOCK_ROWS`` rows on a thread pool (NumPy's generators
and ufuncs release the GIL): each block draws from its own generator, seeded from the caller's, so
the image depends on the seed and the block layout only, never on the number of cores; and no
frame-sized temporary is made (a 4096^2 frame's were 134 MB each).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from stellarframe.scenes.model import Detector

__all__ = ["saturation_adu", "apply_detector", "DetectorResult", "adu_dtype", "NOISE_BLOCK_ROWS", "thread_budget"]

#: rows per block of the detector's conversion (a 2048-wide block of 128 rows: 2 MB of float64, in cache)
NOISE_BLOCK_ROWS = 128


@dataclass(frozen=True)
class DetectorResult:
    adu: np.ndarray          # (H, W) integer image
    saturated: np.ndarray    # (H, W) bool: full well or ADC ceiling reached


def saturation_adu(det: Detector) -> float:
    """The level (ADU) at and above which a pixel may be saturated, for the ``SATURATE`` card and the
    measure stage's flags.

    The well clips the charge at ``full_well_e`` *before* the read noise is added (as on a CCD: the
    read-out amplifier sees the full well), so a saturated pixel reads ``full_well / gain + bias``
    give or take the read noise; the ADC tops out at ``2^bits - 1``. The threshold sits 5 read-noise
    sigmas below the well's level: a threshold *at* it misses about half of the saturated pixels, and
    a star whose few saturated pixels all read low passes as unsaturated with a clipped, biased core
    (found in the gopss-stellar campaign: one such star in ~1 trial of 8 raised dec's
    empirical/predicted precision ratio to 1.08).
    """
    well = det.full_well_e / det.gain_e_per_adu + det.bias_adu - 5.0 * det.read_noise_e / det.gain_e_per_adu
    return float(min(2**det.bits - 1, well))


def adu_dtype(bits: int):
    """Smallest unsigned dtype that holds a ``bits``-bit ADC."""
    return np.uint8 if bits <= 8 else np.uint16 if bits <= 16 else np.uint32


def _defects(shape, det: Detector, rng: np.random.Generator) -> np.ndarray:
    """Hot pixels (exponentially distributed excess) and straight cosmic-ray tracks, in e-."""
    H, W = shape
    extra = np.zeros(shape)
    n_hot = int(round(det.hot_pixel_fraction * H * W))
    if n_hot:
        idx = rng.choice(H * W, n_hot, replace=False)
        extra.flat[idx] += rng.exponential(det.hot_pixel_e, n_hot)
    for _ in range(det.cosmic_rays):
        length = rng.uniform(1, 15)
        ang = rng.uniform(0, np.pi)
        y0, x0 = rng.uniform(0, H), rng.uniform(0, W)
        t = np.linspace(0, length, max(2, int(length * 2)))
        ys = np.clip((y0 + t * np.sin(ang)).astype(int), 0, H - 1)
        xs = np.clip((x0 + t * np.cos(ang)).astype(int), 0, W - 1)
        extra[ys, xs] = det.cosmic_ray_e * rng.uniform(0.5, 1.5)
    return extra


def apply_detector(expected_e: np.ndarray, det: Detector, rng: np.random.Generator | None,
                   *, noise: bool = True) -> DetectorResult:
    """Turn an image of expected electrons (stars + sky) into ADU.

    Parameters
    ----------
    expected_e : ndarray (H, W), float
        Expected electrons per pixel, sky included.
    det : Detector
    rng : numpy Generator
        Source of the photon and read noise (None with ``noise=False``).
    noise : bool
        False gives the noise-free image (expected values, saturated and quantised).
    """
    expected_e = np.asarray(expected_e, np.float64)
    if noise and (det.hot_pixel_fraction > 0 or det.cosmic_rays > 0):
        expected_e = expected_e + _defects(expected_e.shape, det, rng)
    adu = np.empty(expected_e.shape, adu_dtype(det.bits))
    saturated = np.empty(expected_e.shape, bool)
    starts = range(0, expected_e.shape[0], NOISE_BLOCK_ROWS)
    seeds = (rng.integers(0, 2**63, size=len(starts)) if noise else np.zeros(len(starts), np.int64)).tolist()

    def convert(i0: int, seed: int) -> None:
        rows = slice(i0, i0 + NOISE_BLOCK_ROWS)
        _convert_block(expected_e[rows], det, np.random.default_rng(seed) if noise else None, adu[rows], saturated[rows])

    workers = min(len(starts), thread_budget())
    if workers > 1:
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(convert, starts, seeds))
    else:
        for i0, seed in zip(starts, seeds):
            convert(i0, seed)
    return DetectorResult(adu, saturated)


def thread_budget() -> int:
    """Threads the conversion may use: the cores this process may run on, or fewer where ``OMP_NUM_THREADS``
    says so (the convention BLAS and OpenMP follow; Dask sets it to 1 in its workers, which are one per
    core: more threads there only contend)."""
    cores = len(os.sched_getaffinity(0))
    try:
        return max(1, min(cores, int(os.environ.get("OMP_NUM_THREADS", cores))))
    except ValueError:
        return cores


def _convert_block(expected_e: np.ndarray, det: Detector, rng: np.random.Generator | None, adu_out: np.ndarray,
                   saturated_out: np.ndarray) -> None:
    """One block of rows: expected e- (h, W) -> ADU and the saturation flags, written into the outputs."""
    if rng is not None:
        e = rng.poisson(expected_e).astype(np.float64)
    else:
        e = np.array(expected_e, dtype=np.float64)
    well = e >= det.full_well_e
    np.minimum(e, det.full_well_e, out=e)
    if rng is not None and det.read_noise_e > 0:
        # float32 deviates (NumPy's float32 ziggurat, half the cost): 24 bits resolve a read-noise sigma finely
        e += det.read_noise_e * rng.standard_normal(e.shape, dtype=np.float32)
    e /= det.gain_e_per_adu
    e += det.bias_adu
    top = float(2**det.bits - 1)
    np.rint(e, out=e)
    np.logical_or(well, e >= top, out=saturated_out)
    np.clip(e, 0.0, top, out=e)
    adu_out[...] = e
