"""Photo coordinates from scan pixels (measure/terrain_points.py) against independent models.

- The corrections (OpenCV's undistortion, GOPSS 3.2.4's first-order aberration, Schmid's refraction) applied
  to the renderer's own plate coordinates (scenes/frame_camera.py: the ray-traced layered atmosphere, the
  exact Lorentz aberration, OpenCV's distortion) give back the collinearity of GOPSS eqs. 3.9-3.11.
- A cross's stated sigma (the fit's sandwich covariance, measure/reseau.py) against the scatter of its centre:
  on white noise (where it must be the usual covariance) and on rendered crosses over textured ground.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from stellarframe.measure.reseau import cross_model, fit_cross
from stellarframe.measure.terrain_points import PlateCorrections, ideal_photo_mm
from stellarframe.scenes.frame_geometry import collinearity_plate_mm
from stellarframe.scenes.loader import load_scene
from stellarframe.scenes.terrain_frame import terrain_frame

from ..conftest import SCENES

#: what the models leave: Schmid's formula against the ray trace ~0.05 um rms, the first-order aberration's
#: second order (beta^2 f ~ 2e-7 mm); a corrected coordinate is ideal to within this
CORRECTION_TOL_UM = 0.5
#: noise draws of the synthetic cross
DRAWS = 120
#: crosses rendered on textured ground
RENDERED_CROSSES = 120


def test_corrections_invert_the_renderers_chain():
    s = load_scene(SCENES / "gopss-mission.toml")
    fr = terrain_frame(s)
    cam, g = fr.camera, fr.camera.geom
    rng = np.random.default_rng(3)
    W = s.camera.width_px * s.camera.pixel_pitch_um * 1e-3
    H = s.camera.height_px * s.camera.pixel_pitch_um * 1e-3
    x, y = rng.uniform(-0.45 * W, 0.45 * W, 40), rng.uniform(-0.45 * H, 0.45 * H, 40)
    from stellarframe.scenes.terrain_frame import ground_of_plate

    P = ground_of_plate(cam, x, y, s.terrain.mean_height_m)
    px, py = cam.plate_from_ground(P)  # refracted, aberrated, distorted: what the film records
    xi, yi, _ = collinearity_plate_mm(P, g.camera_local_m, np.diag([1.0, -1.0, -1.0]) @ g.R_cam_from_local, 0.0, 0.0,
                                      s.camera.focal_length_mm)
    up = g.camera_local_m - g.sphere_centre_local_m
    height = float(np.linalg.norm(up)) - g.r_surface_m - s.terrain.mean_height_m
    corr = PlateCorrections(f_mm=s.camera.focal_length_mm, pp_mm=(0.0, 0.0),
                            distortion=tuple(s.camera.distortion.coefficients()[:4]), R_cam_from_local=g.R_cam_from_local,
                            up_local=up / np.linalg.norm(up), height_m=height,
                            earth_radius_m=g.r_surface_m + s.terrain.mean_height_m,
                            v_cam_m_s=g.R_cam_from_local @ g.velocity_local_m_s)
    cx, cy = ideal_photo_mm(px, py, corr)
    before = np.max(np.hypot(px - xi, py - yi)) * 1e3
    after = np.max(np.hypot(cx - xi, cy - yi)) * 1e3
    assert before > 20 * CORRECTION_TOL_UM  # the effects are there to correct
    assert after < CORRECTION_TOL_UM


def _band(n: int) -> tuple[float, float]:
    """99.9 % band of the rms of n unit normal deviates."""
    return tuple(math.sqrt(stats.chi2.ppf(q, n) / n) for q in (0.0005, 0.9995))


def test_cross_sigma_on_white_noise():
    """With white noise the sandwich must be the usual covariance (it may not overstate)."""
    arm, half = 20.0, 0.6
    n = 2 * (int(math.ceil(arm)) + 3) + 1 + 16
    V, U = np.mgrid[0:n, 0:n].astype(float)
    c0 = (n - 1) / 2
    rng = np.random.default_rng(11)
    z = []
    for _ in range(DRAWS):
        uc, vc = c0 + rng.uniform(-0.5, 0.5), c0 + rng.uniform(-0.5, 0.5)
        img = 1.0 - 0.6 * cross_model(uc, vc, arm, half, U, V) + 0.03 * rng.standard_normal((n, n))
        f = fit_cross(img, c0, c0, arm, half)
        assert f.ok
        z += [(f.u_px - uc) / f.sigma_u_px, (f.v_px - vc) / f.sigma_v_px]
    r = float(np.sqrt(np.mean(np.square(z))))
    lo, hi = _band(len(z))
    assert lo <= r <= hi, f"normalised cross errors rms {r:.3f} outside [{lo:.3f}, {hi:.3f}]"


@pytest.mark.mitsuba
@pytest.mark.slow
def test_cross_sigma_on_rendered_textured_ground():
    """Crosses rendered over the mission's fractal ground and albedo (the ground under the lines is what the
    fit's background cannot follow): the stated sigmas (the residual correlation counted) against the errors.
    Measured when written: rms z 1.10 / 1.13 (u / v) over 120 crosses, 1.30 / 1.56 with the white-noise
    covariance (40 crosses)."""
    from stellarframe.render.terrain_windows import render_window
    from stellarframe.measure.terrain_points import measure_cross

    s = load_scene(SCENES / "gopss-mission.toml")
    fr = terrain_frame(s)
    r, cam = fr.camera.reseau, s.camera
    pitch = cam.pixel_pitch_um * 1e-3
    cu, cv = (cam.width_px - 1) / 2, (cam.height_px - 1) / 2
    arm, half = s.film.reseau_arm_mm / pitch, 0.5 * s.film.reseau_line_um * 1e-3 / pitch
    z = []
    for m in np.random.default_rng(0).choice(len(r.rows), RENDERED_CROSSES, replace=False):
        un, vn = cu + r.nominal_mm[m, 0] / pitch, cv - r.nominal_mm[m, 1] / pitch
        w = render_window(fr, int(round(un)), int(round(vn)), int(math.ceil(arm)) + 10, 10_000 + int(m), spp=16)
        f = measure_cross(w, un, vn, arm, half, search_px=6)
        ut, vt = fr.camera.pixel_from_plate(r.true_mm[m:m + 1, 0], r.true_mm[m:m + 1, 1])
        if f.ok:
            z += [(f.u_px - ut[0]) / f.sigma_u_px, (f.v_px - vt[0]) / f.sigma_v_px]
    assert len(z) >= 2 * 0.95 * RENDERED_CROSSES
    r_z = float(np.sqrt(np.mean(np.square(z))))
    lo, hi = _band(len(z))
    assert lo <= r_z <= hi, f"normalised cross errors rms {r_z:.3f} outside [{lo:.3f}, {hi:.3f}]"
