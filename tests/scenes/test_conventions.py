"""The rotation and orientation conventions of docs/conventions.md, proved against Qian's own equations."""

import dataclasses

import numpy as np
import pytest

from stellarframe.adjust import precision as P
from stellarframe.scenes.forward import ForwardModel
from stellarframe.scenes.loader import load_scene
from stellarframe.scenes.rotations import (attitude_from_R_cam_from_icrs, qian_M, R_cam_from_icrs_qian,
                                           radec_to_unit)

from ..conftest import SCENES

#: Central differences with a 1e-6 rad step: truncation ~1e-12 relative, far below the 1e-8 asked
JACOBIAN_REL_TOL = 1e-8


def _pinhole_scene(**attitude):
    sc = load_scene(SCENES / "qian-stellar.toml")
    eff = dataclasses.replace(sc.effects, aberration=False, light_deflection=False, parallax=False, distortion=False)
    return dataclasses.replace(sc, effects=eff, attitude=dataclasses.replace(sc.attitude, **attitude))


def test_qian_eq1_and_the_canonical_projection_give_the_same_pixel():
    sc = _pinhole_scene(ra_deg=120.0, dec_deg=25.0, swing_deg=3.0)
    fm = ForwardModel(sc)
    a0, d0, k0 = np.radians([120.0, 25.0, 3.0])
    rng = np.random.default_rng(0)
    s = radec_to_unit(a0 + rng.uniform(-0.15, 0.15, 50), d0 + rng.uniform(-0.15, 0.15, 50))
    UVW = s @ qian_M(a0, d0, k0).T
    f = sc.camera.focal_length_mm
    x_q = -f * UVW[:, 0] / UVW[:, 2]
    y_q = -f * UVW[:, 1] / UVW[:, 2]
    u, v, _ = fm.project(s)
    cam = fm.intrinsics
    # docs/conventions.md: Qian's (x, y) = (u - cx, v - cy) * pitch
    assert np.allclose((u - cam.cx) * cam.pixel_pitch_mm, x_q, atol=1e-12)
    assert np.allclose((v - cam.cy) * cam.pixel_pitch_mm, y_q, atol=1e-12)


def test_north_is_up_and_east_is_left_with_zero_swing():
    sc = _pinhole_scene(ra_deg=80.0, dec_deg=-30.0, swing_deg=0.0)
    fm = ForwardModel(sc)
    a0, d0 = np.radians([80.0, -30.0])
    centre, north, east = radec_to_unit([a0, a0, a0 + 0.02], [d0, d0 + 0.02, d0])
    u, v, _ = fm.project(np.stack([centre, north, east]))
    assert v[1] < v[0] - 10 and abs(u[1] - u[0]) < 1e-6  # north images above (smaller row)
    assert u[2] < u[0] - 10  # east images to the left: the sky as seen, not mirrored


def test_euler_angles_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(200):
        a, d, k = rng.uniform(0, 2 * np.pi), rng.uniform(-1.5, 1.5), rng.uniform(-np.pi, np.pi)
        got = attitude_from_R_cam_from_icrs(R_cam_from_icrs_qian(a, d, k))
        assert np.allclose(got, (a, d, k), atol=1e-12)


def _numeric_Q(f_mm, xy, a0, d0, k0, h=1e-6):
    """Q = (B^T B)^-1 from central differences of the forward model's Qian coordinates."""
    R = R_cam_from_icrs_qian(a0, d0, k0)
    X = np.concatenate([xy / f_mm, np.ones((len(xy), 1))], 1)
    s = (X / np.linalg.norm(X, axis=1, keepdims=True)) @ R  # the stars' directions

    def proj(p):
        Xc = s @ R_cam_from_icrs_qian(*p).T
        return np.concatenate([f_mm * Xc[:, 0] / Xc[:, 2], f_mm * Xc[:, 1] / Xc[:, 2]])

    p0 = np.array([a0, d0, k0])
    B = np.stack([(proj(p0 + h * e) - proj(p0 - h * e)) / (2 * h) for e in np.eye(3)], 1)
    return np.linalg.inv(B.T @ B)


@pytest.mark.parametrize("dec_deg", [0.0, 25.0, 60.0])
def test_numeric_jacobian_reproduces_qian_eq5_and_eq6(dec_deg):
    f, d, m0 = 125.63, 125.63 / 6, 1.0
    a0, d0, k0 = np.radians([120.0, dec_deg, 3.0])
    for n, formula in ((4, P.qian_eq5), (9, P.qian_eq6)):
        Q = _numeric_Q(f, P.layout_grid(n, d), a0, d0, k0)
        ref = formula(f, d, m0, d0)
        got = np.sqrt(np.diag(Q)) * m0
        assert np.allclose(got, [ref.ra, ref.dec, ref.swing], rtol=JACOBIAN_REL_TOL, atol=0)
        # Qian: Q11 = Q22 / cos^2(delta0)
        assert Q[0, 0] == pytest.approx(Q[1, 1] / np.cos(d0) ** 2, rel=JACOBIAN_REL_TOL)
