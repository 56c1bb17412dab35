"""Detection (measure/detect.py): the local maxima are those of the dilation formulation; the boxes' median is
NumPy's."""

import cv2
import numpy as np
import pytest

from stellarframe.measure.detect import PEAK_CHUNK, _local_maxima, _median_last_axis


@pytest.mark.parametrize("r", [1, 2, 3])
@pytest.mark.parametrize("per_candidate", [0, 10**9], ids=["windows", "dilation"])
def test_local_maxima_equal_the_dilation_formulation(r, per_candidate, monkeypatch):
    """``filt >= cv2.dilate(filt, box)`` masked by the threshold (OpenCV's dilation ignores the border) against
    both of _local_maxima's ways (the windows around the candidates, forced by DILATE_PX_PER_CANDIDATE = 0, and
    its own dilation): plateaus, the image's edges and corners, chunked passes."""
    import stellarframe.measure.detect as detect

    rng = np.random.default_rng(r)
    f = rng.normal(size=(300, 420)).astype(np.float32)
    f[100:104, 200:204] = 9.0   # a plateau: every pixel of it is a maximum
    f[0, 5] = f[299, 419] = f[0, 0] = 8.0
    above = cv2.compare(f, np.full_like(f, 1.0), cv2.CMP_GE)
    dil = cv2.dilate(f, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
    ref = np.asarray(cv2.findNonZero(cv2.bitwise_and(above, cv2.compare(f, dil, cv2.CMP_GE)))).reshape(-1, 2)
    monkeypatch.setattr(detect, "PEAK_CHUNK", 997)  # several passes, the last one short
    monkeypatch.setattr(detect, "DILATE_PX_PER_CANDIDATE", per_candidate)
    u, v = _local_maxima(f, above, r)
    assert len(u) > 100 and np.array_equal(ref[:, 0], u) and np.array_equal(ref[:, 1], v)
    assert PEAK_CHUNK >= 1 << 16


def test_no_pixel_above_the_threshold_gives_no_peak():
    f = np.zeros((20, 30), np.float32)
    u, v = _local_maxima(f, np.zeros((20, 30), np.uint8), 2)
    assert u.size == 0 and v.size == 0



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
