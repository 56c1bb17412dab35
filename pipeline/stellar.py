"""The stellar pipeline's stages, each usable on its own: render, measure, identify, adjust.

``run_stellar`` chains them (``stellarframe run``): render -> detection and centroids with the frame's own
PSF width (``measure_frame``) -> identification by tracking from an a-priori attitude drawn with the scene's
prior error (``prior_attitude_scene``) -> least-squares attitude with covariance from the identification's
attitude -> products in the output folder (docs/conventions.md "Public interface"; docs/star-path.md).
``measure.oracle = true`` is the study mode that hands measurement and adjustment the truth instead.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stellarframe.adjust.attitude import AttitudeSolution, attitude_from_pixels
from stellarframe.adjust.consistency import TAIL_Z
from stellarframe.adjust.interior_calibration import attitude_with_calibration, calibrated_scene
from stellarframe.measure.centroid import Centroids, measure_centroids
from stellarframe.measure.sextractor_centroids import DETECT_THRESH_SIGMA, SEXTRACTOR_METHODS, sextractor_centroids
from stellarframe.render.detector import saturation_adu
from stellarframe.measure.detect import Detections, detect_stars
from stellarframe.measure.identify import identify_field, match_nearest
from stellarframe.measure.psf_estimate import estimate_psf_width
from stellarframe.measure.star_table import FLAGS_NOT_FOR_ADJUSTMENT, StarTable
from stellarframe.measure.image_io import MeasuredImage
from stellarframe.render.fits_io import write_fits
from stellarframe.render.stars import StarRender, render_star_field
from stellarframe.render.wcs import fit_tan_sip
from stellarframe.scenes.catalog import Catalog, load_hipparcos
from stellarframe.scenes.units import ARCSEC_PER_RAD
from stellarframe.scenes.errors import StellarframeInputError
from stellarframe.scenes.loader import scene_hash, scene_to_toml
from stellarframe.scenes.forward import ForwardModel
from stellarframe.scenes.model import Scene
from stellarframe.scenes.streams import stream
from .outputs import write_csv, write_json
from .provenance import provenance

__all__ = ["StellarRun", "StellarMeasurement", "simulate_stellar", "measure_stellar", "team_scene", "score_stellar",
           "stellar_image", "pointing_scene", "measure_image", "measure_frame", "centroid_method",
           "design_sigma_px",
           "centroid_scores", "prior_attitude_scene",
           "solution_record", "write_render", "run_stellar", "true_rows"]


def measure_image(image: MeasuredImage, *, psf_sigma_px: float, method: str = "gaussian-fit",
                  threshold_sigma: float = 5.0, fit_sigma: bool = True) -> tuple[Detections, Centroids]:
    """Detect and centroid the stars of an image (``fit_sigma`` False: the PSF width is known)."""
    det = detect_stars(image.data, psf_sigma_px=psf_sigma_px, threshold_sigma=threshold_sigma,
                       saturation_adu=image.saturation_adu)
    cen = measure_centroids(image.data, det.u_px, det.v_px, rms=det.rms, background=det.background,
                            method=method, psf_sigma_px=psf_sigma_px, gain_e_per_adu=image.gain_e_per_adu,
                            saturation_adu=image.saturation_adu, fit_sigma=fit_sigma)
    return det, cen


def centroid_method(scene: Scene | None, method: str | None = None) -> str:
    """The estimator ``measure.centroid`` names; ``auto``: the Gaussian fit for a Gaussian design (or no
    scene), the frame's effective PSF for a diffraction design (``optics.psf``: the lens's kind, not its
    parameters)."""
    m = method or (scene.measure.centroid if scene is not None else "auto")
    if m == "auto":
        return "gaussian-fit" if scene is None or scene.optics.psf == "gaussian" else "epsf-fit"
    return m


def design_sigma_px(scene: Scene) -> float:
    """The design's PSF width (px) the detection filter and the first fits start from: the Gaussian's sigma,
    or for a diffraction design the Gaussian that best matches a focused Airy core (0.42 lambda / D)."""
    if scene.optics.psf == "gaussian":
        return scene.optics.psf_sigma_um / scene.camera.pixel_pitch_um
    from stellarframe.scenes.psf_profile import lambda_over_d_px

    return max(0.42 * lambda_over_d_px(scene), 0.5)


def measure_frame(image: MeasuredImage, scene: Scene | None, *, method: str | None = None,
                  threshold_sigma: float | None = None, psf_sigma_px: float | None = None, epsf=None):
    """Detect and centroid a frame as the scene's instrument team would: ``(detections, centroids, psf)``.

    Gaussian fit: the PSF width is estimated from the frame's bright stars (measure/psf_estimate.py) and
    held for every star. ePSF fit: the calibrated effective PSF ``epsf`` (pipeline/psf_calibration.py), or
    without one the frame's own, built from its bright stars (measure/epsf.py), is fitted to every star.
    The scene's design width (``design_sigma_px``, or ``psf_sigma_px``; with no scene ``psf_sigma_px``) is
    only what the detection filter and the first fits start from. ``isophotal`` and ``xwin``: SExtractor's
    extraction and X_IMAGE or XWIN_IMAGE (measure/sextractor_centroids.py), ``threshold_sigma`` its
    isophote (default 1.5 rms per pixel, not the scene's matched-filter threshold). In the oracle mode
    a Gaussian design's (true) width is held. ``psf`` is the
    :class:`~stellarframe.measure.psf_estimate.PsfEstimate` or :class:`~stellarframe.measure.epsf.EffectivePsf`,
    or None when nothing was estimated.
    """
    from stellarframe.measure.epsf import EpsfFrame, build_epsf, fit_epsf

    sigma_px = psf_sigma_px or (design_sigma_px(scene) if scene is not None else 1.0)
    method = centroid_method(scene, method)
    if method in SEXTRACTOR_METHODS:
        # SExtractor's own extraction: its isophote (DETECT_THRESH, rms per pixel), not the matched filter's
        det, cen = sextractor_centroids(image, method, threshold_sigma=threshold_sigma or DETECT_THRESH_SIGMA)
        return det, cen, None
    thr = threshold_sigma or (scene.measure.detect_threshold_sigma if scene is not None else 5.0)
    oracle = scene is not None and scene.measure.oracle
    if method not in ("gaussian-fit", "epsf-fit") or (oracle and method == "gaussian-fit"):
        det, cen = measure_image(image, psf_sigma_px=sigma_px, method=method, threshold_sigma=thr,
                                 fit_sigma=scene is None or scene.optics.psf != "gaussian")
        return det, cen, None
    det, free = measure_image(image, psf_sigma_px=sigma_px, method="gaussian-fit", threshold_sigma=thr,
                              fit_sigma=True)
    psf = estimate_psf_width(free, det.flags, sigma_px)
    if method == "epsf-fit":
        if epsf is None:
            epsf = build_epsf([EpsfFrame(image.data, det.background, det.rms, image.gain_e_per_adu, free, det.flags)],
                              width_guess_px=psf.sigma_px)
        if epsf is not None:
            cen = fit_epsf(image.data, det.u_px, det.v_px, epsf, rms=det.rms, background=det.background,
                           gain_e_per_adu=image.gain_e_per_adu, saturation_adu=image.saturation_adu)
            return det, cen, epsf
        # too few bright stars for an ePSF: the Gaussian fit with the frame's width, and the record says so
    cen = measure_centroids(image.data, det.u_px, det.v_px, rms=det.rms, background=det.background,
                            method="gaussian-fit", psf_sigma_px=psf.sigma_px, gain_e_per_adu=image.gain_e_per_adu,
                            saturation_adu=image.saturation_adu, fit_sigma=False)
    return det, cen, psf


def centroid_scores(u_px, v_px, sigma_u_px, sigma_v_px, u_true_px, v_true_px) -> dict:
    """Scoring against the truth (campaigns, never the chain): the measured centroids' errors over their
    stated sigmas, as sums a campaign pools over trials: count, sums of squares per axis and the
    number beyond :data:`~stellarframe.adjust.consistency.TAIL_Z` per axis."""
    zu = (np.asarray(u_px) - u_true_px) / np.asarray(sigma_u_px)
    zv = (np.asarray(v_px) - v_true_px) / np.asarray(sigma_v_px)
    return {"n": int(zu.size), "sumsq_u": float(np.sum(zu**2)), "sumsq_v": float(np.sum(zv**2)),
            "beyond_u": int(np.sum(np.abs(zu) > TAIL_Z)), "beyond_v": int(np.sum(np.abs(zv) > TAIL_Z))}


def _drawn_attitude(scene: Scene, stream_name: str, sigma_deg) -> Scene:
    """The scene with its attitude moved by a draw of N(0, sigma_deg) (ra, dec, swing) from the scene
    seed's stream ``stream_name``."""
    a = scene.attitude
    d_ra, d_dec, d_sw = stream(scene.scene.seed, stream_name).standard_normal(3) * np.asarray(sigma_deg, float)
    dec = float(np.clip(a.dec_deg + d_dec, -90.0, 90.0))
    moved = dataclasses.replace(a, ra_deg=float((a.ra_deg + d_ra) % 360.0), dec_deg=dec,
                                swing_deg=float((a.swing_deg + d_sw + 180.0) % 360.0 - 180.0))
    return dataclasses.replace(scene, attitude=moved)


def prior_attitude_scene(scene: Scene) -> Scene:
    """The scene as the team knows it before the frame is solved: its attitude replaced by an a-priori
    attitude drawn with ``attitude.prior_sigma_deg`` from the scene seed's own stream (the truth stays
    the scene's; the draw only stands in for the coarse sensor or the previous frame)."""
    return _drawn_attitude(scene, "prior_attitude", scene.attitude.prior_sigma_deg)


def pointing_scene(scene: Scene) -> Scene:
    """The exposure's true pointing: the scene's attitude moved by a draw of ``attitude.pointing_sigma_deg``
    (the seed's ``pointing`` stream), so that successive exposures (a campaign's trials) see the sky at new
    sub-pixel phases as a tracker's sequence does; the scene itself when the sigmas are zero."""
    if not any(scene.attitude.pointing_sigma_deg):
        return scene
    return _drawn_attitude(scene, "pointing", scene.attitude.pointing_sigma_deg)


def _wrap_arcsec(d_rad: float) -> float:
    return float(((d_rad + np.pi) % (2 * np.pi) - np.pi) * ARCSEC_PER_RAD)


def solution_record(sol: AttitudeSolution, ids, truth_scene: Scene | None) -> dict:
    """``solution.json`` (docs/conventions.md). ``ids`` names the stars given to the adjustment."""
    ids = np.asarray(ids, dtype=object)
    used_ids = ids[sol.used]
    rec = {
        "ra_deg": np.degrees(sol.ra_rad), "dec_deg": np.degrees(sol.dec_rad),
        "swing_deg": np.degrees(sol.swing_rad),
        "sigma_arcsec": sol.sigma_arcsec,
        "sigma_apriori_arcsec": sol.sigma_apriori_arcsec,
        "covariance_rad2": {"parameters": ["ra", "dec", "swing"], "matrix": sol.cov_euler_rad2},
        "covariance_rotvec_cam_rad2": sol.cov_rotvec_rad2,
        "m0_um": sol.m0_um, "sigma_ref_um": sol.sigma_ref_um, "n_stars": sol.n_stars,
        "redundancy": sol.redundancy, "chi2": sol.chi2, "chi2_pvalue": sol.chi2_pvalue,
        "chi2_global": sol.chi2_global, "chi2_global_pvalue": sol.chi2_global_pvalue,
        "iterations": sol.iterations,
        "residuals_um": [{"id": str(i), "x": float(r[0]), "y": float(r[1]), "w": float(w)}
                         for i, r, w in zip(used_ids, sol.residuals_um, sol.w_max[sol.used])],
        "rejected": [{"id": str(ids[k]), "reason": "w-test (Baarda data snooping, alpha0 = 0.1 %)"}
                     for k in sol.rejected],
        "calibration": sol.calibration,
        "covariance_weather_calibration_rad2": sol.cov_euler_calibration_rad2,
        "R_cam_from_icrs": sol.R_cam_from_icrs, "notes": sol.notes,
        "conventions": "Qian eq. (1) angles: ra = alpha0, dec = delta0, swing = kappa0; sigma_arcsec.ra is "
                       "M_alpha0 (not multiplied by cos delta0); covariance = Q m0^2 (Qian eq. 4)",
    }
    if truth_scene is not None:
        a = truth_scene.attitude
        err = {"ra": _wrap_arcsec(sol.ra_rad - np.radians(a.ra_deg)),
               "dec": _wrap_arcsec(sol.dec_rad - np.radians(a.dec_deg)),
               "swing": _wrap_arcsec(sol.swing_rad - np.radians(a.swing_deg))}
        sig = sol.sigma_arcsec
        rec["truth"] = {"ra_deg": a.ra_deg, "dec_deg": a.dec_deg, "swing_deg": a.swing_deg,
                        "error_arcsec": err,
                        "normalised_error": {k: err[k] / sig[k] for k in ("ra", "dec", "swing")}}
    return rec


def write_render(stage: Path, scene: Scene, rendered: StarRender) -> None:
    """image.fits (TAN-SIP WCS, provenance cards), truth.csv and scene.toml into ``stage``."""
    t = rendered.truth
    wcs, err_px, degree = fit_tan_sip(rendered.forward, t["ra_deg"], t["dec_deg"], t["u_px"], t["v_px"])
    d, o = scene.detector, scene.optics
    cards = {
        "BUNIT": ("adu", "pixel unit"), "EXPTIME": (o.exposure_s, "[s] exposure"),
        "GAIN": (d.gain_e_per_adu, "[e-/adu]"), "RDNOISE": (d.read_noise_e, "[e-] read noise"),
        "BIASADU": (d.bias_adu, "[adu] bias"), "SKYE": (d.sky_e_per_px, "[e-/px] sky"),
        "SATURATE": (saturation_adu(d), "[adu]"),
        "PSFSIGMA": (design_sigma_px(scene), "[px] design PSF sigma (a start for the fits)"),
        "DATE-OBS": (scene.scene.epoch_utc, "UTC"), "SCENE": (scene.scene.name, "scene name"),
        "SCENEHSH": (scene_hash(scene)[:64], ""),
        "SEED": (scene.scene.seed, "noise seed"), "RENDERER": (scene.render.renderer, ""),
        "VARIANT": (rendered.variant or "none", "Mitsuba variant"), "WCSMAXER": (err_px, "[px] max WCS error"),
        "SIPORDER": (degree, "SIP order"), "CREATOR": ("stellarframe", ""),
    }
    write_fits(stage / "image.fits", rendered.adu, wcs=wcs, cards=cards)
    write_csv(stage / "truth.csv", t)
    from .catalogues import write_ds9_regions

    write_ds9_regions(stage / "truth.reg", t["u_px"], t["v_px"], labels=t["id"], color="red")
    (stage / "scene.toml").write_text(scene_to_toml(scene), encoding="utf-8")


@dataclass(frozen=True)
class StellarRun:
    """Everything one simulated frame produced (in memory)."""

    rendered: StarRender
    detections: Detections
    centroids: Centroids
    table: dict
    used: np.ndarray
    solution: AttitudeSolution
    record: dict
    timings: dict


@dataclass(frozen=True)
class StellarMeasurement:
    """One stellar image measured, identified and adjusted by the team (no truth: ``record`` has no
    ``truth`` block)."""

    detections: Detections
    centroids: Centroids
    table: StarTable
    used: np.ndarray
    solution: AttitudeSolution
    record: dict
    timings: dict = dataclasses.field(default_factory=dict)  # measure_s (detection, centroids), adjust_s


def _identified_solution(det, cen, psf, table, det_i, stars_i, ident, scene: Scene, solve, n_field: int
                         ) -> StellarMeasurement:
    """The identified stars named in the table, the unflagged ones adjusted by ``solve(use, stars_use)``."""
    ids = np.array([""] * len(cen.u_px), dtype=object)
    ids[det_i] = [f"HIP {h}" for h in stars_i.hip]
    table = dataclasses.replace(table, id=ids)
    keep = (table.flags[det_i] & FLAGS_NOT_FOR_ADJUSTMENT) == 0
    use, stars_use = det_i[keep], stars_i.take(np.nonzero(keep)[0])
    if use.size < 2:
        raise StellarframeInputError(
            f"{scene.source}: only {use.size} usable identified star(s) in the image (of {n_field} "
            "catalogue stars in the field): raise sky.magnitude_limit, the exposure or the aperture")
    sol = solve(use, stars_use)
    rec = solution_record(sol, ids[use], None)
    rec["knowledge"] = "oracle" if scene.measure.oracle else "instrument team"
    if psf is not None:
        rec["psf"] = psf.record()
    rec["identification"] = {**ident, "detections": int(len(cen.u_px)), "used": int(use.size)}
    return StellarMeasurement(det, cen, table, use, sol, rec)


def team_scene(scene: Scene) -> Scene:
    """What the team knows of a stellar frame before it is solved: the a-priori attitude
    (:func:`prior_attitude_scene`) and the calibrated camera (adjust/interior_calibration.py)."""
    return calibrated_scene(prior_attitude_scene(scene))


def measure_stellar(image: MeasuredImage, team: Scene, catalog: Catalog, *, settings: Scene | None = None,
                    epsf=None) -> StellarMeasurement:
    """The team's chain on one stellar image: detection and centroids (:func:`measure_frame`, with the
    measure settings of ``settings``, default ``team``), identification by tracking from the team's a-priori
    attitude, the adjustment with the team's calibrated camera (its calibration's errors in the covariance).
    ``team``: :func:`team_scene` of the frame's scene; nothing here reads the rendered truth."""
    import time

    t0 = time.perf_counter()
    det, cen, psf = measure_frame(image, settings or team, epsf=epsf)
    t1 = time.perf_counter()
    table = StarTable.from_measurement(det, cen, np.array([""] * len(cen.u_px), dtype=object), image.gain_e_per_adu)
    camera = ForwardModel(team)
    fi = identify_field(cen.u_px, cen.v_px, cen.flux, camera, catalog,
                        prior_sigma_rad=np.radians(team.attitude.prior_sigma_deg),
                        match_radius_px=team.measure.match_radius_px, usable=cen.ok)
    if fi is None:
        raise StellarframeInputError(
            f"{team.source}: the stars could not be identified from the a-priori attitude "
            f"(attitude.prior_sigma_deg = {list(team.attitude.prior_sigma_deg)}): fewer than 3 agreeing stars")
    ident = {"method": "tracking from the a-priori attitude (star-pair voting, TRIAD, Wahba)",
             "identified": int(fi.det.size), "prior_error_allowed_deg": float(np.degrees(fi.prior_error_rad)),
             "catalogue_stars_in_field": fi.catalogue_stars_in_field, "votes": fi.votes}
    m = _identified_solution(
        det, cen, psf, table, fi.det, fi.stars, ident, team,
        lambda use, st: attitude_with_calibration(team, cen.u_px[use], cen.v_px[use], cen.cov_px2[use], st,
                                                  R0=fi.R_cam_from_icrs,
                                                  common_shift_sigma_px=getattr(psf, "zero_sigma_px", None)),
        fi.catalogue_stars_in_field)
    return dataclasses.replace(m, timings={"measure_s": t1 - t0, "adjust_s": time.perf_counter() - t1})


def stellar_image(rendered: StarRender, scene: Scene) -> MeasuredImage:
    """A rendered frame as the measuring stage receives it (ADU, the detector's gain and saturation)."""
    d = scene.detector
    # the ADC's own counts: an 8- or 16-bit image is measured as it is (no float copy of the frame; every stage
    # reads windows or converts as it goes), a deeper one as float64
    data = rendered.adu if rendered.adu.dtype in (np.uint8, np.uint16) else rendered.adu.astype(np.float64)
    return MeasuredImage(data, d.gain_e_per_adu, saturation_adu(d), {})


def true_rows(ids, rendered: StarRender) -> np.ndarray:
    """Scoring only: each identified star's row in the rendered field's truth (``ids`` (N,) "HIP n"
    labels), -1 where the rendered field has no such star."""
    row_of = {int(h): k for k, h in enumerate(rendered.field.stars.hip)}
    return np.array([row_of.get(int(str(i).split()[1]), -1) for i in ids], dtype=np.int64)


def score_stellar(m: StellarMeasurement, rendered: StarRender, scene: Scene) -> dict:
    """Scoring only (campaigns, never the chain): the record with its ``truth`` block (the attitude's errors
    against the scene's, each used star's centroid against its rendered true position)."""
    rec = dict(m.record)
    rec["truth"] = solution_record(m.solution, m.table.id[m.used], scene)["truth"]
    fs = rendered.field
    cen, use = m.centroids, m.used
    true_k = true_rows(np.asarray(m.table.id)[use], rendered)
    good = true_k >= 0
    rec["truth"]["centroids"] = centroid_scores(cen.u_px[use][good], cen.v_px[use][good], cen.sigma_u_px[use][good],
                                                cen.sigma_v_px[use][good], fs.u_px[true_k[good]], fs.v_px[true_k[good]])
    rec["truth"]["misidentified"] = int(np.sum(~good) + np.sum(
        np.hypot(cen.u_px[use][good] - fs.u_px[true_k[good]], cen.v_px[use][good] - fs.v_px[true_k[good]])
        > scene.measure.match_radius_px))
    rec["notes"] = list(rec["notes"]) + list(rendered.notes)
    return rec


def simulate_stellar(scene: Scene, catalog: Catalog | None = None, *, epsf=None) -> StellarRun:
    """Render, measure, identify and adjust one stellar frame, in memory (``run`` and campaigns).

    ``epsf``: the team's calibrated effective PSF for the ePSF fit (a campaign calibrates once); without
    it, one is calibrated here when ``measure.psf_calibration_frames`` > 0 (pipeline/psf_calibration.py)."""
    import time

    catalog = catalog or load_hipparcos()
    if epsf is None and centroid_method(scene) == "epsf-fit" and scene.measure.psf_calibration_frames > 0:
        from .psf_calibration import calibrate_psf

        epsf = calibrate_psf(scene, catalog)
    t0 = time.perf_counter()
    rendered = render_star_field(scene, catalog, expected=False)
    t1 = time.perf_counter()
    image = stellar_image(rendered, scene)
    if scene.measure.oracle:
        # oracle study mode: match against the rendered true positions, start from the true attitude
        det, cen, psf = measure_frame(image, scene, epsf=epsf)
        t2 = time.perf_counter()
        fs = rendered.field
        table = StarTable.from_measurement(det, cen, np.array([""] * len(cen.u_px), dtype=object),
                                           image.gain_e_per_adu)
        mt = match_nearest(cen.u_px, cen.v_px, fs.u_px, fs.v_px, scene.measure.match_radius_px)
        ident = {"method": "oracle: nearest rendered true position", "identified": int(mt.det.size),
                 "ambiguous": int(mt.ambiguous.size), "catalogue_stars_in_field": int(len(fs.stars))}
        m = _identified_solution(
            det, cen, psf, table, mt.det, fs.stars.take(mt.cat), ident, scene,
            lambda use, st: attitude_from_pixels(rendered.forward, cen.u_px[use], cen.v_px[use], cen.cov_px2[use], st),
            len(fs.stars))
        m = dataclasses.replace(m, timings={"measure_s": t2 - t1, "adjust_s": time.perf_counter() - t2})
    else:
        # what a team knows: an a-priori attitude with its error and the calibrated camera; the stars are
        # identified by tracking from it and the adjustment starts from the identification's attitude
        m = measure_stellar(image, team_scene(scene), catalog, settings=scene, epsf=epsf)
    rec = score_stellar(m, rendered, scene)
    timings = {"time_render_s": t1 - t0, "time_measure_s": m.timings["measure_s"], "time_adjust_s": m.timings["adjust_s"]}
    return StellarRun(rendered, m.detections, m.centroids, m.table, m.used, m.solution, rec, timings)


def run_stellar(scene: Scene, stage: Path, *, catalog: Catalog | None = None, command: str = "run",
                report: bool = True) -> dict:
    """Render, measure, identify and adjust a stellar scene; write every product into ``stage``.

    Returns the solution record.
    """
    from .report import write_run_report

    scene = pointing_scene(scene)
    r = simulate_stellar(scene, catalog)
    write_render(stage, scene, r.rendered)
    r.table.write_csv(stage / "stars.csv")
    write_json(stage / "solution.json", r.record)
    write_json(stage / "provenance.json", provenance(scene, command=command, renderer=scene.render.renderer,
                                                     variant=r.rendered.variant))
    if report:
        write_run_report(stage, scene, r.rendered, r.detections, r.centroids, r.table, r.used, r.solution, r.record)
    return r.record
