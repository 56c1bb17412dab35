"""OpenCV distortion model against cv2.projectPoints, and the iterative inverse."""

import cv2
import numpy as np
import pytest

from stellarframe.scenes.camera import Intrinsics
from stellarframe.scenes.distortion import UndistortionError, distort, undistort
from stellarframe.scenes.model import Camera, Distortion

#: float64 evaluation of the same polynomial: differences are round-off (cv2 uses double too)
PROJECT_POINTS_TOL_PX = 1e-9
#: round trip pixel -> direction -> pixel over the format (Newton converges to ~1e-12 px)
ROUND_TRIP_TOL_PX = 1e-6


def _cv2_project(X, K, dist):
    pts, _ = cv2.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, np.asarray(dist, float))
    return pts.reshape(-1, 2)


@pytest.mark.parametrize("n_coeffs", [5, 8, 12, 14])
def test_forward_matches_projectPoints(n_coeffs):
    rng = np.random.default_rng(n_coeffs)
    scales = np.array([0.2, 0.05, 1e-3, 1e-3, 0.02, 0.05, 0.01, 0.005, 1e-3, 1e-4, 1e-3, 1e-4, 0.02, 0.02])
    for trial in range(20):
        dist = rng.normal(0, 1, 14) * scales
        dist[n_coeffs:] = 0
        X = np.column_stack([rng.uniform(-0.4, 0.4, 200), rng.uniform(-0.4, 0.4, 200), np.ones(200)])
        X *= rng.uniform(1, 1000, (200, 1))
        K = np.array([[3000.0, 0, 2047.5], [0, 3000.0, 1023.5], [0, 0, 1]])
        cam = Intrinsics(30.0, 0.01, 4096, 2048, 2047.5, 1023.5, tuple(dist))
        u, v, front = cam.project(X)
        ref = _cv2_project(X, K, dist[:n_coeffs])
        assert front.all()
        assert np.max(np.abs(u - ref[:, 0])) <= PROJECT_POINTS_TOL_PX
        assert np.max(np.abs(v - ref[:, 1])) <= PROJECT_POINTS_TOL_PX


def test_round_trip_whole_format_with_strong_distortion():
    cam_cfg = Camera(focal_length_mm=50.0, pixel_pitch_um=10.0, width_px=4000, height_px=3000,
                     principal_point_mm=(0.12, -0.08),
                     distortion=Distortion(k1=-0.25, k2=0.12, p1=3e-4, p2=3e-4, k3=-0.01, s1=1e-4, tau_x=0.01))
    cam = Intrinsics.from_camera(cam_cfg)
    uu, vv = np.meshgrid(np.linspace(-0.5, 3999.5, 81), np.linspace(-0.5, 2999.5, 61))
    rays = cam.rays(uu.ravel(), vv.ravel())
    u2, v2, _ = cam.project(rays)
    err = np.hypot(u2 - uu.ravel(), v2 - vv.ravel())
    assert err.max() <= ROUND_TRIP_TOL_PX


def test_undistort_refuses_a_folding_model():
    # k1 = -2 folds over at r ~ 0.4: no inverse for points beyond the fold
    with pytest.raises(UndistortionError):
        undistort(np.array([0.5]), np.array([0.5]), [-2.0, 0, 0, 0, 0])


def test_zero_distortion_is_identity():
    x, y = distort(np.array([0.1, -0.3]), np.array([0.2, 0.05]), [0.0] * 5)
    assert np.array_equal(x, [0.1, -0.3]) and np.array_equal(y, [0.2, 0.05])


#: the sensors' fixed-iteration inverse (12 steps) on a mild lens, against OpenCV's undistortPoints
#: iterated to convergence: both are float64 fixed points of the same map
KERNEL_INVERSE_TOL = 1e-12


@pytest.mark.parametrize("tilt", [False, True])
def test_array_kernel_inverse_matches_opencv(tilt):
    """kernels.undistort_xy (the one array-generic inverse, used by both Mitsuba sensors and the frame
    camera) against cv2.undistortPoints, with and without sensor tilt."""
    from stellarframe.scenes.kernels import distort_xy, undistort_xy

    rng = np.random.default_rng(7)
    dist = np.array([-0.02, 0.004, 2e-4, -1e-4, 0.0, 0, 0, 0, 1e-4, 0, -1e-4, 0,
                     0.01 if tilt else 0.0, -0.005 if tilt else 0.0])
    x, y = rng.uniform(-0.15, 0.15, 500), rng.uniform(-0.15, 0.15, 500)
    xd, yd = distort_xy(x, y, tuple(float(c) for c in dist))
    xu, yu = undistort_xy(xd, yd, tuple(float(c) for c in dist))
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-16)
    ref = cv2.undistortPoints(np.c_[xd, yd].reshape(-1, 1, 2), np.eye(3), dist, None, np.eye(3), np.eye(3),
                              crit).reshape(-1, 2)
    assert np.max(np.abs(xu - ref[:, 0])) < KERNEL_INVERSE_TOL
    assert np.max(np.abs(yu - ref[:, 1])) < KERNEL_INVERSE_TOL
    assert np.max(np.hypot(xu - x, yu - y)) < KERNEL_INVERSE_TOL
