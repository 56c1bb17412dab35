"""The kernels cut into parts on threads (measure/kernel_threads.py) give the serial result to the bit: each part
writes its own stars, rows or boxes, so nothing but the order of the work may change, and nothing may depend on it."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from stellarframe.measure.centroid import measure_centroids
from stellarframe.measure.detect import detect_stars
from stellarframe.measure.image_io import read_image
from stellarframe.measure.kernel_threads import kernel_threads, part_range, run_parts

DATA = Path(__file__).resolve().parents[1] / "data" / "real" / "starfields"


def test_parts_cover_the_items_in_order_and_run_on_the_pool():
    with kernel_threads(3) as threads:
        assert threads is not None and threads.parts == 3
        got = run_parts(threads, lambda k, n: (k, n, part_range(k, n, 10), threading.current_thread().name), 10)
    assert [g[:3] for g in got] == [(0, 3, (0, 3)), (1, 3, (3, 6)), (2, 3, (6, 10))]
    assert got[0][3] == threading.current_thread().name  # part 0 in the caller's thread
    assert all(g[3].startswith("stellarframe-kernel") for g in got[1:])
    # an input smaller than the parts' minimum is not cut; one thread is no pool
    with kernel_threads(2) as threads:
        assert run_parts(threads, lambda k, n: (k, n), 15, min_items_per_part=8) == [(0, 1)]
    with kernel_threads(1) as threads:
        assert threads is None


@pytest.mark.parametrize("name,n_threads", [("test_5mp_g100_e50ms.jpg", 2), ("orion_trees.jpg", 3),
                                             ("hale_bopp.jpg", 2)])
def test_threaded_detection_and_centroids_equal_the_serial_ones(name, n_threads):
    # a 1.2 Mpx frame with a noise-excess map, a foreground, a crowded comet field; three threads cut unevenly
    img = read_image(DATA / name, keep_integer=True)
    kw = dict(psf_sigma_px=1.5, threshold_sigma=5.0, saturation_adu=img.saturation_adu)
    serial = detect_stars(img.data, **kw)
    with kernel_threads(n_threads) as threads:
        threaded = detect_stars(img.data, threads=threads, **kw)
        assert serial.u_px.size > 20
        for field in ("u_px", "v_px", "snr_filter", "flags", "background", "rms"):
            assert np.array_equal(getattr(serial, field), getattr(threaded, field), equal_nan=True), field
        args = (img.data, serial.u_px, serial.v_px)
        ckw = dict(rms=serial.rms, background=serial.background, psf_sigma_px=1.5, saturation_adu=img.saturation_adu)
        a = measure_centroids(*args, **ckw)
        b = measure_centroids(*args, threads=threads, **ckw)
    for field in ("u_px", "v_px", "cov_px2", "flux", "sigma_psf_px", "ok"):
        assert np.array_equal(getattr(a, field), getattr(b, field), equal_nan=True), field
