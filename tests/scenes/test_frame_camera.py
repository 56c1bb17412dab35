"""The terrain frame's forward model against outside oracles (ERFA, US1976, GOPSS, closed forms)."""

from __future__ import annotations

import math

import erfa
import numpy as np
import pytest

from stellarframe.measure.refraction_correction import schmid_refraction_rad
from stellarframe.scenes.atmosphere import refractivity, standard_atmosphere
from stellarframe.scenes.film import RandomField
from stellarframe.scenes.rotations import gopss_O, gopss_R
from stellarframe.scenes.kernels import lorentz_aberrate_xyz
from stellarframe.scenes.loader import load_scene
from stellarframe.scenes.terrain import value_noise
from stellarframe.scenes.terrain_frame import terrain_frame

from ..conftest import SCENES

TERRAIN = SCENES / "gopss-terrain.toml"
#: aberration formulas agree to rounding (the same Lorentz boost), rad
ABERRATION_TOL_RAD = 1e-14
#: the forward model inverted (pixel -> ray -> ground -> pixel), px
ROUND_TRIP_TOL_PX = 1e-6


def _frame(*overrides):
    return terrain_frame(load_scene(TERRAIN, list(overrides)))


def test_lorentz_aberration_is_erfa_ab_and_inverts_exactly():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(200, 3))
    p /= np.linalg.norm(p, axis=1)[:, None]
    beta = np.array([7.6e3, -2.0e3, 1.1e3]) / 299_792_458.0
    bm1 = math.sqrt(1 - beta @ beta)
    # ERFA's eraAb with the Sun infinitely far (no light deflection term)
    ref = erfa.ab(p, beta, 1e30, bm1)
    got = np.stack(lorentz_aberrate_xyz(p[:, 0], p[:, 1], p[:, 2], tuple(beta), np), axis=1)
    assert np.max(np.abs(got - ref)) < ABERRATION_TOL_RAD
    back = np.stack(lorentz_aberrate_xyz(got[:, 0], got[:, 1], got[:, 2], tuple(-beta), np), axis=1)
    assert np.max(np.abs(back - p)) < ABERRATION_TOL_RAD


def test_us1976_pressure_and_temperature():
    # U.S. Standard Atmosphere 1976, Table I: (geometric m, hPa, K)
    table = [(0.0, 1013.25, 288.15), (11_019.0, 226.32, 216.65), (20_063.0, 54.749, 216.65),
             (32_162.0, 8.6802, 228.65), (47_350.0, 1.1091, 270.65), (51_413.0, 0.66939, 270.65)]
    h = np.array([t[0] for t in table])
    P, T = standard_atmosphere(h)
    assert np.allclose(P, [t[1] for t in table], rtol=2e-3)
    assert np.allclose(T, [t[2] for t in table], atol=0.05)


def test_ray_traced_refraction_against_schmid_and_its_limits():
    """K ~ 7.8 urad at 300 km (GOPSS 3.2.2) and ~3.4 um at the 9 x 18 inch corner; the closed formula
    with the same integrated refractivity agrees within 2 % (its residual is what the budget reports)."""
    fr = _frame("terrain.flat=true", "terrain.mean_height_m=0.0", "attitude.omega_deg=0", "attitude.phi_deg=0",
                "effects.aberration=false")
    cam = fr.camera
    c = fr.scene.camera
    u = np.linspace(c.width_px / 2, c.width_px - 1, 9)
    pts = fr.ground_of_pixels(u, np.full(9, (c.height_px - 1) / 2), 0.0)
    d = cam.apparent_from_ground(pts)
    g = pts - cam.geom.camera_local_m
    g /= np.linalg.norm(g, axis=1)[:, None]
    rp = np.arccos(np.clip(np.sum(d * g, axis=1), -1, 1))
    alpha = np.arccos(-(g @ cam.up))
    H = float(np.linalg.norm(cam.cam_geo)) - cam.geom.r_surface_m
    # Schmid's formula, with the integrated refractivity of *this* atmosphere instead of 2.330 m
    h = np.linspace(0, 86_000, 400_001)
    W = np.trapezoid(refractivity(h), h) / 2.330
    sch = schmid_refraction_rad(alpha, H, earth_radius_m=cam.geom.r_surface_m, W=W)
    sel = alpha > math.radians(3)
    assert np.max(np.abs(rp[sel] / sch[sel] - 1)) < 0.02
    K = rp[sel] / np.tan(alpha[sel])
    assert 7.0e-6 < K.min() and K.max() < 9.0e-6
    # the displacement at the format corner (228.6 x 457.2 mm: r = 255.6 mm), flat-Earth K
    corner = fr.ground_of_pixels([c.width_px - 1], [c.height_px - 1], 0.0)
    dc = cam.apparent_from_ground(corner)
    on = np.array(cam.plate_from_direction(dc))
    gc = corner - cam.geom.camera_local_m
    off = np.array(cam.plate_from_direction(gc / np.linalg.norm(gc)))
    disp_um = float(np.hypot(*(on - off)).item()) * 1e3
    assert 2.8 < disp_um < 4.2


def test_velocity_aberration_in_the_frame_geometry():
    """GOPSS 3.2.4 with the terrain camera's Earth-fixed velocity (horizontal): the shift at the centre
    is f v / c (~7.8 um, the "common shift"); at 200 mm along track it is f v / c / cos(field angle),
    its non-affine part ~1.5 um (docs/conventions.md)."""
    fr = _frame("terrain.flat=true", "attitude.omega_deg=0", "attitude.phi_deg=0", "attitude.kappa_deg=0",
                "effects.refraction=false", "effects.distortion=false")
    cam = fr.camera
    v = float(np.linalg.norm(cam.geom.velocity_local_m_s))
    c = fr.scene.camera
    pitch = c.pixel_pitch_um * 1e-3
    u = np.array([(c.width_px - 1) / 2, (c.width_px - 1) / 2 + 200.0 / pitch])
    pts = fr.ground_of_pixels(u, np.full(2, (c.height_px - 1) / 2), fr.scene.terrain.mean_height_m)
    d = cam.apparent_from_ground(pts)
    on = np.array(cam.plate_from_direction(d))
    cam.aberration = False
    try:
        off = np.array(cam.plate_from_direction(d))
    finally:
        cam.aberration = True
    shift_um = np.hypot(*(on - off)) * 1e3
    f = c.focal_length_mm
    fvc_um = f * v / 299_792_458.0 * 1e3
    assert abs(shift_um[0] / fvc_um - 1) < 1e-3
    phi = math.atan(abs(off[0, 1]) / f)
    assert abs(shift_um[1] / (fvc_um / math.cos(phi)) - 1) < 2e-3
    assert 1.2 < shift_um[1] - shift_um[0] < 1.8


def test_gopss_orientation_equals_canonical_projection():
    """Eq. (3.10)-(3.11) with M = R_j O_j give the same film point as the canonical projection."""
    fr = _frame("effects.refraction=false", "effects.aberration=false", "effects.distortion=false")
    cam, g = fr.camera, fr.camera.geom
    pts_local = fr.ground_of_pixels([100.0, 2000.0, 4400.0], [200.0, 1100.0, 2100.0], 300.0)
    ecef = g.ecef_from_local(pts_local)
    cam_ecef = g.ecef_from_local(g.camera_local_m)
    att = fr.scene.attitude
    M = gopss_R(*np.radians([att.omega_deg, att.phi_deg, att.kappa_deg])) @ gopss_O(g.azimuth_rad, g.lat0_rad, g.lon0_rad)
    UVW = (ecef - cam_ecef) @ M.T
    f = fr.scene.camera.focal_length_mm
    x = -f * UVW[:, 0] / UVW[:, 2]
    y = -f * UVW[:, 1] / UVW[:, 2]
    px, py = cam.plate_from_ground(pts_local)
    assert np.max(np.abs(px - x)) < 1e-9 and np.max(np.abs(py - y)) < 1e-9
    # and a nadir frame with A0 = 90 deg is North up, East right (docs/conventions.md)
    fr2 = _frame("attitude.azimuth_deg=90", "attitude.omega_deg=0", "attitude.phi_deg=0", "attitude.kappa_deg=0",
                 "effects.refraction=false", "effects.aberration=false", "effects.distortion=false")
    g2 = fr2.camera.geom
    base = g2.camera_local_m * np.array([0, 0, 0]) + np.array([0.0, 0.0, 0.0])
    east, north = g2.local_from_enu(np.eye(3)[0]) * 1e4, g2.local_from_enu(np.eye(3)[1]) * 1e4
    x0, y0 = fr2.camera.plate_from_ground(np.stack([base, base + east, base + north]))
    assert x0[1] > x0[0] + 5 and abs(y0[1] - y0[0]) < 0.5      # East: right
    assert y0[2] > y0[0] + 5 and abs(x0[2] - x0[0]) < 0.5      # North: up


def test_pixel_ray_ground_pixel_round_trip_with_every_effect():
    fr = _frame()
    cam = fr.camera
    rng = np.random.default_rng(3)
    c = fr.scene.camera
    u = rng.uniform(0, c.width_px - 1, 500)
    v = rng.uniform(0, c.height_px - 1, 500)
    pts = fr.ground_of_pixels(u, v, 700.0)
    uu, vv = cam.pixel_from_plate(*cam.plate_from_ground(pts))
    assert np.max(np.hypot(uu - u, vv - v)) < ROUND_TRIP_TOL_PX


def test_film_deformation_magnitudes():
    """Uniform shrinkage (700 ppm) and the random field's rms match the scene."""
    fr = _frame("film.unflatness_um=0.0", "film.scanner_error_um=0.0")
    film = fr.camera.film
    assert film.scale_x == pytest.approx(1 - 700e-6) and film.scale_y == pytest.approx(1 - 700e-6)
    x, y = np.meshgrid(np.linspace(-220, 220, 200), np.linspace(-110, 110, 100))
    fx, _ = film.apply(x, y)
    resid_um = (fx - x * film.scale_x) * 1e3
    # 3 um rms by construction; one 440 x 220 mm realisation of a 30 mm field varies by ~10 %
    assert 2.2 < resid_um.std() < 3.8


def test_random_field_statistics():
    """Random Fourier features: variance rms^2 and Gaussian correlation exp(-r^2 / 2L^2)."""
    vals, prods = [], []
    for s in range(300):
        f = RandomField.draw(np.random.default_rng(s), 2.0, 10.0)
        a = f(np.array([0.0, 10.0]), np.array([0.0, 0.0]))
        vals.append(a[0])
        prods.append(a[0] * a[1])
    assert np.var(vals) == pytest.approx(4.0, rel=0.2)
    assert np.mean(prods) / np.var(vals) == pytest.approx(math.exp(-0.5), abs=0.12)


def test_value_noise_crops_equal_the_whole():
    rows, cols = np.arange(0, 64, dtype=float), np.arange(0, 80, dtype=float)
    whole = value_noise(rows, cols, base_cells=16, octaves=6, persistence=0.6, seed=4)
    part = value_noise(rows[10:30], cols[50:70], base_cells=16, octaves=6, persistence=0.6, seed=4)
    assert np.array_equal(whole[10:30, 50:70], part)
    assert 0.5 < whole.std() < 2.0


def test_value_noise_is_the_four_corner_smoothstep_interpolation():
    """The separable evaluation (scenes/terrain.py) against the textbook form, node by node: each octave's lattice
    value at the four corners of a node's cell, smoothstep weights, bilinear blend; the same numbers to the bit."""
    from stellarframe.scenes.pixel_hash import hash_uniform as _hash_uniform

    rows, cols = np.arange(3, 40, dtype=float), np.arange(100, 131, dtype=float)
    got = value_noise(rows, cols, base_cells=13.7, octaves=5, persistence=0.6, seed=9)
    out, norm = np.zeros((rows.size, cols.size)), 0.0
    for o in range(5):
        L = 13.7 / 2**o
        if L < 1.0:  # finer than the grid: no such octave
            break
        for i, r in enumerate(rows):
            for j, c in enumerate(cols):
                ir, ic = math.floor(r / L), math.floor(c / L)
                tr, tc = r / L - ir, c / L - ic
                sr, sc = tr * tr * (3 - 2 * tr), tc * tc * (3 - 2 * tc)
                v = [[float(_hash_uniform(np.array([ir + a]), np.array([ic + b]), o, 9)[0]) for b in (0, 1)] for a in (0, 1)]
                top = v[0][0] + (v[0][1] - v[0][0]) * sc
                bottom = v[1][0] + (v[1][1] - v[1][0]) * sc
                out[i, j] += 0.6**o * (top + (bottom - top) * sr - 0.5)
        norm += 0.6 ** (2 * o)
    assert np.array_equal(got, out / (0.2 * math.sqrt(norm)))
