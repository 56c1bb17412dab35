"""The windowed read-out is the same model as the full frame (render/terrain_windows.py).

A window around a landmark target and around a reseau cross is rendered on its own and as part of a larger
tile: without the grain and with independent samples (another key), the two renders of the same pixels must
agree within their sampling noise, and so must the positions measured on them; with the grain and the frame's
own key, sampler and sample count they are the same pixels.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from stellarframe.measure.terrain_points import measure_cross, measure_target
from stellarframe.render.mitsuba_frame import render_tile
from stellarframe.render.terrain_windows import ScanWindow
from stellarframe.scenes.loader import load_scene
from stellarframe.scenes.mission import mission_truth

from ..conftest import SCENES

pytestmark = [pytest.mark.mitsuba, pytest.mark.slow]

#: the issue's bound for a window against the same part of a full frame, in the measured positions
POSITION_TOL_PX = 0.01
#: stratified samples per pixel of both renders: their coverage noise on a target's edge ~0.002 px
SPP = 1024
#: the crosses' renders: the reseau's shadow is integrated over each pixel analytically, so only the ground
#: under the arms is sampled (a 5 um cross measured on three spp-4 renders spreads by 0.0002 px)
CROSS_SPP = 16


@pytest.fixture(scope="module", params=["mission, 50 um", "full resolution, 5 um"])
def frame(request):
    """The mission's middle exposure (50 um scan), and the full-resolution terrain frame (5 um scan,
    scenes/gopss-terrain-full.toml: 91,440 x 45,720 px), both without grain."""
    if request.param.startswith("mission"):
        truth = mission_truth(load_scene(SCENES / "gopss-mission.toml", ["film.rms_granularity=0.0"]))
        return truth.exposures[1].frame
    from stellarframe.scenes.terrain_frame import terrain_frame

    return terrain_frame(load_scene(SCENES / "gopss-terrain-full.toml", ["film.rms_granularity=0.0"]))


def _part(fr, big: tuple, small: tuple, spp: int = SPP) -> tuple[ScanWindow, ScanWindow]:
    bu, bv, bw, bh = big
    su, sv, sw, sh = small
    a, _ = render_tile(fr, big, spp=spp, seed=1, sampler="stratified")
    b, _ = render_tile(fr, small, spp=spp, seed=2, sampler="stratified")
    cut = a[sv - bv:sv - bv + sh, su - bu:su - bu + sw]
    return ScanWindow(su, sv, cut), ScanWindow(su, sv, b)


def test_target_window_equals_the_full_frame(frame):
    u, v, _ = frame.camera.project(frame.landmarks.local_m[:1])
    cu, cv = int(round(u[0])), int(round(v[0]))
    cam = frame.scene.camera
    scale_m_per_px = float(frame.camera.geom.camera_local_m[2]) / cam.focal_length_mm * cam.pixel_pitch_um * 1e-3
    rad = 0.5 * frame.scene.terrain.landmark_size_m / scale_m_per_px
    h = int(math.ceil(1.6 * rad)) + 4
    full, win = _part(frame, (cu - 3 * h, cv - 2 * h, 6 * h, 4 * h), (cu - h, cv - h, 2 * h + 1, 2 * h + 1))
    peak = float(full.pixels.max())
    assert np.max(np.abs(full.pixels - win.pixels)) < 0.02 * peak  # edge pixels differ by their coverage noise only
    a, b = measure_target(full, rad), measure_target(win, rad)
    assert np.isfinite([a.u_px, a.v_px, b.u_px, b.v_px]).all()  # no grain here: the stated sigmas are 0
    assert math.hypot(a.u_px - b.u_px, a.v_px - b.v_px) < POSITION_TOL_PX


def test_cross_window_equals_the_full_frame(frame):
    r = frame.camera.reseau
    s = frame.scene
    pitch = s.camera.pixel_pitch_um * 1e-3
    k = int(np.argmin(np.hypot(*(r.nominal_mm - [20.0, 15.0]).T)))
    un = (s.camera.width_px - 1) / 2 + r.nominal_mm[k, 0] / pitch
    vn = (s.camera.height_px - 1) / 2 - r.nominal_mm[k, 1] / pitch
    arm, half = s.film.reseau_arm_mm / pitch, 0.5 * s.film.reseau_line_um * 1e-3 / pitch
    h = int(math.ceil(arm)) + 10
    cu, cv = int(round(un)), int(round(vn))
    full, win = _part(frame, (cu - 2 * h, cv - 2 * h, 4 * h, 4 * h), (cu - h, cv - h, 2 * h + 1, 2 * h + 1), CROSS_SPP)
    search = int(math.ceil(0.3 / pitch))  # the film's shrinkage moves a cross by up to 0.16 mm (pipeline/mission.py)
    a = measure_cross(full, un, vn, arm, half, search_px=search)
    b = measure_cross(win, un, vn, arm, half, search_px=search)
    assert a.ok and b.ok
    assert math.hypot(a.u_px - b.u_px, a.v_px - b.v_px) < POSITION_TOL_PX


#: a window read out with the frame's key, sampler and sample count against the frame's own pixels: the same
#: rays and grain, so only float32 rounding of the texture crop's coordinates may differ (relative to the peak)
SAME_PIXELS_REL_TOL = 1e-4


@pytest.mark.parametrize("kind", ["target", "cross"])
def test_window_is_the_frame_pixels_with_grain_and_sampling_noise(kind):
    """With film grain on and the frame's own sampler (independent, spp 4): a window is the frame's pixels, not a
    statistically equal draw (render/tiles.py noise_key), so every mark measures the same on both."""
    from stellarframe.render.terrain_windows import render_window
    from stellarframe.render.tiles import finish_tile, noise_key

    truth = mission_truth(load_scene(SCENES / "gopss-mission.toml"))
    fr = truth.exposures[1].frame
    s = fr.scene
    assert s.film.rms_granularity > 0 and s.render.sampler == "independent"
    cam = s.camera
    if kind == "target":
        u, v, _ = fr.camera.project(fr.landmarks.local_m[:1])
        cu, cv = int(round(u[0])), int(round(v[0]))
        h = 12
    else:
        r = fr.camera.reseau
        pitch = cam.pixel_pitch_um * 1e-3
        k = int(np.argmin(np.hypot(*(r.nominal_mm - [20.0, 15.0]).T)))
        cu = int(round((cam.width_px - 1) / 2 + r.nominal_mm[k, 0] / pitch))
        cv = int(round((cam.height_px - 1) / 2 - r.nominal_mm[k, 1] / pitch))
        h = int(math.ceil(s.film.reseau_arm_mm / pitch)) + 4
    big = (cu - 3 * h, cv - 2 * h, 5 * h, 4 * h)  # the window off-centre in the tile: another film layout
    exposure, _ = render_tile(fr, big, seed=noise_key(s))
    tile = finish_tile(s, exposure, big[:2], (0, 0))
    win = render_window(fr, cu, cv, h, 0, spp=s.render.spp, sampler=s.render.sampler)
    cut = tile[win.v0 - big[1]:win.v0 - big[1] + 2 * h + 1, win.u0 - big[0]:win.u0 - big[0] + 2 * h + 1]
    assert np.max(np.abs(cut - win.pixels)) <= SAME_PIXELS_REL_TOL * float(np.max(np.abs(cut)))
    # and the grain is there: the same window under another exposure's key differs pixel by pixel
    other = finish_tile(dataclasses.replace(s, scene=dataclasses.replace(s.scene, seed=s.scene.seed + 1)), exposure,
                        big[:2], (0, 0))
    assert np.std(other - tile) > 0.5 * np.std(tile - exposure)
