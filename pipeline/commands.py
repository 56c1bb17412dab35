"""The work behind each ``stellarframe`` command (the CLI only parses)."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from stellarframe.scenes.errors import DataError, StellarframeInputError
from stellarframe.scenes.loader import MAX_PSF_SIGMA_PX, load_scene
from stellarframe.scenes.tables import float_column

from .outputs import OutputDir, read_csv, write_csv, write_json, write_parquet
from .provenance import provenance
from stellarframe.render.detector import saturation_adu

#: the exit code of a campaign that finished and wrote everything but failed one of its statistical tests
#: (pipeline/cli.py lists the codes): a script or CI job must be able to tell it from success
EXIT_TESTS_FAILED = 4

__all__ = ["cmd_render", "cmd_triangulate", "cmd_budget", "cmd_reseau", "cmd_measure", "cmd_adjust", "cmd_run",
           "cmd_precision", "cmd_solve", "cmd_centroid_test",
           "cmd_campaign", "cmd_mission"]




def _scene(args, path=None):
    return load_scene(path or args.scene, args.overrides, args.seed)


def cmd_render(args) -> int:
    from stellarframe.render.stars import render_star_field
    from stellarframe.scenes.catalog import load_hipparcos
    from .stellar import write_render

    scene = _scene(args)
    if scene.scene.kind == "terrain":
        return _render_terrain(args, scene)
    if args.scheduler is not None or args.workers != 1:
        raise StellarframeInputError("--scheduler and --workers apply to tiled terrain renders only")
    out = OutputDir(args.out)
    rendered = render_star_field(scene, load_hipparcos())
    with out as stage:
        write_render(stage, scene, rendered)
        write_json(stage / "provenance.json", provenance(scene, command="render", renderer=scene.render.renderer,
                                                         variant=rendered.variant))
    for n in rendered.notes:
        print(f"note: {n}", file=sys.stderr)
    print(f"rendered {len(rendered.truth['id'])} stars into {Path(args.out).resolve()}")
    return 0


def _render_terrain(args, scene) -> int:
    from .terrain import render_terrain

    if args.workers < 0:
        raise StellarframeInputError(f"--workers must be >= 0 (0: in this process, no Dask), got {args.workers}")
    if args.workers == 0 and args.scheduler is not None:
        raise StellarframeInputError("--workers 0 renders in this process; it cannot go with --scheduler")
    res = render_terrain(scene, Path(args.out), scheduler=args.scheduler, workers=max(args.workers, 1),
                         in_process=args.workers == 0)
    u0, v0, w, h = res["window_px"]
    mpx = w * h / 1e6
    print(f"rendered {w} x {h} px ({res['tiles']} tiles, {res['rendered']} this run"
          f"{', resumed' if res['resumed'] else ''}) in {res['wall_s']:.1f} s ({mpx / max(res['wall_s'], 1e-9):.2f} Mpx/s), "
          f"peak memory per worker {res['worker_peak_rss_mb_max']:.0f} MB, into {Path(args.out).resolve()}")
    return 0


def cmd_triangulate(args) -> int:
    from .triangulate import monte_carlo, run_triangulation, solution_record

    scene = _scene(args)
    trials = scene.adjustment.trials if args.trials is None else args.trials
    if trials < 0 or trials == 1:
        raise StellarframeInputError(f"--trials must be 0 or >= 2, got {trials}")
    out = OutputDir(args.out)
    design, sol, cols, summary = run_triangulation(scene)
    mc = monte_carlo(scene, trials) if trials else None
    with out as stage:
        write_json(stage / "solution.json", solution_record(design, sol, summary, mc))
        write_csv(stage / "landmarks.csv", cols)
        if mc is not None:
            write_json(stage / "montecarlo.json", mc)
        write_json(stage / "provenance.json", provenance(scene, command="triangulate"))
    s = summary
    print(f"{scene.scene.name}: {s['case']}, {s['frames']} frames, {s['landmarks']} landmarks, {s['control_points']} "
          f"control; s0^2 {s['sigma0_sq']:.3f} (redundancy {s['redundancy']}, chi2 p {s['chi2_pvalue']:.3f}), "
          f"{s['iterations']} iterations, {s['time_solve_s'] * 1e3:.1f} ms")
    ls = s["landmark_sigma_m"]
    if ls["along"] is not None:
        print(f"landmark sigma (rms): along-track {ls['along']:.2f} m ({ls['along'] / 0.3048:.1f} ft), cross-track "
              f"{ls['cross']:.2f} m ({ls['cross'] / 0.3048:.1f} ft), up {ls['up']:.2f} m")
    if mc is not None:
        print(f"Monte Carlo {trials} trials: empirical/predicted variance, camera/orbit parameters "
              f"{mc['ratio_global_min']:.3f}-{mc['ratio_global_max']:.3f}, points {mc['ratio_points_min']:.3f}-"
              f"{mc['ratio_points_max']:.3f}; chi-square rejection {100 * mc['chi2_rejection_rate']:.1f} % (alpha 5 %)")
    print(f"outputs in {Path(args.out).resolve()}")
    return 0


def cmd_budget(args) -> int:
    import tempfile

    from .budget import run_budget, spacing_study
    from .scheduling import progress_bar
    from .report import write_budget_report

    scene = _scene(args)
    for name, v, lo in (("--trials", args.trials, 2), ("--mensuration-trials", args.mensuration_trials, 1),
                        ("--calibration-points", args.calibration_points, 10)):
        if v < lo:
            raise StellarframeInputError(f"{name} must be >= {lo}, got {v}")
    for name, v in (("--calibration-sigma-um", args.calibration_sigma_um), ("--comparator-sigma-um", args.comparator_sigma_um)):
        if not v >= 0:
            raise StellarframeInputError(f"{name} must be >= 0, got {v}")
    out = OutputDir(args.out)
    with out as stage, tempfile.TemporaryDirectory(dir=stage) as work:
        b = run_budget(scene, Path(work), trials=args.trials, mensuration_trials=min(args.mensuration_trials, args.trials),
                       calibration_points=args.calibration_points, calibration_sigma_um=args.calibration_sigma_um,
                       comparator_sigma_um=args.comparator_sigma_um, progress=progress_bar)
        sp = None if args.no_spacing else spacing_study(scene, b["reseau_mark_sigma_um"])
        write_json(stage / "budget.json", b)
        if sp is not None:
            write_json(stage / "spacing.json", sp)
        write_budget_report(stage, b, sp)
        write_json(stage / "provenance.json", provenance(scene, command="budget", renderer="mitsuba"))
    for k, s in b["sources"].items():
        before = "" if s["residual_before_um"] is None else f"{s['residual_before_um']:8.3f} ->"
        tab = "" if s.get("table_3_3_um") is None else f"  (Table 3-3: {s['table_3_3_um']})"
        print(f"{k:24s} {before:>11s} {s['residual_after_um']:7.3f} +- {s['uncertainty_after_um'] or 0:.3f} um{tab}"
              f"{'  EXCEEDS' if s.get('exceeds_table_3_3') else ''}")
    print(f"total RSS {b['total_rss_um']:.3f} um (Table 3-3: {b['table_3_3_total_um']}); with mensuration "
          f"{b['total_with_mensuration_um']:.3f} um (spec {b['spec_um']}: {'met' if b['meets_spec'] else 'NOT met'})")
    if sp is not None:
        print(f"reseau spacing: knee at {sp['knee_pitch_mm']:g} mm for a {sp['knee_for_correlation_mm']:g} mm film field")
    print(f"outputs in {Path(args.out).resolve()}")
    return 0


def cmd_reseau(args) -> int:
    from stellarframe.measure.image_io import read_image
    from stellarframe.measure.reseau import measure_reseau

    out = OutputDir(args.out, inputs=[args.image]) if args.out else None
    img = read_image(args.image)
    H, W = img.data.shape
    if not 1 <= args.rows <= 10_000 or not 1 <= args.cols <= 10_000:
        raise StellarframeInputError(f"--rows / --cols must be in [1, 10000], got {args.rows} / {args.cols}")
    if not 4.0 <= args.pitch_px <= max(H, W):
        raise StellarframeInputError(f"--pitch-px must be in [4, {max(H, W)}] (the image's size), got {args.pitch_px}")
    for name, v in (("--arm-px", args.arm_px), ("--line-px", args.line_px)):
        if v is not None and not 0.5 <= v <= args.pitch_px:
            raise StellarframeInputError(f"{name} must be in [0.5, --pitch-px = {args.pitch_px}] px, got {v}")
    res = measure_reseau(img.data, args.rows, args.cols, args.pitch_px, arm_px=args.arm_px, line_px=args.line_px,
                         name=str(args.image))
    s = res.summary
    print(f"{args.image}: {s['marks_found']} of {s['marks_in_image']} crosses in the image measured "
          f"({s['outliers']} outliers, {s['missing']} not found); pitch {s['pitch_px']:.3f} px, rotation "
          f"{s['rotation_deg']:+.4f} deg, affine residual {s['affine_residual_rms_px']:.3f} px rms, "
          f"median sigma {s['median_sigma_px']:.3f} px, labelling {s['labelling']}")
    if out is not None:
        with out as stage:
            write_csv(stage / "reseau.csv", {"row": res.rows, "col": res.cols, "u_px": res.u_px, "v_px": res.v_px,
                                             "sigma_px": res.sigma_px, "flag": res.flag})
            write_json(stage / "reseau.json", {**s, "image": str(args.image),
                                               "flags": {"0": "measured", "1": "outlier to the lattice",
                                                         "2": "not found", "4": "at the image border"}})
            write_json(stage / "provenance.json", provenance(None, command="reseau",
                                                             inputs={"image": str(args.image)}))
    return 0


def cmd_measure(args) -> int:
    from stellarframe.measure.identify import identify_field
    from stellarframe.measure.image_io import MeasuredImage, read_image
    from stellarframe.measure.star_table import StarTable

    from .stellar import centroid_method, measure_frame

    if not args.scene and (args.overrides or args.seed is not None):
        raise StellarframeInputError("measure: --set and --seed change a scene: give it with --scene")
    scene = _scene(args, args.scene) if args.scene else None
    if args.psf_sigma_px is not None and not 0 < args.psf_sigma_px <= MAX_PSF_SIGMA_PX:
        raise StellarframeInputError(f"--psf-sigma-px must be in (0, {MAX_PSF_SIGMA_PX}] px, got {args.psf_sigma_px}")
    if args.threshold_sigma is not None and not args.threshold_sigma > 0:
        raise StellarframeInputError(f"--threshold-sigma must be > 0, got {args.threshold_sigma}")
    out = OutputDir(args.out, inputs=[args.image])
    img = read_image(args.image)
    gain, sat = img.gain_e_per_adu, img.saturation_adu
    if scene is not None:
        d = scene.detector
        gain = gain or d.gain_e_per_adu
        sat = sat or saturation_adu(d)
        if img.data.shape != (scene.camera.height_px, scene.camera.width_px):
            raise StellarframeInputError(
                f"{args.image}: image is {img.data.shape[1]} x {img.data.shape[0]} px but the scene's camera is "
                f"{scene.camera.width_px} x {scene.camera.height_px} ({scene.source}: [camera] width_px, height_px)")
    from .stellar import design_sigma_px

    # the design width only starts the fits: the frame's own width (or ePSF) is measured
    sigma = args.psf_sigma_px or (design_sigma_px(scene) if scene else None) or float(img.header.get("PSFSIGMA", 1.0))
    method = args.centroid or (scene.measure.centroid if scene else "auto")
    from stellarframe.measure.sextractor_centroids import DETECT_THRESH_SIGMA, SEXTRACTOR_METHODS

    if centroid_method(scene, method) in SEXTRACTOR_METHODS:
        thr = args.threshold_sigma or DETECT_THRESH_SIGMA  # SExtractor's isophote, rms per pixel
    else:
        thr = args.threshold_sigma or (scene.measure.detect_threshold_sigma if scene else 5.0)
    image = MeasuredImage(img.data, gain, sat, img.header)
    psf = None
    # the frame's own PSF width or ePSF (measure_frame), the design width only to start from
    det, cen, psf = measure_frame(image, scene, method=method, threshold_sigma=thr, psf_sigma_px=sigma)
    ids = np.array([""] * len(cen.u_px), dtype=object)
    if scene is not None:
        from stellarframe.scenes.catalog import load_hipparcos
        from stellarframe.scenes.forward import ForwardModel

        # the scene's attitude is the a-priori one, good to attitude.prior_sigma_deg: track from it
        from stellarframe.adjust.interior_calibration import calibrated_scene

        fi = identify_field(cen.u_px, cen.v_px, cen.flux, ForwardModel(calibrated_scene(scene)), load_hipparcos(),
                            prior_sigma_rad=np.radians(scene.attitude.prior_sigma_deg),
                            match_radius_px=scene.measure.match_radius_px, usable=cen.ok)
        if fi is not None:
            ids[fi.det] = [f"HIP {h}" for h in fi.stars.hip]
    from .catalogues import write_ds9_regions, write_sextractor_fits

    table = StarTable.from_measurement(det, cen, ids, gain)
    with out as stage:
        table.write_csv(stage / "stars.csv")
        write_ds9_regions(stage / "detections.reg", cen.u_px, cen.v_px, color="green")
        named = ids != ""
        write_ds9_regions(stage / "identified.reg", cen.u_px[named], cen.v_px[named], labels=ids[named], color="cyan",
                          radius_px=8.0)
        if args.fits_catalogue:
            write_sextractor_fits(stage / "stars.fits", table, gain_e_per_adu=gain)
        write_json(stage / "provenance.json", provenance(scene, command="measure", inputs={
            "image": str(args.image), "psf_sigma_px": sigma, "centroid": method, "threshold_sigma": thr,
            "psf_estimate": None if psf is None else psf.record()}))
    print(f"measured {len(cen.u_px)} stars ({int((ids != '').sum())} identified) into {Path(args.out).resolve()}")
    return 0


def _measured_dir(args) -> Path:
    d = Path(args.dir)
    if not d.is_dir():
        raise DataError(f"{d}: not a folder (expected the output folder of 'stellarframe measure' or 'run')")
    return d


def _identified_stars(d: Path, n_min: int, what: str):
    """DIR/stars.csv's stars usable for an adjustment: (table, indices, catalogue numbers)."""
    from stellarframe.measure.star_table import StarTable

    path = d / "stars.csv"
    table = StarTable.read_csv(path)
    use = table.for_adjustment()
    hips = table.hip_numbers(use, source=str(path))
    if len(use) < n_min:
        raise DataError(f"{path}: {len(use)} identified star(s) usable; {what} needs at least {n_min} "
                        "(run 'stellarframe measure' with --scene to identify them)")
    return table, use, hips


def cmd_adjust(args) -> int:
    from stellarframe.scenes.catalog import load_hipparcos
    from stellarframe.scenes.forward import ForwardModel
    from stellarframe.adjust.interior_calibration import attitude_with_calibration, calibrated_scene

    from .stellar import solution_record

    d = _measured_dir(args)
    scene = _scene(args)
    table, use, hips = _identified_stars(d, 2, "the attitude")
    team = calibrated_scene(scene)  # the team's calibrated camera (scenes' [calibration])
    stars = load_hipparcos().by_hip(hips, ForwardModel(team).epoch)
    sol = attitude_with_calibration(team, table.u_px[use], table.v_px[use], table.cov_px2(use), stars)
    truth = scene if (d / "truth.csv").is_file() else None
    rec = solution_record(sol, table.id[use], truth)
    with OutputDir(d, merge=True) as stage:
        write_json(stage / "solution.json", rec)
    s = rec["sigma_arcsec"]
    print(f"attitude ra {rec['ra_deg']:.6f} dec {rec['dec_deg']:.6f} swing {rec['swing_deg']:.6f} deg "
          f"(sigma {s['ra']:.2f}\", {s['dec']:.2f}\", {s['swing']:.2f}\") from {rec['n_stars']} stars -> {d / 'solution.json'}")
    return 0


def cmd_calibrate(args) -> int:
    """In-flight calibration (GOPSS 3.2.3) from a measured, identified star frame: calibration.json."""
    from stellarframe.adjust.interior_calibration import calibrate_in_flight, calibrated_scene
    from stellarframe.scenes.catalog import load_hipparcos
    from stellarframe.scenes.forward import ForwardModel

    d = _measured_dir(args)
    scene = _scene(args)
    c = scene.calibration
    if not any((c.sigma_focal_um, c.sigma_principal_point_um, c.sigma_k1, c.sigma_k2)):
        raise StellarframeInputError(f"{scene.source}: [calibration] sigma_focal_um, sigma_principal_point_um, sigma_k1 "
                                     "and sigma_k2 are all 0: nothing to calibrate (give the pre-flight calibration's "
                                     "sigmas; a zero one holds that value)")
    table, use, hips = _identified_stars(d, 6, "an in-flight calibration")
    pre = calibrated_scene(scene)  # the team's pre-flight values: the scene's camera plus a draw of their sigmas
    stars = load_hipparcos().by_hip(hips, ForwardModel(pre).epoch)
    cal = calibrate_in_flight(pre, table.u_px[use], table.v_px[use], table.cov_px2(use), stars)

    def camera_values(cam):
        return {"focal_length_mm": cam.focal_length_mm, "principal_point_mm": list(cam.principal_point_mm),
                "k1": cam.distortion.k1, "k2": cam.distortion.k2}

    sig = np.sqrt(np.diag(cal.covariance))
    rec = {"knowledge": "instrument team", "method": "in-flight calibration from a star field (GOPSS 3.2.3): f, "
           "x0, y0, k1, k2 as weighted unknowns of the attitude adjustment, constrained to the pre-flight values",
           "pre_flight": camera_values(pre.camera), "recovered": camera_values(cal.scene.camera),
           "sigma": {"focal_length_um": sig[0], "principal_point_um": [sig[1], sig[2]], "k1": sig[3], "k2": sig[4]},
           "covariance": cal.covariance.tolist(),
           "covariance_order": ["focal_length_um", "x0_um", "y0_um (up)", "k1", "k2"],
           "n_stars": int(cal.solution.n_stars), "chi2": cal.solution.chi2, "chi2_pvalue": cal.solution.chi2_pvalue}
    if (d / "truth.csv").is_file():  # a rendered frame: the scene's camera rendered it (scoring only)
        t, r = scene.camera, cal.scene.camera
        err = np.array([(r.focal_length_mm - t.focal_length_mm) * 1e3, (r.principal_point_mm[0] - t.principal_point_mm[0]) * 1e3,
                        (r.principal_point_mm[1] - t.principal_point_mm[1]) * 1e3, r.distortion.k1 - t.distortion.k1,
                        r.distortion.k2 - t.distortion.k2])
        rec["truth"] = {"error": err.tolist(), "normalised_error": (err / sig).tolist()}
    with OutputDir(d, merge=True) as stage:
        write_json(stage / "calibration.json", rec)
    r = cal.scene.camera
    print(f"in-flight calibration from {rec['n_stars']} stars: f {r.focal_length_mm:.5f} mm (+-{sig[0]:.2f} um), "
          f"principal point {r.principal_point_mm[0] * 1e3:+.2f}, {r.principal_point_mm[1] * 1e3:+.2f} um "
          f"(+-{sig[1]:.2f}, {sig[2]:.2f}), k1 {r.distortion.k1:.6f} (+-{sig[3]:.2g}), k2 {r.distortion.k2:.6f} "
          f"(+-{sig[4]:.2g}) -> {d / 'calibration.json'}")
    return 0


def cmd_run(args) -> int:
    from .stellar import run_stellar

    scene = _scene(args)
    if scene.scene.kind == "terrain":
        raise StellarframeInputError(
            f"{scene.source}: `run` measures and adjusts star fields; for a terrain scene use `stellarframe render`, "
            "then `stellarframe reseau` on the frame; `stellarframe budget` and `stellarframe triangulate` study it")
    out = OutputDir(args.out)
    with out as stage:
        rec = run_stellar(scene, stage)
    s, e = rec["sigma_arcsec"], rec["truth"]["error_arcsec"]
    outdir = Path(args.out).resolve()
    mode = "ORACLE " if rec.get("knowledge") == "oracle" else ""
    print(f"{mode}{scene.scene.name}: {rec['n_stars']} stars; error ra {e['ra']:+.3f}\" dec {e['dec']:+.3f}\" "
          f"swing {e['swing']:+.3f}\" (sigma {s['ra']:.3f}\", {s['dec']:.3f}\", {s['swing']:.3f}\"); m0 {rec['m0_um']:.3f} um")
    print(f"outputs in {outdir} (report: {outdir / 'report.html'})")
    return 0


def _qian_table(as_json: bool) -> int:
    """``precision --table qian``: the paper's table beside ours, cell by cell (adjust/qian_table.py)."""
    from stellarframe.adjust.qian_table import ABS_TOL_ARCSEC, REL_TOL, THEORETIC_LAYOUT, table_rows

    rows = table_rows()
    if as_json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"Qian et al.'s table (alpha0 120, delta0 25, kappa0 3 deg, m0 5 um; d = f/6, each row's effective f) "
          f"beside ours; agree = within {ABS_TOL_ARCSEC}\" + {REL_TOL:.1%}")
    print(f"{'n':>3s} {'f mm':>7s} {'formula':14s} {'angle':6s} {'paper':>8s} {'ours':>8s}  verdict")
    for r in rows:
        verdict = ("agrees" if r["agrees"] else "DIFFERS") if r["comparable"] else f"not comparable ({r['layout']})"
        print(f"{r['n']:3d} {r['f_mm']:7.2f} {r['formula']:14s} {r['angle']:6s} {r['paper_arcsec']:8.3f} "
              f"{r['ours_arcsec']:8.3f}  {verdict}")
    comp = [r for r in rows if r["comparable"]]
    print(f"{sum(r['agrees'] for r in comp)} of {len(comp)} comparable cells agree; the other {len(rows) - len(comp)} "
          f"(the theoretic rows for n != 9) need the paper's test-photograph layouts, which it does not give: ours "
          f"use {THEORETIC_LAYOUT}")
    return 0


def cmd_precision(args) -> int:
    from stellarframe.adjust import precision as P

    if args.table == "qian":
        return _qian_table(args.json)
    need = [o for o, v in (("--stars", args.stars), ("--layout", args.layout), ("--focal-length-mm", args.focal_length_mm),
                           ("--half-field-mm", args.half_field_mm), ("--dec-deg", args.dec_deg), ("--m0-um", args.m0_um))
            if v is None]
    if need:
        raise StellarframeInputError(f"precision: {', '.join(need)} required (or --table qian)")
    n, f, d, m0 = args.stars, args.focal_length_mm, args.half_field_mm, args.m0_um * 1e-3
    for name, val in (("--stars", n), ("--focal-length-mm", f), ("--half-field-mm", d), ("--m0-um", args.m0_um)):
        if not (val > 0 and math.isfinite(val)):
            raise StellarframeInputError(f"{name} must be a finite number > 0, got {val}")
    if not -90 < args.dec_deg < 90:
        raise StellarframeInputError(f"--dec-deg must be in (-90, 90), got {args.dec_deg}")
    a0, d0, k0 = np.radians([args.ra_deg, args.dec_deg, args.swing_deg])
    out: dict = {}
    try:
        if args.layout == "grid":
            xy = P.layout_grid(n, d)
        elif args.layout == "squares":
            xy = P.layout_squares(n, d)
        else:
            cols = read_csv(Path(args.layout))
            if "x_mm" not in cols or "y_mm" not in cols:
                raise DataError(f"{args.layout}: needs columns x_mm,y_mm")
            xy = np.stack([float_column(cols, "x_mm", args.layout), float_column(cols, "y_mm", args.layout)], 1)
            if len(xy) != n:
                raise DataError(f"{args.layout}: holds {len(xy)} stars but --stars is {n}")
    except ValueError as exc:
        raise StellarframeInputError(f"--layout {args.layout}: {exc}") from None
    if not np.isfinite(xy).all():
        raise StellarframeInputError(f"--layout {args.layout}: every x_mm, y_mm must be a finite number")
    try:
        out["eq4"] = P.classical(xy, f, m0, a0, d0, k0).arcsec()
    except np.linalg.LinAlgError:
        raise StellarframeInputError("the star layout does not determine the attitude (singular normal matrix)") from None
    if args.layout == "grid" and n == 4:
        out["eq5"] = P.qian_eq5(f, d, m0, d0).arcsec()
    if args.layout == "grid" and n == 9:
        out["eq6"] = P.qian_eq6(f, d, m0, d0).arcsec()
    # eqs. (8), (9) depend on n, f, d only (exact for n/4 concentric squares): printed for any layout
    out["eq8"] = P.qian_eq8(n, f, d, m0, d0).arcsec()
    out["eq9"] = P.qian_eq9(n, f, d, m0, d0).arcsec()
    out["eq7"] = P.manual_eq7(n, f, 2 * d, m0).arcsec()
    out["liebe"] = P.liebe(n, f, 2 * d, m0, d0).arcsec()
    out["quest"] = P.quest(xy, f, m0, a0, d0, k0).arcsec()
    if args.json:
        print(json.dumps(out, indent=2, sort_keys=True))
    else:
        print("formula   M_alpha0 (\")  M_delta0 (\")  M_kappa0 (\")")
        for k, v in out.items():
            print(f"{k:8s} {v['ra_arcsec']:13.4f} {v['dec_arcsec']:13.4f} {v['swing_arcsec']:13.4f}")
    return 0


def cmd_solve(args) -> int:
    from stellarframe.scenes.timescales import parse_epoch_utc
    from .solve import solve_image

    if not 0 < args.psf_sigma_px <= MAX_PSF_SIGMA_PX:
        raise StellarframeInputError(f"--psf-sigma-px must be in (0, {MAX_PSF_SIGMA_PX}] px, got {args.psf_sigma_px}")
    try:
        parse_epoch_utc(args.epoch_utc)
    except ValueError as exc:
        raise StellarframeInputError(f"--epoch-utc: {exc}") from None
    from .allocator import retain_freed_buffers

    retain_freed_buffers()  # frame after frame in one process: the freed maps are reused (pipeline/allocator.py)
    one = args.image[0]
    if len(args.image) > 1 or Path(one).is_dir() or any(ch in one for ch in "*?["):
        return _solve_batch(args)
    args.image = one
    out = OutputDir(args.out, inputs=[one]) if args.out else None
    from stellarframe.measure.kernel_threads import kernel_threads

    with kernel_threads() as threads:  # the process's cores for the detection's and the centroids' kernels
        rec, table = solve_image(args.image, args.fov_deg, epoch_utc=args.epoch_utc, psf_sigma_px=args.psf_sigma_px,
                                 fit_k1=not args.no_distortion, threads=threads)
    if out is not None:
        with out as stage:
            table.write_csv(stage / "stars.csv")
            write_json(stage / "solution.json", rec)
            write_json(stage / "provenance.json", provenance(None, command="solve", inputs={
                "image": str(args.image), "fov_deg": args.fov_deg, "epoch_utc": args.epoch_utc}))
    s = rec["sigma_arcsec"]
    print(f"{args.image}: ra {rec['ra_deg']:.5f} dec {rec['dec_deg']:.5f} roll {rec['roll_deg']:.3f} deg "
          f"(boresight sigma {s['boresight']:.1f} arcsec), fov {rec['fov_h_deg']:.3f} deg, {rec['n_stars']} stars, "
          f"{1e3 * rec['time_s']['total']:.0f} ms" + (f" -> {Path(args.out).resolve()}" if args.out else ""))
    pm = rec["plate_model"]
    if pm["rejected"]:
        print(f"plate model rejected (chi2 {pm['chi2']:.1f} on {pm['redundancy']}, p = {pm['pvalue']:.2g}): the "
              f"sigmas include the misfit (m0 = {pm['m0']:.2f}; a priori {pm['sigma_boresight_a_priori_arcsec']:.2f} arcsec)")
    return 0


def _solve_batch(args) -> int:
    """``solve`` over many images (pipeline/batch_solve.py): solutions.parquet, solutions.csv, provenance.json."""
    import statistics

    from .batch_solve import COLUMNS, SolveOptions, expand_images, solve_batch

    if not args.out:
        raise StellarframeInputError("solve: a batch of images needs --out DIR (for solutions.parquet and solutions.csv)")
    if args.scheduler is None and not 1 <= args.workers <= 256:
        raise StellarframeInputError(f"--workers must be in [1, 256], got {args.workers}")
    if not 1.0 <= args.fov_deg <= 60.0:
        raise StellarframeInputError(f"--fov-deg {args.fov_deg}: expected the horizontal field of view in degrees (1-60)")
    paths = expand_images(args.image)
    out = OutputDir(args.out, inputs=paths)
    opts = SolveOptions(args.fov_deg, args.epoch_utc, args.psf_sigma_px, not args.no_distortion)
    t0 = time.perf_counter()
    rows = solve_batch(paths, opts, workers=args.workers, scheduler=args.scheduler)
    wall = time.perf_counter() - t0
    with out as stage:
        write_parquet(stage / "solutions.parquet", rows)
        write_csv(stage / "solutions.csv", {k: [r[k] for r in rows] for k in COLUMNS})
        write_json(stage / "provenance.json", provenance(None, command="solve", inputs={
            "images": [str(p) for p in paths], "fov_deg": args.fov_deg, "epoch_utc": args.epoch_utc,
            "psf_sigma_px": args.psf_sigma_px, "fit_k1": not args.no_distortion}))
    ok = [r for r in rows if r["ok"]]
    med = statistics.median(r["time_s"] for r in rows)
    print(f"{len(ok)} of {len(rows)} images solved in {wall:.1f} s (median {1e3 * med:.0f} ms per image, "
          f"{args.workers if args.scheduler is None else 'scheduler'} workers) -> {Path(args.out).resolve()}")
    for r in [r for r in rows if not r["ok"]][:10]:
        print(f"  not solved: {r['file']}: {r['reason']}")
    return 0


def _float_list(text: str, name: str, lo: float, hi: float) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise StellarframeInputError(f"{name} {text!r}: expected comma-separated numbers, e.g. 0.5,1.0") from None
    if not vals or any(not lo <= x <= hi for x in vals):
        raise StellarframeInputError(f"{name} {text!r}: each value must be in [{lo}, {hi}]")
    return vals


def cmd_centroid_test(args) -> int:
    from stellarframe.measure.centroid import measure_centroids  # noqa: F401  (fail early if measure is broken)
    from .centroid_test import ESTIMATORS, run_centroid_test

    sigmas = _float_list(args.sigma_px, "--sigma-px", 0.2, 10.0)
    snrs = _float_list(args.snr, "--snr", 2.0, 1e5)
    ests = [e.strip() for e in args.estimators.split(",") if e.strip()]
    bad = [e for e in ests if e not in ESTIMATORS]
    if bad or not ests:
        raise StellarframeInputError(f"--estimators: unknown {', '.join(bad) or '(none)'}; choose from {', '.join(ESTIMATORS)}")
    if not 16 <= args.stars <= 100_000:
        raise StellarframeInputError(f"--stars must be in [16, 100000], got {args.stars}")
    for name, v in (("--background-e", args.background_e), ("--read-noise-e", args.read_noise_e)):
        if not v >= 0:
            raise StellarframeInputError(f"{name} must be >= 0, got {v}")
    if not args.gain_e_per_adu > 0:
        raise StellarframeInputError(f"--gain-e-per-adu must be > 0, got {args.gain_e_per_adu}")
    with OutputDir(args.out) as stage:
        rows = run_centroid_test(stage, sigmas, snrs, ests, args.stars, args.background_e, args.read_noise_e,
                                 args.gain_e_per_adu, args.seed)
    print(f"{'estimator':13s} {'sigma':>6s} {'SNR':>6s} {'rms/CRLB':>9s} {'norm std':>9s} {'S-curve px':>11s}")
    for r in rows:
        print(f"{r['estimator']:13s} {r['sigma_px']:6.2f} {r['snr']:6.0f} {r['ratio']:9.3f} "
              f"{r.get('normalised_std', float('nan')):9.3f} {r['phase_bias_noise_free_px']:11.2e}")
    print(f"outputs in {Path(args.out).resolve()}")
    return 0


def cmd_campaign(args) -> int:
    from .campaign import parse_sweeps, run_campaign

    scene = _scene(args)
    sweeps = parse_sweeps(args.sweep)
    if not 1 <= args.batch_size <= 100_000:
        raise StellarframeInputError(f"--batch-size must be in [1, 100000], got {args.batch_size}")
    if args.workers is not None and not 1 <= args.workers <= 256:
        raise StellarframeInputError(f"--workers must be in [1, 256], got {args.workers}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise StellarframeInputError(f"--out {out}: exists and is not a folder")
    budget = None
    if args.budget is not None:
        bj = Path(args.budget) / "budget.json"
        try:
            budget = json.loads(bj.read_text())
            budget["sources"], budget["total_rss_um"]  # noqa: B018 (the keys the report needs)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise StellarframeInputError(f"--budget {args.budget}: no readable budget.json from `stellarframe budget` "
                                         f"({exc.__class__.__name__})") from None
    summary = run_campaign(scene, out, args.trials, sweeps, scheduler=args.scheduler, batch_size=args.batch_size,
                           mode=args.mode, workers=args.workers)
    if budget is not None:
        from .report import write_campaign_report

        write_campaign_report(out, summary, budget)
    for p in summary["points"]:
        par = ", ".join(f"{k}={v}" for k, v in p["parameters"].items()) or "nominal"
        a = p["angles"]
        print(f"{par}: {p['trials']} trials; empirical/predicted sigma "
              f"ra cos dec {a['ra_cosdec']['empirical_over_predicted']:.3f}, "
              f"dec {a['dec']['empirical_over_predicted']:.3f}, swing {a['swing']['empirical_over_predicted']:.3f} "
              f"(95 % band {a['dec']['band95'][0]:.3f}-{a['dec']['band95'][1]:.3f}); "
              f"global chi2 test rejects {100 * p['chi2_global_reject_rate_5pct']:.1f} %; bias z "
              f"{a['ra_cosdec']['bias_z']:+.2f} / {a['dec']['bias_z']:+.2f} / {a['swing']['bias_z']:+.2f}")
        if any(a[k].get("psf_zero_sigma_arcsec", 0.0) > 0 for k in a):
            alone = " / ".join(f"{a[k]['bias_z_trials_alone']:+.2f}" for k in ("ra_cosdec", "dec", "swing"))
            zero = " / ".join(f"{a[k]['psf_zero_sigma_arcsec'] * 1e3:.2f}" for k in ("ra_cosdec", "dec", "swing"))
            print(f"{par}: bias z with the PSF calibration's zero (drawn once) in its standard error; against the "
                  f"trials alone {alone} (the zero's sigma {zero} mas)")
    for t in summary["failed_tests"]:
        print(f"FAILED {t}")
    print(f"{'all tests pass' if summary['all_tests_pass'] else str(len(summary['failed_tests'])) + ' test(s) fail'}; "
          f"outputs in {out.resolve()}")
    return 0 if summary["all_tests_pass"] else EXIT_TESTS_FAILED


def _mission_from_products(args) -> int:
    """``mission --from-products DIR``: the measuring and adjusting stage on a products folder
    (pipeline/mission_products.py), as a team runs it on its own data: no scene given, nothing rendered, no
    truth read or written (docs/mission.md "The team's knowledge")."""
    from stellarframe.scenes.catalog import load_hipparcos

    from .mission import measure_and_adjust, systematic_sigma_um
    from .mission_campaign import COORDS, FT_PER_M
    from .mission_products import read_products
    from .single_model import single_model_analysis
    from .triangulate import landmark_columns, solution_record

    given = [name for name, v in (("a scene file", args.scene), ("--trials", args.trials),
                                  ("--products", args.products), ("--set", args.overrides), ("--seed", args.seed),
                                  ("--workers", args.workers), ("--scheduler", args.scheduler)) if v]
    if given:
        raise StellarframeInputError(f"--from-products {args.from_products}: the products folder holds its scene and "
                                     f"is measured once; {', '.join(given)} cannot go with it")
    src = Path(args.from_products)
    if not src.is_dir():
        raise StellarframeInputError(f"--from-products {src}: not a folder (expected a mission products folder, "
                                     "written by stellarframe mission ... --products)")
    out = OutputDir(args.out, inputs=[src])
    products = read_products(src)
    scene = products.scene
    # the booked residual systematics: the mission scene's own value, else its camera design's budget
    sigma_sys, _ = systematic_sigma_um(scene)
    m = measure_and_adjust(products, load_hipparcos(), sigma_sys)
    sol, design = m.solution, m.design
    cols = landmark_columns(design, sol, scored=False)
    summary = {"case": scene.adjustment.case, "frames": design.n_frames, "points": len(design.point_ids),
               "landmarks": int((~design.control).sum()), "control_points": int(design.control.sum()),
               "observations": len(design.visible), "sigma0_sq": sol.sigma0_sq, "redundancy": sol.redundancy,
               "chi2_pvalue": sol.chi2_pvalue, "iterations": sol.iterations}
    rec = solution_record(design, sol, summary, None, scored=False)
    in_flight = None if m.in_flight is None else {k: v for k, v in m.in_flight.items() if k != "camera"}
    rec.update({"knowledge": "instrument team", "products": str(src.resolve()),
                "sigma_systematic_um": m.sigma_systematic_um, "stellar": m.attitude.records,
                "points_measured": m.points, "in_flight_calibration": in_flight, "timings": m.timings,
                "data_snooping": m.snooping,
                # GOPSS 3.4.2's shares as the team predicts them (no truth: no errors)
                "single_model": single_model_analysis(design, m.observations, sol, scored=False)[0]})
    with out as stage:
        write_json(stage / "solution.json", rec)
        write_csv(stage / "landmarks.csv", cols)
        write_json(stage / "provenance.json", provenance(scene, command="mission --from-products",
                                                         inputs={"products": str(src.resolve()),
                                                                 "knowledge": "instrument team"}))
    lm = np.asarray(cols["kind"]) == "landmark"
    print(f"{scene.scene.name}: {summary['case']}, {summary['frames']} frames, {summary['landmarks']} landmarks and "
          f"{summary['control_points']} control points measured from {src}; s0^2 {sol.sigma0_sq:.3f} (redundancy "
          f"{sol.redundancy}, chi2 p {sol.chi2_pvalue:.3f})")
    for k in COORDS:
        s = float(np.sqrt(np.mean(np.asarray(cols[f"sigma_{k}_m"])[lm] ** 2)))
        print(f"  {k:6s} predicted sigma {s:7.2f} m ({s * FT_PER_M:.1f} ft)")
    print(f"outputs in {Path(args.out).resolve()}")
    return 0


def cmd_mission(args) -> int:
    from stellarframe.adjust.frame_adjustment import simulate_observations

    from .mission import fly
    from .mission_campaign import COORDS, FT_PER_M, run_mission_campaign
    from .single_model import single_model_analysis
    from .mission_report import write_mission_report
    from .triangulate import run_triangulation, solution_record

    if args.from_products is not None:
        return _mission_from_products(args)
    if args.scene is None:
        raise StellarframeInputError("mission: give a scene file, or --from-products DIR")
    scene = _scene(args)
    if args.trials is not None and args.trials < 2:
        raise StellarframeInputError(f"--trials must be >= 2 for a Monte Carlo campaign, got {args.trials}")
    # merged, not replaced: DIR holds the campaign's resumable batches/ and manifest (pipeline/mission_campaign.py)
    out = OutputDir(args.out, merge=True)  # checks the target before any work
    products = None
    if args.products:
        # the three stages by hand, so that the measuring stage's inputs can be written (fly does the same)
        from stellarframe.scenes.catalog import load_hipparcos

        from .mission import acquire, measure_and_adjust, score, systematic_sigma_um

        sigma_sys, budget = systematic_sigma_um(scene)
        cat = load_hipparcos()
        products, truth, extras = acquire(scene, cat)
        run = score(measure_and_adjust(products, cat, sigma_sys), products, truth, extras, budget)
    else:
        run = fly(scene)
    geo_design, geo_sol, _, geo = run_triangulation(scene)
    # the geometric simulation's single-model shares (its design's stated sigmas; exact observations: the shares
    # depend on the weights and the geometry only)
    geo["single_model"] = single_model_analysis(
        geo_design, simulate_observations(geo_design, np.random.default_rng(0), sources=()), geo_sol, scored=False)[0]
    campaign = None
    if args.trials:
        campaign = run_mission_campaign(scene, Path(args.out), args.trials, scheduler=args.scheduler,
                                        workers=args.workers)
    rec = run.record
    summary = {"case": rec["case"], "frames": rec["frames"], "points": rec["landmarks"] + rec["control_points"],
               "landmarks": rec["landmarks"], "control_points": rec["control_points"], "observations": rec["observations"],
               "sigma0_sq": rec["sigma0_sq"],
               "redundancy": rec["redundancy"], "chi2_pvalue": rec["chi2_pvalue"], "iterations": rec["iterations"]}
    sol_rec = solution_record(run.design, run.solution, summary, None)
    sol_rec["mission"] = rec
    sol_rec["knowledge"] = rec["knowledge"]
    sol_rec["single_model"] = rec["single_model"]
    sol_rec["geometric_simulation"] = {"command": "stellarframe triangulate", "landmark_sigma_m": geo["landmark_sigma_m"],
                                       "sigma_image_um": scene.adjustment.sigma_image_um,
                                       "sigma_stellar_arcsec": scene.adjustment.sigma_stellar_arcsec,
                                       "single_model": geo["single_model"]}
    with out as stage:
        write_json(stage / "solution.json", sol_rec)
        write_csv(stage / "landmarks.csv", run.landmarks)
        if campaign is not None:
            from .outputs import write_parquet

            write_parquet(stage / "trials.parquet", campaign["rows"])
            write_json(stage / "campaign.json", campaign["summary"])
        write_json(stage / "provenance.json", provenance(scene, command="mission", renderer="mitsuba",
                                                         inputs={"trials": args.trials or 0,
                                                                 "knowledge": rec["knowledge"]}))
        write_mission_report(stage, scene, rec, run.landmarks, None if campaign is None else campaign["summary"],
                             sol_rec["geometric_simulation"], sol_rec["single_model"],
                             None if campaign is None else campaign["rows"])
        if products is not None:
            from .mission_products import write_products

            write_products(stage / "products", products)
    c = {k: np.asarray(v)[np.asarray(run.landmarks["kind"]) == "landmark"] for k, v in run.landmarks.items()}
    print(f"{scene.scene.name}: {rec['case']}, {rec['frames']} frames, {rec['landmarks']} landmarks and "
          f"{rec['control_points']} control points from pixels; "
          f"s0^2 {rec['sigma0_sq']:.3f} (redundancy {rec['redundancy']}, chi2 p {rec['chi2_pvalue']:.3f})")
    for k in COORDS:
        print(f"  {k:6s} rms error {np.sqrt(np.mean(c[f'error_{k}_m'] ** 2)):7.2f} m, predicted sigma "
              f"{np.sqrt(np.mean(c[f'sigma_{k}_m'] ** 2)):7.2f} m ({np.sqrt(np.mean(c[f'sigma_{k}_m'] ** 2)) * FT_PER_M:.1f} ft)")
    print("single-model analysis, predicted rms landmark error m (this flight's error with that group alone): "
          + "; ".join(f"{g}: " + ", ".join(f"{k} {v['predicted']['m'][k]:.1f} ({v['flight_error']['m'][k]:.1f})"
                                           for k in COORDS) for g, v in sol_rec["single_model"]["groups"].items()))
    if campaign is not None:
        sm = campaign["summary"]
        print(f"Monte Carlo: {sm['trials_ok']} of {sm['trials']} trials")
        for k in COORDS:
            p = sm["landmarks"][k]["pooled"]
            print(f"  {k:6s} pooled sigma ratio {p['sigma_ratio']['value']:.3f} (band {p['sigma_ratio']['band'][0]:.3f}-"
                  f"{p['sigma_ratio']['band'][1]:.3f}), bias z {p['bias_z']['value']:+.2f}")
        for g, per in (sm.get("single_model") or {}).items():
            print(f"  {g} share: " + ", ".join(
                f"{k} rms {per[k]['empirical_rms_m']:.2f} / predicted {per[k]['predicted_sigma_m']:.2f} m (ratio "
                f"{per[k]['pooled']['sigma_ratio']['value']:.3f}, z {per[k]['pooled']['bias_z']['value']:+.2f})"
                for k in COORDS))
        for name, v in (sm.get("in_flight_calibration") or {}).items():
            if isinstance(v, dict):
                print(f"  in-flight {name:5s} sigma ratio {v['sigma_ratio']['value']:.3f} (band "
                      f"{v['sigma_ratio']['band'][0]:.3f}-{v['sigma_ratio']['band'][1]:.3f}), bias z "
                      f"{v['bias_z']['value']:+.2f}, beyond 3 sigma {v['beyond_3_sigma']['value']:.1%}, max |z| "
                      f"{v['max_abs_z']:.2f}")
        ds = sm.get("data_snooping")
        if ds:
            t = ds["mean_w2_test"]
            print(f"  data snooping: {ds['observations_rejected']} observations rejected in {ds['trials_with_rejections']}"
                  f" trials; photo w mean square before snooping {ds['mean_w2']:.3f} +- {ds['mean_w2_standard_error']:.3f}"
                  f" (z {t['value']:+.2f}, |z| <= {t['band'][1]:g})")
        dp = sm.get("drawn_parts")
        if dp:
            print("  photogrammetric share without its drawn parts (the reseau's calibration, the camera's prior), "
                  "pooled ratio (bias z): " + ", ".join(
                      f"{q} {v['rest']['sigma_ratio']['value']:.3f} ({v['rest']['bias_z']['value']:+.2f})"
                      for q, v in dp.items()))
        print(f"  {len(sm['failures'])} failed tests" + (": " + "; ".join(sm["failures"][:6]) if sm["failures"] else ""))
    print(f"outputs in {Path(args.out).resolve()}")
    return EXIT_TESTS_FAILED if campaign is not None and campaign["summary"]["failures"] else 0
