"""Detection (measure/detect.py): the peaks are those of the threshold-and-dilation formulation; the boxes' median is
NumPy's."""

import cv2
import numpy as np
import pytest

from stellarframe.measure.noise_excess import NoiseExcess, _linear_axis, _median_last_axis
from stellarframe.measure.peak_kernel import threshold_peaks

#: the noise excess between the boxes, ours in float64 rounded to float32 against OpenCV's float32 arithmetic: a few
#: float32 ulps (1.2e-7 each) of values 1-30
EXCESS_AGREEMENT_REL = 1e-6


def _excess(rng, H, W, ny, nx):
    ratio = (1.0 + rng.uniform(0, 0.5, (ny, nx))).astype(np.float32)
    return NoiseExcess(ratio, _linear_axis(H, ny), _linear_axis(W, nx))


def _formulation(f, rms, excess, c, r, a, min_area):
    """The peaks as array operations: the float32 threshold map, OpenCV's comparison and dilation (its border
    ignores the outside, as the clipped box does), the area from clipped fancy indexing."""
    thr = rms * np.float32(c)
    if excess is not None:
        thr *= excess.full_map()
    above = cv2.compare(f, thr, cv2.CMP_GE)
    dil = cv2.dilate(f, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
    pts = cv2.findNonZero(cv2.bitwise_and(above, cv2.compare(f, dil, cv2.CMP_GE)))
    if pts is None:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pts = np.asarray(pts).reshape(-1, 2)
    u, v = pts[:, 0], pts[:, 1]
    H, W = f.shape
    off = np.arange(-a, a + 1)
    rr = np.clip(v[:, None, None] + off[None, :, None], 0, H - 1)
    cc = np.clip(u[:, None, None] + off[None, None, :], 0, W - 1)
    keep = (above[rr, cc] > 0).sum(axis=(1, 2)) >= min_area
    return u[keep], v[keep]


@pytest.mark.parametrize("r", [1, 2, 3])
@pytest.mark.parametrize("with_scale", [False, True])
def test_peaks_equal_the_dilation_formulation(r, with_scale):
    """Plateaus (every pixel of one is a maximum), the image's edges and corners, a threshold map that varies, a
    noise-excess map, single-pixel spikes that the area rejects."""
    rng = np.random.default_rng(r)
    f = rng.normal(size=(300, 420)).astype(np.float32)
    f[100:104, 200:204] = 9.0
    f[0, 5] = f[299, 419] = f[0, 0] = 8.0
    rms = (0.3 + 0.1 * np.sin(np.arange(420) / 50.0)[None, :] * np.ones((300, 1))).astype(np.float32)
    # a coarse excess grid, as the detection's boxes give (its rows and columns cut unevenly by the frame)
    excess = _excess(rng, 300, 420, 4, 7) if with_scale else None
    for min_area in (1, 3, 6):
        u, v = threshold_peaks(f, rms, excess, 3.1, r, 2, min_area)
        ru, rv = _formulation(f, rms, excess, 3.1, r, 2, min_area)
        assert len(u) > 20
        np.testing.assert_array_equal(u, ru)
        np.testing.assert_array_equal(v, rv)


def test_no_pixel_above_the_threshold_gives_no_peak():
    f = np.zeros((20, 30), np.float32)
    u, v = threshold_peaks(f, np.ones((20, 30), np.float32), None, 5.0, 2, 2, 3)
    assert u.size == 0 and v.size == 0


def test_many_peaks_grow_the_output():
    """More peaks than the kernel's first buffer (1,024): every one comes out, in row-major order."""
    f = np.zeros((200, 200), np.float32)
    f[::4, ::4] = 5.0
    u, v = threshold_peaks(f, np.ones((200, 200), np.float32), None, 1.0, 1, 0, 1)
    ru, rv = _formulation(f, np.ones((200, 200), np.float32), None, 1.0, 1, 0, 1)
    assert len(u) == 2500
    np.testing.assert_array_equal(u, ru)
    np.testing.assert_array_equal(v, rv)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n", [1, 2, 255, 256, 1024, 1025])
def test_median_by_one_partition_is_numpys_to_the_bit(dtype, n):
    """The noise excess's box medians (one partition and the lower part's maximum) against ``np.median``: even and
    odd counts, ties (values rounded to a few levels), both dtypes, with and without ``keepdims``."""
    rng = np.random.default_rng(n)
    a = rng.normal(size=(7, 5, n)).astype(dtype)
    a[0] = np.round(a[0] * 2)  # ties
    ref = np.median(a, axis=-1)
    got = _median_last_axis(a)
    assert got.dtype == ref.dtype and np.array_equal(got, ref)
    assert np.array_equal(_median_last_axis(a, keepdims=True), np.median(a, axis=-1, keepdims=True))
    # in place: the same median, and the array holds the same values reordered along the last axis
    b = a.copy()
    assert np.array_equal(_median_last_axis(b, keepdims=True, in_place=True), np.median(a, axis=-1, keepdims=True))
    assert np.array_equal(np.sort(b, axis=-1), np.sort(a, axis=-1))


@pytest.mark.parametrize("shape,grid", [((960, 1280), (15, 20)), ((300, 420), (4, 7)), ((97, 64), (1, 3))])
def test_noise_excess_is_opencvs_bilinear_resize(shape, grid):
    """NoiseExcess between its boxes is ``cv2.resize(ratio, (W, H), INTER_LINEAR)``: the map the detection made
    before it evaluated the excess at its pixels; and its lowest() bounds every pixel's value from below."""
    rng = np.random.default_rng(len(shape) + grid[1])
    ex = _excess(rng, *shape, *grid)
    ref = cv2.resize(ex.ratio, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
    got = ex.full_map()
    np.testing.assert_allclose(got, ref, rtol=EXCESS_AGREEMENT_REL, atol=0)
    assert got.min() >= np.float32(ex.lowest())
