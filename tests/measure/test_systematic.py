"""Operational corrections (measure/systematic.py) against their truths."""

from __future__ import annotations

import numpy as np

from stellarframe.measure.systematic import (aberration_correction_mm, apply_comparator, calibrate_distortion,
                                             distort_plate, fit_comparator, undistort_plate)
from stellarframe.scenes.kernels import lorentz_aberrate_xyz

#: undistortion inverts cv2.projectPoints to rounding, mm
INVERSE_MM = 1e-9
#: first-order aberration at v/c = 2.6e-5 leaves (v/c)^2 f ~ 0.2 nm
FIRST_ORDER_UM = 1e-3


def _pts(n=300, seed=1):
    rng = np.random.default_rng(seed)
    return rng.uniform(-220, 220, n), rng.uniform(-110, 110, n)


def test_undistortion_inverts_opencv_projection():
    x, y = _pts()
    c = [-2e-4, 1e-4, 1e-5, -2e-5, 3e-5]
    dx, dy = distort_plate(x, y, c, 304.8, (0.01, -0.02))
    ux, uy = undistort_plate(dx, dy, c, 304.8, (0.01, -0.02))
    assert np.max(np.abs(ux - x)) < INVERSE_MM and np.max(np.abs(uy - y)) < INVERSE_MM
    assert np.max(np.hypot(dx - x, dy - y)) > 0.01  # the distortion is real (tens of um)


def test_calibration_recovers_the_coefficients():
    x, y = _pts(400)
    true = np.array([-2e-4, 1e-4, 1e-5, -2e-5])
    mx, my = distort_plate(x, y, true, 304.8)
    est, cov = calibrate_distortion(x, y, mx, my, 304.8, n_coeffs=4)
    assert np.allclose(est, true, rtol=1e-6, atol=1e-12)
    rng = np.random.default_rng(3)
    est2, cov2 = calibrate_distortion(x, y, mx + rng.normal(0, 1e-3, x.size), my + rng.normal(0, 1e-3, x.size), 304.8)
    z = (est2 - true) / np.sqrt(np.diag(cov2))
    assert np.all(np.abs(z) < 4)


def test_first_order_aberration_correction_against_the_exact_boost():
    f = 304.8
    x, y = _pts()
    v = np.array([7650.0, -300.0, 40.0])
    d = np.c_[x, -y, np.full_like(x, f)]
    d /= np.linalg.norm(d, axis=1)[:, None]
    a = np.stack(lorentz_aberrate_xyz(d[:, 0], d[:, 1], d[:, 2], tuple(v / 299_792_458.0), np), axis=1)
    ax, ay = f * a[:, 0] / a[:, 2], -f * a[:, 1] / a[:, 2]
    cx, cy = aberration_correction_mm(ax, ay, f, v)
    assert np.max(np.hypot(cx - x, cy - y)) * 1e3 < FIRST_ORDER_UM
    assert np.max(np.hypot(ax - x, ay - y)) * 1e3 > 5.0  # ~8-10 um before


def test_comparator_calibration_recovers_a_cubic_error():
    gx, gy = np.meshgrid(np.arange(-220, 221, 10.0), np.arange(-110, 111, 10.0))
    gx, gy = gx.ravel(), gy.ravel()

    def comparator(x, y):  # a cubic reading error of a few um
        return x + 2e-3 * (x / 250) ** 3 - 1e-3 * (y / 250), y + 1.5e-3 * (x / 250) * (y / 250) ** 2

    rx, ry = comparator(gx, gy)
    coef = fit_comparator(rx, ry, gx, gy)
    x, y = _pts()
    cx, cy = apply_comparator(coef, *comparator(x, y))
    assert np.max(np.hypot(cx - x, cy - y)) * 1e3 < 0.05
