"""Detector model: expected electrons -> digital numbers (ADU), deterministic by seed.

Order of operations (a CCD/CMOS pipeline): hot pixels and cosmic-ray tracks (optional) add to the
expected charge; photo-electrons and sky ~ Poisson(expected); the well
saturates at ``full_well_e``; read noise ~ Normal(0, read_noise_e) is added; divide by the gain,
add the bias; round and clip to the ADC range [0, 2^bits - 1].

Where most of the frame is a flat sky (its pixels' expected charge the frame's minimum, exactly), those
pixels draw their ADU from the exact distribution of that chain at the sky level (:func:`sky_distribution`:
one uniform deviate and a table look-up each); the rest take the general path above.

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

__all__ = ["saturation_adu", "apply_detector", "DetectorResult", "adu_dtype", "NOISE_BLOCK_ROWS", "thread_budget",
           "sky_distribution", "SkyDistribution"]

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
    expected_e : ndarray (H, W), float32 or float64
        Expected electrons per pixel, sky included.
    det : Detector
    rng : numpy Generator
        Source of the photon and read noise (None with ``noise=False``).
    noise : bool
        False gives the noise-free image (expected values, saturated and quantised).
    """
    # float32 frames stay float32 (a block at a time is widened where the noise is drawn): a float64 copy of
    # the frame would be the largest array of a campaign trial (134 MB at 4096^2)
    expected_e = np.asarray(expected_e)
    if expected_e.dtype not in (np.float32, np.float64):
        expected_e = expected_e.astype(np.float64)
    if noise and (det.hot_pixel_fraction > 0 or det.cosmic_rays > 0):
        expected_e = expected_e + _defects(expected_e.shape, det, rng)
    adu = np.empty(expected_e.shape, adu_dtype(det.bits))
    saturated = np.empty(expected_e.shape, bool)
    starts = range(0, expected_e.shape[0], NOISE_BLOCK_ROWS)
    seeds = (rng.integers(0, 2**63, size=len(starts)) if noise else np.zeros(len(starts), np.int64)).tolist()
    sky = sky_distribution(expected_e, det) if noise else None

    def convert(i0: int, seed: int) -> None:
        rows = slice(i0, i0 + NOISE_BLOCK_ROWS)
        _convert_block(expected_e[rows], det, np.random.default_rng(seed) if noise else None, adu[rows], saturated[rows],
                       sky)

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


@dataclass(frozen=True)
class SkyDistribution:
    """The exact distribution of a pixel's ADU where the expected charge is the frame's sky level and nothing
    else: ``values_adu`` (K,) with cumulative probabilities ``cdf`` (K,), and a guide table over ``GUIDE_BINS``
    equal bins of the unit interval (``guide_lo``, ``guide_hi`` (GUIDE_BINS,): the first and last index an
    inverse-CDF draw in that bin can take)."""

    level_e: float
    values_adu: np.ndarray
    cdf: np.ndarray
    guide_lo: np.ndarray
    guide_hi: np.ndarray

    def sample(self, u: np.ndarray) -> np.ndarray:
        """ADU for uniform deviates ``u`` in [0, 1) by inversion: the guide bin's index where its range is one
        value (all but ~K / GUIDE_BINS of the draws), a search of the CDF where it is not."""
        b = (u * GUIDE_BINS).astype(np.intp)
        idx = self.guide_lo[b]
        split = np.flatnonzero(idx != self.guide_hi[b])
        if split.size:
            flat = idx.reshape(-1)
            flat[split] = np.searchsorted(self.cdf, u.reshape(-1)[split], side="right")
        return self.values_adu[idx]


#: guide-table bins of a sky distribution (K ~ 100-1000 values: a draw needs a search in ~1 % of pixels or less)
GUIDE_BINS = 1 << 16
#: Poisson and read-noise support kept, in their sigmas (the mass beyond is below 1e-30)
SUPPORT_SIGMAS = 12.0
#: a sky table is used when it describes at least this fraction of the frame's pixels
SKY_TABLE_MIN_FRACTION = 0.5


def sky_distribution(expected_e: np.ndarray, det: Detector) -> SkyDistribution | None:
    """The distribution of the ADU of the frame's sky pixels (those whose expected charge is exactly the frame's
    minimum), or None where the frame has no such majority (a vignetted or graded sky) or the sky could
    saturate (then every pixel takes the general path).

    Why: photon noise, read noise, gain, bias and rounding of a pixel of expected charge lambda give a fixed
    discrete distribution of ADU, P(a) = sum_k Poisson(k; lambda) P(rint((k + N(0, read^2)) / gain + bias) = a),
    so a sky pixel needs one uniform deviate and a table look-up instead of a Poisson and a normal deviate
    (NumPy's Poisson sampler was 0.6 s of a 4096^2 frame's 1 s); the lit pixels take the general path. No
    library samples this convolution; the table is computed here from SciPy's Poisson and normal laws.
    """
    from scipy import special

    level = float(expected_e.min())
    if level <= 0 or np.count_nonzero(expected_e == level) < SKY_TABLE_MIN_FRACTION * expected_e.size:
        return None
    g, b, rn = det.gain_e_per_adu, det.bias_adu, det.read_noise_e
    spread = SUPPORT_SIGMAS * (np.sqrt(level) + 1.0)
    k = np.arange(max(0, int(np.floor(level - spread))), int(np.ceil(level + spread)) + 1)
    top = 2**det.bits - 1
    if k[-1] >= det.full_well_e:
        return None
    # scipy.stats.poisson.pmf's and norm.cdf's own formulas (docs/architecture.md "Imports")
    pk = np.exp(special.xlogy(k, level) - special.gammaln(k + 1) - level)
    lo_adu = int(np.floor((k[0] - SUPPORT_SIGMAS * rn) / g + b)) - 1
    hi_adu = int(np.ceil((k[-1] + SUPPORT_SIGMAS * rn) / g + b)) + 1
    if hi_adu >= top:
        return None
    a = np.arange(lo_adu, hi_adu + 1)
    if rn > 0:
        # P(rint(x) = a) = P(a - 1/2 <= x < a + 1/2) for a continuous x = (k + N) / g + b
        edges = ((np.r_[a - 0.5, a[-1] + 0.5] - b) * g)[None, :] - k[:, None]
        cum = special.ndtr(edges / rn)
        pa = pk @ np.diff(cum, axis=1)
    else:
        # no read noise: x = k / g + b exactly, rounded as the general path rounds it (np.rint: half to even)
        pa = np.bincount(np.rint(k / g + b).astype(np.int64) - lo_adu, weights=pk, minlength=a.size)
    if lo_adu < 0:  # the ADC's floor: what rounds below 0 reads 0, as np.clip makes it in the general path
        pa = np.r_[pa[:-lo_adu].sum() + pa[-lo_adu], pa[-lo_adu + 1:]]
        a = a[-lo_adu:]
    cdf = np.cumsum(pa / pa.sum())
    cdf[-1] = 1.0
    grid = np.arange(GUIDE_BINS + 1) / GUIDE_BINS
    ss = np.searchsorted(cdf, grid, side="right")
    return SkyDistribution(level, a, cdf, ss[:-1], np.minimum(ss[1:], a.size - 1))


def _convert_block(expected_e: np.ndarray, det: Detector, rng: np.random.Generator | None, adu_out: np.ndarray,
                   saturated_out: np.ndarray, sky: SkyDistribution | None = None) -> None:
    """One block of rows: expected e- (h, W) -> ADU and the saturation flags, written into the outputs (with
    ``sky``: its pixels from the sky's table, the others by the general path)."""
    if sky is None or rng is None:
        adu_out[...], saturated_out[...] = _general(expected_e, det, rng)
        return
    adu_out[...] = sky.sample(rng.random(expected_e.shape))
    saturated_out[...] = False
    lit = np.flatnonzero(expected_e.reshape(-1) != sky.level_e)
    if lit.size:
        a, sat = _general(expected_e.reshape(-1)[lit], det, rng)
        adu_out.reshape(-1)[lit] = a
        saturated_out.reshape(-1)[lit] = sat


def _general(expected_e: np.ndarray, det: Detector, rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray]:
    """Expected e- (any shape) -> (ADU as whole float64 values, saturated): Poisson, the well, read noise, gain
    and bias, rounding, the ADC's range."""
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
    saturated = well | (e >= top)
    np.clip(e, 0.0, top, out=e)
    return e, saturated
