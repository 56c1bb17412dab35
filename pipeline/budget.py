"""``stellarframe budget``: GOPSS Table 3-3 by simulation, one error source at a time.

For each source the scene's truth model is switched on *alone*, image points on a grid over the
format are "measured" through it, the operational correction of measure/ is applied, and the
residual against the ideal photo coordinates is the source's error (um, rms per coordinate over the
frame). Trials redraw every random part (film field, reseau errors, calibration noise, ...) from
the trial's seed; each residual carries its Monte Carlo standard error.

Sources (GOPSS Table 3-3 values in um) and what corrects them here:
- film distortion (1.5): film shrinkage, random distortion, reseau manufacturing errors; corrected by
  the reseau (local bilinear, or the global 10-parameter polynomial with measure.reseau_correction =
  "polynomial") from marks whose scan positions carry the measurement sigma found by *measuring a
  rendered reseau frame* (measure/reseau.py on Mitsuba pixels), and the calibrated coordinates
  their calibration error;
- refraction (0.6): the ray-traced truth against Schmid's formula (measure/refraction_correction.py);
- camera calibration (1.5): the scene's lens distortion, corrected with coefficients estimated by a
  simulated calibration (``calibration_points`` points of known direction measured with
  ``calibration_sigma_um``);
- aberration (0.0): exact Lorentz truth against GOPSS 3.2.4's first-order correction;
- comparator calibration (0.5): the scanner's geometric error, corrected by a cubic calibration
  on a reference grid plate (10 mm, readings with ``comparator_sigma_um``);
- camera mechanisms (1.6): film unflatness (the platen) after the reseau correction (the reseau
  shadow moves with the unflat film, so the reseau corrects its long wavelengths); the correction's
  own errors are booked once, under film distortion. Residual image motion (FMC error) blurs the
  image symmetrically about the mid-exposure position and shifts nothing;
- mensuration: white disk targets rendered by Mitsuba through the whole chain with film grain,
  measured by their centroid (measure/systematic.py), against truth.csv.
"""

from __future__ import annotations

from types import MappingProxyType

import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from stellarframe.measure.film_correction import ReseauMarks, correct_points
from stellarframe.measure.refraction_correction import correct_plate_refraction
from stellarframe.measure.systematic import (aberration_correction_mm, apply_comparator, calibrate_distortion,
                                  fit_comparator, target_centroid, undistort_plate)
from stellarframe.scenes.errors import StellarframeInputError
from stellarframe.scenes.frame_camera import FrameCamera
from stellarframe.scenes.model import Scene
from stellarframe.scenes.streams import stream_seed
from stellarframe.scenes.terrain_frame import terrain_frame

__all__ = ["TABLE_3_3_UM", "SPEC_UM", "run_budget", "spacing_study", "residual_systematics_um",
           "simulated_distortion_calibration"]

#: GOPSS Table 3-3, residual errors after correction, microns
TABLE_3_3_UM = MappingProxyType({"film_distortion": 1.5, "refraction": 0.6, "camera_calibration": 1.5, "aberration": 0.0,
                "comparator_calibration": 0.5, "camera_mechanisms": 1.6})
TABLE_3_3_TOTAL_UM = 2.7
#: the photo-coordinate specification with mensuration (GOPSS)
SPEC_UM = 4.0


def _with(scene: Scene, seed: int, **effects) -> Scene:
    eff = dataclasses.replace(scene.effects, aberration=False, refraction=False, distortion=False,
                              film_deformation=False)
    eff = dataclasses.replace(eff, **effects)
    return dataclasses.replace(scene, effects=eff, scene=dataclasses.replace(scene.scene, seed=seed))


def _grid(scene: Scene, n_y: int = 15, n_x: int = 29):
    c = scene.camera
    w = c.width_px * c.pixel_pitch_um * 1e-3
    h = c.height_px * c.pixel_pitch_um * 1e-3
    x, y = np.meshgrid(np.linspace(-0.45 * w, 0.45 * w, n_x), np.linspace(-0.45 * h, 0.45 * h, n_y))
    return x.ravel(), y.ravel()


def _rms_um(dx_mm, dy_mm) -> float:
    return float(np.sqrt(np.mean((np.asarray(dx_mm) ** 2 + np.asarray(dy_mm) ** 2) / 2))) * 1e3


def _nominal_plate(cam: FrameCamera, u, v):
    s = cam.scanner
    return (np.asarray(u) - s.cu) * s.pitch_mm, -(np.asarray(v) - s.cv) * s.pitch_mm


def _reseau_marks(cam: FrameCamera, sigma_mark_px: float, rng) -> ReseauMarks:
    r = cam.reseau
    u, v = cam.pixel_from_plate(r.true_mm[:, 0], r.true_mm[:, 1])
    n = len(u)
    u = u + rng.normal(0, sigma_mark_px, n)
    v = v + rng.normal(0, sigma_mark_px, n)
    return ReseauMarks(r.rows, r.cols, u, v, np.full(n, sigma_mark_px), r.calibrated_mm[:, 0], r.calibrated_mm[:, 1],
                       np.full(n, cam.scene.film.reseau_calibration_um * 1e-3))


def _film_like(scene: Scene, geom, seed: int, sigma_mark_px: float, method: str, rng, **film) -> tuple[float, float]:
    """A film-side source: measured through film + scanner, corrected by the reseau (``geom``: the
    frame's :class:`FrameGeometry`, the same for every film draw)."""
    sc = _with(scene, seed, film_deformation=True)
    sc = dataclasses.replace(sc, film=dataclasses.replace(sc.film, **film))
    cam = FrameCamera(sc, 100.0, geom)
    x, y = _grid(sc)
    u, v = cam.pixel_from_plate(x, y)
    bx, by = _nominal_plate(cam, u, v)
    marks = _reseau_marks(cam, sigma_mark_px, rng)
    c = correct_points(u, v, marks, method)
    return _rms_um(bx - x, by - y), _rms_um(c.x_mm - x, c.y_mm - y)


def _ray_source(scene: Scene, fr, seed: int, effect: str) -> tuple[float, float]:
    """Refraction or aberration: image points of ground on the nominal rays, with the effect on
    (``fr``: the scene's :class:`TerrainFrame`)."""
    sc = _with(scene, seed, **{effect: True})
    cam = FrameCamera(sc, fr.camera.h_top_m, fr.camera.geom)
    nom = FrameCamera(_with(scene, seed), fr.camera.h_top_m, fr.camera.geom)
    x, y = _grid(sc)
    o, d = nom.ray_from_plate(x, y, 0.5)
    e = nom.centre
    from stellarframe.scenes.atmosphere import straight_to_radius

    pts = straight_to_radius(np.stack(o, -1) - e, np.stack(d, -1), nom.geom.r_surface_m + scene.terrain.mean_height_m) + e
    mx, my = cam.plate_from_ground(pts)
    f = sc.camera.focal_length_mm
    if effect == "aberration":
        v_cam = cam.geom.R_cam_from_local @ cam.geom.velocity_local_m_s
        cx, cy = aberration_correction_mm(mx, my, f, v_cam)
    else:
        H = float(np.linalg.norm(cam.cam_geo)) - cam.geom.r_surface_m - scene.terrain.mean_height_m
        cx, cy = correct_plate_refraction(mx, my, f, cam.geom.R_cam_from_local, cam.up, H,
                                          earth_radius_m=cam.geom.r_surface_m + scene.terrain.mean_height_m)
    return _rms_um(mx - x, my - y), _rms_um(cx - x, cy - y)


def simulated_distortion_calibration(scene: Scene, rng, n_points: int, sigma_um: float) -> np.ndarray:
    """The lens-distortion coefficients (k1, k2, p1, p2) of a simulated pre-flight calibration: ``n_points``
    points of known direction anywhere in the format, read with ``sigma_um`` per axis."""
    cam = scene.camera
    coeffs = np.array(cam.distortion.coefficients(), float)
    f = cam.focal_length_mm
    from stellarframe.measure.systematic import distort_plate

    w = cam.width_px * cam.pixel_pitch_um * 1e-3 / 2
    h = cam.height_px * cam.pixel_pitch_um * 1e-3 / 2
    cx_, cy_ = rng.uniform(-w, w, n_points), rng.uniform(-h, h, n_points)
    dx, dy = distort_plate(cx_, cy_, coeffs, f, cam.principal_point_mm)
    dx = dx + rng.normal(0, sigma_um * 1e-3, n_points)
    dy = dy + rng.normal(0, sigma_um * 1e-3, n_points)
    est, _ = calibrate_distortion(cx_, cy_, dx, dy, f, n_coeffs=4, pp_mm=cam.principal_point_mm)
    return est


def _calibration(scene: Scene, rng, n_points: int, sigma_um: float) -> tuple[float, float]:
    cam = scene.camera
    coeffs = np.array(cam.distortion.coefficients(), float)
    f = cam.focal_length_mm
    from stellarframe.measure.systematic import distort_plate

    x, y = _grid(scene)
    mx, my = distort_plate(x, y, coeffs, f, cam.principal_point_mm)
    est = simulated_distortion_calibration(scene, rng, n_points, sigma_um)
    ux, uy = undistort_plate(mx, my, est, f, cam.principal_point_mm)
    return _rms_um(mx - x, my - y), _rms_um(ux - x, uy - y)


def residual_systematics_um(scene: Scene, *, trials: int = 8, calibration_points: int = 200,
                            calibration_sigma_um: float = 1.0, mensuration_targets: int = 0) -> dict:
    """What the operational corrections leave in a measured photo coordinate besides the errors measurement
    propagates point by point (the marks' and the point's own): per source the rms per axis (um) over
    ``trials`` draws, and their root sum square ``total_um``. Film: the reseau interpolation of the film's
    deformation with perfect marks; mechanisms: film unflatness after the reseau correction; calibration:
    the simulated pre-flight distortion calibration; refraction and aberration: the models against the ray
    traced truth; mensuration (with ``mensuration_targets`` > 0): rendered targets centroided against their
    truth (:func:`mensuration_um`: the target centroid's own error, which its stated sigma, from the pixel
    noise alone, leaves out). The budget of the camera design, the same for every trial."""
    fr = terrain_frame(scene)
    geom = fr.camera.geom
    method = "bilinear" if scene.measure.reseau_correction == "local" else "poly10"
    per: dict[str, list] = {k: [] for k in ("film_interpolation", "camera_mechanisms", "camera_calibration",
                                            "refraction", "aberration")}
    for t in range(trials):
        seed = stream_seed(scene.scene.seed, "budget", t)
        rng = np.random.default_rng(seed)
        per["film_interpolation"].append(_film_like(scene, geom, seed, 0.0, method, rng, unflatness_um=0.0,
                                                    reseau_calibration_um=0.0, image_motion_um=(0.0, 0.0))[1])
        per["camera_mechanisms"].append(_film_like(
            scene, geom, seed, 0.0, method, rng, shrinkage_ppm=0.0, copy_shrinkage_ppm=0.0,
            shrinkage_anisotropy_ppm=0.0, thermal_delta_f=0.0, humidity_delta_pct=0.0, random_distortion_um=0.0,
            scanner_error_um=0.0, scanner_rotation_deg=0.0, reseau_error_um=0.0, reseau_calibration_um=0.0)[1])
        per["camera_calibration"].append(_calibration(scene, rng, calibration_points, calibration_sigma_um)[1])
    if scene.effects.refraction:
        per["refraction"].append(_ray_source(scene, fr, scene.scene.seed, "refraction")[1])
    if scene.effects.aberration:
        per["aberration"].append(_ray_source(scene, fr, scene.scene.seed, "aberration")[1])
    if mensuration_targets > 0:
        per["mensuration"] = [mensuration_um(scene, stream_seed(scene.scene.seed, "budget", 0), mensuration_targets,
                                             flat=False)]
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) if v else 0.0 for k, v in per.items()}
    return {"sources_um": rms, "total_um": float(math.sqrt(sum(v**2 for v in rms.values()))), "trials": trials}


def _comparator(scene: Scene, geom, seed: int, rng, sigma_um: float) -> tuple[float, float]:
    sc = _with(scene, seed, film_deformation=True)
    sc = dataclasses.replace(sc, film=dataclasses.replace(
        sc.film, shrinkage_ppm=0.0, copy_shrinkage_ppm=0.0, shrinkage_anisotropy_ppm=0.0, thermal_delta_f=0.0,
        humidity_delta_pct=0.0, random_distortion_um=0.0, unflatness_um=0.0))
    cam = FrameCamera(sc, 100.0, geom)
    x, y = _grid(sc)
    u, v = cam.scanner.apply(x, y)
    bx, by = _nominal_plate(cam, u, v)
    # a reference grid plate at 10 mm over the format, read by the comparator with noise
    w = sc.camera.width_px * sc.camera.pixel_pitch_um * 1e-3 / 2
    h = sc.camera.height_px * sc.camera.pixel_pitch_um * 1e-3 / 2
    gx, gy = np.meshgrid(np.arange(-w, w + 1e-9, 10.0), np.arange(-h, h + 1e-9, 10.0))
    gx, gy = gx.ravel(), gy.ravel()
    ru, rv = cam.scanner.apply(gx, gy)
    rx, ry = _nominal_plate(cam, ru, rv)
    rx = rx + rng.normal(0, sigma_um * 1e-3, rx.size)
    ry = ry + rng.normal(0, sigma_um * 1e-3, ry.size)
    coef = fit_comparator(rx, ry, gx, gy, half_size_mm=max(w, h))
    cx, cy = apply_comparator(coef, bx, by, half_size_mm=max(w, h))
    return _rms_um(bx - x, by - y), _rms_um(cx - x, cy - y)


def measured_mark_sigma_px(scene: Scene, work: Path) -> tuple[float, dict]:
    """Render the scene's reseau frame (flat ground, film grain) and measure it: the marks' sigma."""
    from stellarframe.measure.image_io import read_image
    from stellarframe.measure.reseau import measure_reseau
    from .terrain import render_terrain

    sc = dataclasses.replace(scene, terrain=dataclasses.replace(scene.terrain, flat=True),
                             render=dataclasses.replace(scene.render, spp=1, window_px=None))
    out = work / "reseau-frame"
    render_terrain(sc, out, in_process=True)
    r = sc.film
    cam = sc.camera
    fr = terrain_frame(sc)
    n_rows, n_cols = fr.camera.reseau.n_rows, fr.camera.reseau.n_cols
    res = measure_reseau(read_image(out / "frame.zarr").data, n_rows, n_cols,
                         r.reseau_pitch_mm / (cam.pixel_pitch_um * 1e-3))
    u, v = fr.camera.pixel_from_plate(fr.camera.reseau.true_mm[:, 0], fr.camera.reseau.true_mm[:, 1])
    ok = res.flag == 0
    err = np.hypot(res.u_px - u, res.v_px - v)[ok] / math.sqrt(2)
    return float(np.sqrt(np.mean(err**2))), {"found": int(ok.sum()), "expected": int(len(ok)),
                                             "median_stated_sigma_px": float(np.nanmedian(res.sigma_px[ok])),
                                             "rms_error_per_axis_px": float(np.sqrt(np.mean(err**2)))}


def mensuration_um(scene: Scene, seed: int, n_targets: int, *, flat: bool = True) -> float:
    """Render landmark windows (film grain on, every effect on) and centroid them against the truth; on flat
    ground (the budget's mensuration) or on the scene's own relief (``flat`` False)."""
    from stellarframe.render.mitsuba_frame import render_tile
    from stellarframe.render.tiles import finish_tile
    from .terrain import terrain_truth

    sc = dataclasses.replace(scene, scene=dataclasses.replace(scene.scene, seed=seed),
                             terrain=dataclasses.replace(scene.terrain, flat=flat or scene.terrain.flat))
    fr = terrain_frame(sc)
    tr = terrain_truth(fr)
    pitch_mm = sc.camera.pixel_pitch_um * 1e-3
    rad = 0.5 * sc.terrain.landmark_size_m / (fr.camera.geom.camera_local_m[2] / sc.camera.focal_length_mm * pitch_mm)
    # targets under a reseau cross are not measured (an operator would not point at them)
    res = tr["kind"] == "reseau"
    ru, rv = tr["u_px"][res].astype(float), tr["v_px"][res].astype(float)
    clear = 1.6 * rad + sc.film.reseau_arm_mm / pitch_mm + 2.0
    lm = [k for k in np.where(tr["kind"] == "landmark")[0]
          if np.min(np.hypot(ru - float(tr["u_px"][k]), rv - float(tr["v_px"][k]))) > clear][:n_targets]
    if not lm:
        raise StellarframeInputError(f"{scene.source}: every landmark target lies under a reseau cross; "
                                     "change terrain.landmarks or landmark_size_m")
    errs = []
    for i, k in enumerate(lm):
        u, v = float(tr["u_px"][k]), float(tr["v_px"][k])
        R = int(2 * rad) + 6
        wu, wv = int(u) - R, int(v) - R
        # stratified 32 x 32 samples: the render's own edge-sampling noise (~0.003 px) stays far below
        # the grain's
        exp, _ = render_tile(fr, (wu, wv, 2 * R, 2 * R), spp=1024, seed=seed + i, sampler="stratified")
        img = np.zeros((wv + 2 * R + 1, wu + 2 * R + 1), np.float32)
        img[wv:wv + 2 * R, wu:wu + 2 * R] = finish_tile(sc, exp, (wu, wv), (1000 + i, seed % 1000))
        cu, cv, _ = target_centroid(img, u, v, rad)
        errs.append(((cu - u) * pitch_mm, (cv - v) * pitch_mm))
    e = np.array(errs)
    return _rms_um(e[:, 0], e[:, 1])


def run_budget(scene: Scene, work: Path, *, trials: int = 20, mensuration_trials: int = 3, n_targets: int = 12,
               calibration_points: int = 200, calibration_sigma_um: float = 1.0, comparator_sigma_um: float = 0.2,
               progress=None) -> dict:
    """The whole budget (see the module docstring); returns the ``budget.json`` record."""
    if scene.scene.kind != "terrain":
        raise StellarframeInputError(f"{scene.source}: the error budget is for terrain scenes (scene.kind = \"terrain\")")
    if trials < 2:
        raise StellarframeInputError(f"--trials must be >= 2 for a Monte Carlo uncertainty, got {trials}")
    t0 = time.perf_counter()
    fr = terrain_frame(scene)
    geom = fr.camera.geom
    sigma_mark_px, mark_info = measured_mark_sigma_px(scene, work)
    method = "bilinear" if scene.measure.reseau_correction == "local" else "poly10"
    f = scene.film
    per: dict[str, list] = {k: [] for k in (*TABLE_3_3_UM, "mensuration")}
    for t in range(trials):
        seed = stream_seed(scene.scene.seed, "budget", t)
        rng = np.random.default_rng(seed)
        per["film_distortion"].append(_film_like(scene, geom, seed, sigma_mark_px, method, rng, unflatness_um=0.0,
                                                 scanner_error_um=0.0, scanner_rotation_deg=0.0,
                                                 image_motion_um=(0.0, 0.0)))
        per["refraction"].append(_ray_source(scene, fr, seed, "refraction"))
        per["camera_calibration"].append(_calibration(scene, rng, calibration_points, calibration_sigma_um))
        per["aberration"].append(_ray_source(scene, fr, seed, "aberration"))
        per["comparator_calibration"].append(_comparator(scene, geom, seed, rng, comparator_sigma_um))
        # the reseau correction's own errors (mark noise, calibration) are booked under film distortion
        per["camera_mechanisms"].append(_film_like(
            scene, geom, seed, 0.0, method, rng, shrinkage_ppm=0.0, copy_shrinkage_ppm=0.0,
            shrinkage_anisotropy_ppm=0.0, thermal_delta_f=0.0, humidity_delta_pct=0.0, random_distortion_um=0.0,
            scanner_error_um=0.0, scanner_rotation_deg=0.0, reseau_error_um=0.0, reseau_calibration_um=0.0))
        if t < mensuration_trials:
            m = mensuration_um(scene, seed, n_targets)
            per["mensuration"].append((math.nan, m))
        if progress:
            progress(t + 1, trials)
    sources = {}
    for k, vals in per.items():
        a = np.array(vals, float)
        n = len(a)
        rec = {"residual_before_um": float(np.nanmean(a[:, 0])) if not np.all(np.isnan(a[:, 0])) else None,
               "residual_after_um": float(np.mean(a[:, 1])),
               "uncertainty_before_um": (float(np.nanstd(a[:, 0], ddof=1) / math.sqrt(n))
                                         if n > 1 and not np.all(np.isnan(a[:, 0])) else None),
               "uncertainty_after_um": float(np.std(a[:, 1], ddof=1) / math.sqrt(n)) if n > 1 else None,
               "trials": n}
        if k in TABLE_3_3_UM:
            rec["table_3_3_um"] = TABLE_3_3_UM[k]
            # Table 3-3 is given to 0.1 um: a residual exceeds it when it is above the value plus half a
            # digit by more than twice its Monte Carlo uncertainty
            rec["exceeds_table_3_3"] = bool(rec["residual_after_um"] - 2 * (rec["uncertainty_after_um"] or 0)
                                            > TABLE_3_3_UM[k] + 0.05)
        sources[k] = rec
    total = math.sqrt(sum(sources[k]["residual_after_um"] ** 2 for k in TABLE_3_3_UM))
    total_u = math.sqrt(sum((sources[k]["residual_after_um"] * (sources[k]["uncertainty_after_um"] or 0)) ** 2
                            for k in TABLE_3_3_UM)) / max(total, 1e-12)
    with_m = math.sqrt(total**2 + sources["mensuration"]["residual_after_um"] ** 2)
    return {
        "scene": scene.scene.name, "trials": trials, "film_correction": method,
        "reseau_mark_sigma_px": sigma_mark_px, "reseau_mark_sigma_um": sigma_mark_px * scene.camera.pixel_pitch_um,
        "reseau_measurement": mark_info,
        "sources": sources,
        "total_rss_um": total, "total_rss_uncertainty_um": total_u, "table_3_3_total_um": TABLE_3_3_TOTAL_UM,
        "total_with_mensuration_um": with_m, "spec_um": SPEC_UM, "meets_spec": bool(with_m <= SPEC_UM),
        "exceeding_sources": [k for k in TABLE_3_3_UM if sources[k]["exceeds_table_3_3"]],
        "settings": {"calibration_points": calibration_points, "calibration_sigma_um": calibration_sigma_um,
                     "comparator_sigma_um": comparator_sigma_um, "mensuration_trials": mensuration_trials,
                     "mensuration_targets": n_targets, "film": {"random_distortion_um": f.random_distortion_um,
                                                                "random_correlation_mm": f.random_correlation_mm,
                                                                "reseau_pitch_mm": f.reseau_pitch_mm}},
        "wall_s": time.perf_counter() - t0,
    }


def spacing_study(scene: Scene, sigma_mark_um: float, *, pitches_mm=(5.0, 10.0, 20.0, 40.0),
                  correlations_mm=(10.0, 20.0, 40.0, 80.0), trials: int = 8) -> dict:
    """Residual film distortion after the reseau correction against reseau pitch and the film field's
    correlation length (GOPSS 3.6: 1-2 um at 1 cm), without the marks' calibration error (it adds in
    quadrature at any pitch). The knee, on the scene's correlation length: the sparsest reseau whose
    residual stays within 10 % of the densest one's."""
    method = "bilinear" if scene.measure.reseau_correction == "local" else "poly10"
    geom = terrain_frame(scene).camera.geom  # the film draws change, the orbit and attitude do not
    out = {"pitches_mm": list(pitches_mm), "correlations_mm": list(correlations_mm), "residual_um": {},
           "uncertainty_um": {}, "method": method}
    for L in correlations_mm:
        res, unc = [], []
        for p in pitches_mm:
            arm = min(scene.film.reseau_arm_mm, 0.4 * p)
            # the calibration error of the marks adds in quadrature whatever the pitch: left out
            # here, so that the curves show what the pitch changes (interpolation and mark noise)
            sc = dataclasses.replace(scene, film=dataclasses.replace(scene.film, reseau_pitch_mm=p, reseau_arm_mm=arm,
                                                                     random_correlation_mm=L, reseau_calibration_um=0.0))
            vals = []
            for t in range(trials):
                seed = stream_seed(scene.scene.seed, "budget_spacing", t, int(p * 10), int(L * 10))
                rng = np.random.default_rng(seed)
                vals.append(_film_like(sc, geom, seed, sigma_mark_um / scene.camera.pixel_pitch_um, method, rng,
                                       unflatness_um=0.0, scanner_error_um=0.0, scanner_rotation_deg=0.0)[1])
            res.append(float(np.mean(vals)))
            unc.append(float(np.std(vals, ddof=1) / math.sqrt(trials)))
        out["residual_um"][str(L)] = res
        out["uncertainty_um"][str(L)] = unc
    # the knee of the scene's correlation length's curve: the sparsest reseau whose residual stays
    # within 10 % of the densest one's (beyond it, the interpolation error takes over)
    L0 = scene.film.random_correlation_mm
    key = str(min(correlations_mm, key=lambda c: abs(c - L0)))
    r = np.array(out["residual_um"][key])
    k = int(np.max(np.where(r <= 1.1 * r[0])[0]))
    out["knee_pitch_mm"] = float(pitches_mm[k])
    out["knee_for_correlation_mm"] = float(key)
    return out
