"""Both camera kinds through the same contract (scenes/camera_model.py): the stellar camera
(ForwardModel, strongly distorted) and the terrain frame camera (FrameCamera, every effect on)."""

from __future__ import annotations

import numpy as np
import pytest

from stellarframe.scenes.camera_model import CameraModel
from stellarframe.scenes.forward import ForwardModel
from stellarframe.scenes.loader import load_scene
from stellarframe.scenes.terrain_frame import terrain_frame

from ..conftest import SCENES

#: pixels -> rays -> project lands on the same pixels (both inverses iterate to ~1e-9 px)
ROUND_TRIP_TOL_PX = 1e-6
#: the ray passes through the world point it was built from: directions (stellar) to 1e-12 rad,
#: ground points (terrain) within 1 mm of the ray's line at 300 km range
RAY_THROUGH_POINT_TOL = {"stellar": 1e-12, "terrain": 1e-3}
#: the Jacobian against central differences of project(), relative to its largest element
#: (central differences of step h err by ~h^2 f''' / 6: 1e-8 for the stellar camera's h)
JACOBIAN_REL_TOL = 1e-6
#: Monte Carlo of the pixel covariance through ideal_from_pixel: N draws estimate a variance with a
#: relative standard error sqrt(2 / N); the band is 4 of them (a 1-in-15,000 false alarm per element)
MC_DRAWS = 4000
MC_VARIANCE_BAND = 4 * np.sqrt(2 / MC_DRAWS)


def _stellar():
    sc = load_scene(SCENES / "qian-stellar.toml", ["camera.distortion.k1=-0.25", "camera.distortion.k2=0.12",
                                                   "camera.distortion.p1=3e-4", "camera.distortion.p2=3e-4",
                                                   "camera.distortion.tau_x=0.01"])
    return ForwardModel(sc), sc.camera


def _terrain():
    fr = terrain_frame(load_scene(SCENES / "gopss-terrain.toml"))
    return fr.camera, fr.scene.camera


@pytest.fixture(scope="module", params=["stellar", "terrain"])
def camera(request):
    cam, spec = _stellar() if request.param == "stellar" else _terrain()
    return request.param, cam, spec


def _pixels(spec, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, spec.width_px - 1, n), rng.uniform(0, spec.height_px - 1, n)


def _points(kind, cam, u, v):
    """World points seen at pixels (u, v): stellar directions, or terrain ground points on the rays."""
    o, d = cam.rays(u, v)
    if kind == "stellar":
        return d
    # a point 300-320 km down each ray (below the relief top, above the ground)
    return o + d * np.linspace(1e3, 3e3, len(u))[:, None]


def test_both_implement_the_interface(camera):
    assert isinstance(camera[1], CameraModel)


def test_rays_of_projected_points_pass_through_them(camera):
    kind, cam, spec = camera
    u, v = _pixels(spec, 300)
    x = _points(kind, cam, u, v)
    uu, vv, seen = cam.project(x)
    assert seen.all()
    assert np.max(np.hypot(uu - u, vv - v)) < ROUND_TRIP_TOL_PX
    o, d = cam.rays(uu, vv)
    if kind == "stellar":
        miss = np.linalg.norm(d - x, axis=1)
    else:  # distance of the point from the ray's line (straight below the top of the relief)
        w = x - o
        miss = np.linalg.norm(w - (w * d).sum(1)[:, None] * d, axis=1)
    assert np.max(miss) < RAY_THROUGH_POINT_TOL[kind]


def test_jacobian_against_central_differences(camera):
    kind, cam, spec = camera
    u, v = _pixels(spec, 40, seed=1)
    x = _points(kind, cam, u, v)
    J = cam.jacobian(x)
    h = 1e-5 if kind == "stellar" else 2.0  # unit vectors / metres
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        up, vp, _ = cam.project(x + e)
        um, vm, _ = cam.project(x - e)
        num = np.stack([(up - um), (vp - vm)], 1) / (2 * h)
        scale = np.max(np.abs(J), axis=(1, 2))
        assert np.max(np.abs(J[:, :, k] - num) / scale[:, None]) < JACOBIAN_REL_TOL, (kind, k)


def test_covariance_propagation_against_monte_carlo(camera):
    kind, cam, spec = camera
    rng = np.random.default_rng(2)
    u0, v0 = _pixels(spec, 3, seed=3)
    cov = np.array([[0.04, 0.012], [0.012, 0.09]])  # px^2, correlated
    _, _, pred = cam.ideal_from_pixel(u0, v0, np.broadcast_to(cov, (3, 2, 2)))
    L = np.linalg.cholesky(cov)
    for i in range(3):
        duv = rng.standard_normal((MC_DRAWS, 2)) @ L.T
        x, y, _ = cam.ideal_from_pixel(u0[i] + duv[:, 0], v0[i] + duv[:, 1])
        emp = np.cov(np.stack([x, y]))
        for a in range(2):
            assert abs(emp[a, a] / pred[i, a, a] - 1) < MC_VARIANCE_BAND, (kind, i, a, emp, pred[i])
        # the correlation is carried too: the covariance's element against its own standard error
        se = np.sqrt((emp[0, 0] * emp[1, 1] + emp[0, 1] ** 2) / MC_DRAWS)
        assert abs(emp[0, 1] - pred[i, 0, 1]) < 4 * se, (kind, i)
