"""Rendered terrain frames against their truth (docs/targets.md, Terrain frames; noise-free).

Every effect is on (refraction ray trace, aberration, distortion, film deformation, scanner error,
image motion): the marks must still land where ``truth.csv`` says.
"""

from __future__ import annotations

import numpy as np
import pytest

from stellarframe.render.mitsuba_frame import render_tile
from stellarframe.scenes.loader import load_scene
from stellarframe.scenes.terrain_frame import terrain_frame
from stellarframe.pipeline.terrain import terrain_truth

from ..conftest import SCENES
from .terrain_measure import disk_centroid, fit_cross

pytestmark = [pytest.mark.mitsuba, pytest.mark.slow]

TERRAIN = SCENES / "gopss-terrain.toml"
#: docs/targets.md, Terrain frames: a noise-free reseau cross's centroid agrees with truth.csv
RESEAU_TOL_PX = 0.01
#: docs/targets.md, Terrain frames: a landmark target's centroid agrees with truth.csv
LANDMARK_TOL_PX = 0.02
#: samples per pixel for the landmark windows: stratified coverage noise of a 7 px disk ~0.003 px
LANDMARK_SPP = 1024


@pytest.fixture(scope="module")
def flat_frame():
    scene = load_scene(TERRAIN, ["terrain.flat=true", "film.rms_granularity=0.0", "render.sampler=\"stratified\""])
    fr = terrain_frame(scene)
    return fr, terrain_truth(fr)


def _gsd_px(fr, metres):
    pitch_mm = fr.scene.camera.pixel_pitch_um * 1e-3
    return metres / (fr.camera.geom.camera_local_m[2] / fr.scene.camera.focal_length_mm * pitch_mm)


def test_reseau_crosses_land_on_their_truth(flat_frame):
    fr, tr = flat_frame
    s = fr.scene
    win = (1000, 500, 512, 512)
    img, _ = render_tile(fr, win, spp=4)
    u0, v0, w, h = win
    full = np.zeros((s.camera.height_px, s.camera.width_px), np.float32)
    full[v0:v0 + h, u0:u0 + w] = img
    pitch = s.camera.pixel_pitch_um * 1e-3
    scale = fr.camera.film.scale_x  # the film shrinks the crosses with everything else
    arm, half = s.film.reseau_arm_mm / pitch * scale, 0.5 * s.film.reseau_line_um * 1e-3 / pitch * scale
    u, v = tr["u_px"].astype(float), tr["v_px"].astype(float)
    errs = []
    for k in np.where(tr["kind"] == "reseau")[0]:
        if u0 + arm + 5 < u[k] < u0 + w - arm - 5 and v0 + arm + 5 < v[k] < v0 + h - arm - 5:
            cu, cv = fit_cross(full, u[k], v[k], arm, half)
            errs.append((cu - u[k], cv - v[k]))
    errs = np.array(errs)
    assert len(errs) >= 16
    assert np.max(np.abs(errs)) <= RESEAU_TOL_PX


def test_landmarks_land_on_their_truth(flat_frame):
    fr, tr = flat_frame
    s = fr.scene
    rad = 0.5 * _gsd_px(fr, s.terrain.landmark_size_m)
    full = np.zeros((s.camera.height_px, s.camera.width_px), np.float32)
    u, v = tr["u_px"].astype(float), tr["v_px"].astype(float)
    errs = []
    for k in np.where(tr["kind"] == "landmark")[0][:6]:
        R = int(2 * rad) + 4
        wu, wv = int(u[k]) - R, int(v[k]) - R
        full[wv:wv + 2 * R, wu:wu + 2 * R] = render_tile(fr, (wu, wv, 2 * R, 2 * R), spp=LANDMARK_SPP, seed=k)[0]
        cu, cv = disk_centroid(full, u[k], v[k], rad)
        errs.append((cu - u[k], cv - v[k]))
    assert np.max(np.abs(errs)) <= LANDMARK_TOL_PX


def test_rendered_velocity_aberration_at_5_um_scanning():
    """At the real scanning pitch (5 um) a landmark near r = 200 mm moves by the aberration the truth
    predicts (~9 um: the 7.8 um common shift plus the 1.5 um non-affine part, docs/conventions.md)."""
    over = ["terrain.flat=true", "film.rms_granularity=0.0", "camera.pixel_pitch_um=5.0", "camera.width_px=91440",
            "camera.height_px=45720", "terrain.landmark_size_m=40.0", "render.sampler=\"stratified\""]
    shifts, predicted = [], []
    for ab in ("true", "false"):
        fr = terrain_frame(load_scene(TERRAIN, over + [f"effects.aberration={ab}"]))
        tr = terrain_truth(fr)
        lm = np.where(tr["kind"] == "landmark")[0]
        r = np.hypot(tr["plate_x_mm"][lm].astype(float), tr["plate_y_mm"][lm].astype(float))
        k = lm[np.argmin(np.abs(r - 200.0))]
        u, v = float(tr["u_px"][k]), float(tr["v_px"][k])
        rad = 0.5 * _gsd_px(fr, 40.0)
        R = int(2 * rad) + 8
        wu, wv = int(u) - R, int(v) - R
        img = np.zeros((wv + 2 * R + 1, wu + 2 * R + 1), np.float32)
        img[wv:wv + 2 * R, wu:wu + 2 * R] = render_tile(fr, (wu, wv, 2 * R, 2 * R), spp=256, seed=1)[0]
        shifts.append(disk_centroid(img, u, v, rad))
        predicted.append((u, v))
    pitch_um = 5.0
    measured_um = np.subtract(shifts[0], shifts[1]) * pitch_um
    truth_um = np.subtract(predicted[0], predicted[1]) * pitch_um
    print(f"aberration shift: rendered {measured_um} um, truth {truth_um} um")
    assert np.hypot(*(measured_um - truth_um)) < LANDMARK_TOL_PX * pitch_um
    assert 8.0 < np.hypot(*truth_um) < 10.5


#: px: a tile's registration on the one-piece render (the Monte Carlo noise of 16 spp on textured ground
#: moves phase correlation by ~0.01 px; a tile origin off by the half-pixel convention would be 0.5)
TILE_SHIFT_TOL_PX = 0.05


def test_four_tiles_equal_the_one_piece_render():
    """No seam: a 256 x 256 window rendered as 4 tiles matches the one-piece render within the Monte
    Carlo noise (measured by a second one-piece render with another seed), also along the seams."""
    scene = load_scene(TERRAIN, ["film.rms_granularity=0.0"])
    fr = terrain_frame(scene)
    n = 256
    # a window without a landmark: a target's sharp disk edges carry most of the sampling noise and
    # would hide a shift of a few hundredths of a pixel
    tr = terrain_truth(fr)
    lm = tr["kind"] == "landmark"
    lu, lv = tr["u_px"][lm].astype(float), tr["v_px"][lm].astype(float)
    u0, v0 = next((u, v) for u in range(200, 4000, 300) for v in range(200, 1800, 300)
                  if not np.any((lu > u - 20) & (lu < u + n + 20) & (lv > v - 20) & (lv < v + n + 20)))
    one = render_tile(fr, (u0, v0, n, n), spp=16, seed=1)[0].astype(float)
    other = render_tile(fr, (u0, v0, n, n), spp=16, seed=2)[0].astype(float)
    h = n // 2
    mosaic = np.zeros_like(one)
    for i, (du, dv) in enumerate(((0, 0), (h, 0), (0, h), (h, h))):
        mosaic[dv:dv + h, du:du + h] = render_tile(fr, (u0 + du, v0 + dv, h, h), spp=16, seed=10 + i)[0]
    noise = np.std(one - other)
    assert noise > 0  # the test would be empty without Monte Carlo noise
    assert np.std(mosaic - one) < 1.15 * noise
    seam = np.zeros((n, n), bool)
    seam[:, h - 2:h + 2] = True
    seam[h - 2:h + 2, :] = True
    assert np.std((mosaic - one)[seam]) < 1.5 * noise
    assert abs(np.mean(mosaic - one)) < 0.1 * noise
    # each tile registered on the one-piece render (skimage.registration, to 1/100 px): a tile placed a
    # fraction of a pixel off would show here before it shows in the residual's spread
    from skimage.registration import phase_cross_correlation

    for du, dv in ((0, 0), (h, 0), (0, h), (h, h)):
        shift, _, _ = phase_cross_correlation(one[dv:dv + h, du:du + h], mosaic[dv:dv + h, du:du + h],
                                              upsample_factor=100)
        assert np.hypot(*shift) < TILE_SHIFT_TOL_PX, (du, dv, shift)
    import cv2

    (dx, dy), _ = cv2.phaseCorrelate(one, mosaic)
    assert np.hypot(dx, dy) < 0.01


def test_full_format_scene_renders_any_window():
    """The 4.2 Gpx cluster scene renders a window on its own (each tile loads only its ground)."""
    fr = terrain_frame(load_scene(SCENES / "gopss-terrain-full.toml"))
    img, _ = render_tile(fr, (45_000, 20_000, 64, 64), spp=2)
    assert img.shape == (64, 64) and np.all(np.isfinite(img)) and 0.01 < img.mean() < 1.0
