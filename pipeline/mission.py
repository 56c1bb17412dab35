"""``stellarframe mission``: the GOPSS system from pixels (docs/mission.md).

One trial (:func:`fly`) renders, measures and adjusts a whole mission of scenes/mission.py:

1. the team's knowledge: an ephemeris (the true orbit plus one draw of ``adjustment.sigma_orbit_*``), a
   calibrated terrain camera (principal point and distance: the truth plus one draw of
   ``adjustment.sigma_principal_point_um`` / ``sigma_focal_um``; lens distortion: a simulated calibration of
   ``CALIBRATION_POINTS`` points at ``CALIBRATION_SIGMA_UM``, as ``stellarframe budget`` does), the nominal
   stellar mounts, the reseau calibration file and the targets' identities (which target is which in every
   frame: an operator's point transfer);
2. every stellar frame rendered, identified from an a-priori attitude and solved from its pixels
   (pipeline/stellar.py); each gives the terrain camera's attitude through its nominal mount; the two are
   averaged with their covariances, and the mounts' calibration error (common to every exposure) enters the
   attitude prior's frame-to-frame covariance;
3. every terrain frame read out in windows (render/terrain_windows.py) around each landmark target (where the
   operator pointed: the target's place to the nearest pixel, moved by up to ``POINTING_PX``) and around the
   four reseau crosses of its lattice cell (at their nominal scan positions); targets and crosses measured,
   film distortion corrected by reseau interpolation, then lens distortion, aberration and refraction
   (measure/terrain_points.py);
4. the combined adjustment (adjust/frame_adjustment.py: orbit elements, camera constants, per-frame
   attitude, landmarks) on those coordinates with their covariances.

The truth (scenes/mission.py's :class:`~stellarframe.scenes.mission.MissionTruth`) places the windows and
scores the results; no measuring or adjusting step reads it. The local frame L of the adjustment is the
team's own: the system O of GOPSS eq. (3.8) at the middle exposure's *ephemeris* position.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from types import MappingProxyType

import erfa
import numpy as np

from stellarframe.adjust.attitude import euler_jacobian
from stellarframe.adjust.frame_adjustment import FrameDesign, Observations, build_and_solve
from stellarframe.adjust.orbit import OrbitArc, elements_covariance, elements_from_state
from stellarframe.measure.terrain_points import (PlateCorrections, cell_corners, film_corrected_mm, ideal_photo_mm,
                                                 measure_cross, measure_target)
from stellarframe.render.terrain_windows import render_window
from stellarframe.scenes.catalog import Catalog, load_hipparcos
from stellarframe.scenes.errors import StellarframeInputError
from stellarframe.scenes.frame_geometry import local_system, osculating_sphere
from stellarframe.scenes.mission import MissionTruth, mission_truth
from stellarframe.scenes.model import Scene
from stellarframe.scenes.platform import orbit_state
from stellarframe.scenes.rotations import gopss_angles, rotvec_matrix
from stellarframe.scenes.streams import stream
from stellarframe.scenes.timescales import parse_epoch_utc
from stellarframe.scenes.units import RAD_PER_ARCSEC

from .budget import residual_systematics_um, simulated_distortion_calibration
from .stellar import simulate_stellar
from .triangulate import landmark_columns

__all__ = ["LocalDatum", "TeamAttitude", "MissionRun", "fly", "systematic_sigma_um", "in_flight_calibration",
           "pre_flight_distortion_sigma", "single_model_analysis", "SINGLE_MODEL_SOURCES", "stellar_attitudes",
           "CALIBRATION_POINTS", "CALIBRATION_SIGMA_UM", "POINTING_PX"]

#: the pre-flight distortion calibration the team holds: points of known direction over the format, read
#: to this sigma (a collimator bank; GOPSS 3.2.3: "calibration data")
CALIBRATION_POINTS = 200
CALIBRATION_SIGMA_UM = 1.0
#: targets rendered and centroided against their truth for the mensuration term of the systematics budget
MENSURATION_TARGETS = 8
#: draws per error group of the single-model analysis
SINGLE_MODEL_DRAWS = 200
#: the operator points at a target to within this many pixels (uniform, per axis)
POINTING_PX = 1.5
#: window margins beyond the target's surround and the cross's arm, px
_MARGIN_PX = 4
#: the crosses are searched this far (mm) about their nominal scan places: the film's shrinkage (500 + 200 ppm,
#: docs/conventions.md "Physics") moves the format's edge crosses by up to 0.16 mm
CROSS_SEARCH_MM = 0.3
_D = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class LocalDatum:
    """The adjustment's local frame L: ``R_local_from_ecef`` (3, 3) and ``origin_ecef_m`` (3,)."""

    R_local_from_ecef: np.ndarray
    origin_ecef_m: np.ndarray

    def local_from_ecef(self, xyz) -> np.ndarray:
        return (np.asarray(xyz, float) - self.origin_ecef_m) @ self.R_local_from_ecef.T

    def ecef_from_local(self, xyz) -> np.ndarray:
        return np.asarray(xyz, float) @ self.R_local_from_ecef + self.origin_ecef_m


@dataclass(frozen=True)
class TeamAttitude:
    """The terrain camera's attitude from the stellar cameras: per exposure ``R_cam_from_gcrs`` (nf, 3, 3) and
    the covariance of its errors as small rotations in camera axes, all exposures jointly (3 nf, 3 nf) rad^2,
    with the stellar solutions' records."""

    R_cam_from_gcrs: np.ndarray
    cov_rotvec_rad2: np.ndarray
    records: list


@dataclass(frozen=True, eq=False)
class MissionRun:
    """One trial: the design (the team's model, with the truth for scoring), observations, solution,
    landmark columns, the measurement records and timings."""

    design: FrameDesign
    observations: Observations
    solution: object
    landmarks: dict
    record: dict


def _c2t(epoch_utc: str) -> np.ndarray:
    ep = parse_epoch_utc(epoch_utc)
    return erfa.c2t06a(ep.tt1, ep.tt2, ep.utc1, ep.utc2, 0.0, 0.0)


def _rotvec(R: np.ndarray) -> np.ndarray:
    """The rotation vector of a rotation matrix (SciPy's)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def stellar_attitudes(truth: MissionTruth, catalog: Catalog, sigma_mount_rad: float) -> TeamAttitude:
    """Solve every stellar frame from its pixels and carry each to the terrain camera through its nominal mount
    N_s; average the cameras of an exposure with weights (C_s + C_mount)^-1 (rotations in camera axes).

    The estimate of camera s errs by N_s^T (t_s + m_s): its stellar error t_s (covariance C_s: the solution's
    a-priori covariance, independent per frame) and its mount's calibration error m_s (sigma_mount per axis,
    the same at every exposure). The mean is sum_s A_sj (.) with A_sj = (sum W)^-1 W_sj, so its covariance
    between exposures j and k is sum_s A_sj C_mount A_sk^T, plus sum_s A_sj C_sj A_sj^T when j = k."""
    nf = len(truth.exposures)
    ns = len(truth.mounts_nominal)
    Cm = np.eye(3) * sigma_mount_rad**2
    R_out, A, C_st, recs = [], [], [], []
    for e in truth.exposures:
        ests, covs = [], []
        for s, (sc, N) in enumerate(zip(e.stellar, truth.mounts_nominal)):
            run = simulate_stellar(sc, catalog)
            sol = run.solution
            Jinv = np.linalg.inv(euler_jacobian(sol.R_cam_from_icrs))
            C = Jinv @ sol.cov_euler_apriori_rad2 @ Jinv.T
            ests.append(N.T @ sol.R_cam_from_icrs)
            covs.append(N.T @ C @ N)
            recs.append({"exposure": e.index, "camera": s + 1, **_stellar_summary(run.record)})
        ref = ests[0]
        W = [np.linalg.inv(c + Cm) for c in covs]
        Wsum_inv = np.linalg.inv(sum(W))
        A_j = [Wsum_inv @ w for w in W]
        r = sum(a @ _rotvec(est @ ref.T) for a, est in zip(A_j, ests))
        R_out.append(rotvec_matrix(r) @ ref)
        A.append(A_j)
        C_st.append(covs)
    cov = np.zeros((3 * nf, 3 * nf))
    for j in range(nf):
        for k in range(nf):
            blk = sum(A[j][s] @ Cm @ A[k][s].T for s in range(ns))
            if j == k:
                blk = blk + sum(A[j][s] @ C_st[j][s] @ A[j][s].T for s in range(ns))
            cov[3 * j:3 * j + 3, 3 * k:3 * k + 3] = blk
    return TeamAttitude(np.array(R_out), 0.5 * (cov + cov.T), recs)


def _stellar_summary(rec: dict) -> dict:
    t = rec.get("truth", {})
    return {"n_stars": rec["n_stars"], "sigma_arcsec": rec["sigma_apriori_arcsec"], "chi2_pvalue": rec["chi2_pvalue"],
            "identified": rec["identification"]["identified"], "error_arcsec": t.get("error_arcsec")}


def _angles(R_cam_from_L: np.ndarray, O: np.ndarray) -> np.ndarray:
    """(omega, phi, kappa) rad of a camera attitude about the frame's own O_j (GOPSS eqs. 3.7-3.9:
    R_cam_from_L = diag(1, -1, -1) R_j O_j)."""
    return gopss_angles(_D @ R_cam_from_L @ O.T)


def _angles_jacobian(R_cam_from_L: np.ndarray, O: np.ndarray, step: float = 1e-7) -> np.ndarray:
    """d(omega, phi, kappa) / d(small rotation in camera axes), central differences (3, 3)."""
    J = np.zeros((3, 3))
    a0 = _angles(R_cam_from_L, O)
    for k in range(3):
        t = np.zeros(3)
        t[k] = step
        ap = gopss_angles(_D @ rotvec_matrix(t) @ R_cam_from_L @ O.T, a0)
        am = gopss_angles(_D @ rotvec_matrix(-t) @ R_cam_from_L @ O.T, a0)
        J[:, k] = (ap - am) / (2 * step)
    return J


def _ephemeris(truth: MissionTruth, rng) -> dict:
    """The team's ephemeris and the frames it defines: elements (true and as known), their covariance,
    the datum L, the arc, and per exposure the stations, Earth-fixed velocities and systems O_j in L."""
    sc = truth.scene
    a = sc.adjustment
    mid = truth.exposures[len(truth.exposures) // 2]
    r, v = orbit_state(mid.terrain.platform)
    el_true = elements_from_state(r, v)
    el_cov = elements_covariance(el_true, a.sigma_orbit_position_m, a.sigma_orbit_velocity_m_s)
    el_team = rng.multivariate_normal(el_true, el_cov)
    c2t = _c2t(mid.terrain.scene.epoch_utc)
    dts = np.array([e.dt_s - mid.dt_s for e in truth.exposures])
    itrs = OrbitArc(c2t, np.eye(3), np.zeros(3))
    p = itrs.stations_local(el_team, np.array([-0.5, 0.0, 0.5]))
    O_L, origin, *_ = local_system(p[1], p[2] - p[0])
    datum = LocalDatum(O_L, origin)
    arc = OrbitArc(c2t, O_L, origin)
    S = arc.stations_local(el_team, dts)
    Sp, Sm = arc.stations_local(el_team, dts + 0.5), arc.stations_local(el_team, dts - 0.5)
    vel = Sp - Sm
    O = []
    for j in range(len(dts)):
        Oj, *_ = local_system(datum.ecef_from_local(S[j]), vel[j] @ O_L)
        O.append(Oj @ O_L.T)
    centre_ecef, radius = osculating_sphere(origin)
    return {"el_true": el_true, "el_cov": el_cov, "el_team": el_team, "datum": datum, "arc": arc, "dt_s": dts,
            "stations": S, "velocity_local_m_s": vel, "O": np.array(O), "sphere_centre": datum.local_from_ecef(centre_ecef),
            "sphere_radius_m": radius}


def _window_half(radius_px: float) -> int:
    return int(math.ceil(1.6 * radius_px)) + _MARGIN_PX


def _measure_frame(truth: MissionTruth, j: int, corr: PlateCorrections, scene: Scene, points: list,
                   rng, timings: dict, sigma_sys_um: float) -> list:
    """Measure exposure j's landmark targets ``points`` (indices) and their cells' crosses: per point
    (index, ideal x, y mm, covariance (2, 2) mm^2, record)."""
    e = truth.exposures[j]
    fr = e.frame
    cam = scene.camera
    film = scene.film
    pitch_mm = cam.pixel_pitch_um * 1e-3
    cu, cv = (cam.width_px - 1) / 2.0, (cam.height_px - 1) / 2.0
    # the target's image radius from the design size and the ephemeris height (the team's knowledge)
    rad_px = 0.5 * scene.terrain.landmark_size_m / (corr.height_m / cam.focal_length_mm * pitch_mm)
    reseau = fr.camera.reseau
    calibration = {(int(r), int(c)): (float(x), float(y), film.reseau_calibration_um * 1e-3)
                   for r, c, (x, y) in zip(reseau.rows, reseau.cols, reseau.calibrated_mm)}
    arm_px = film.reseau_arm_mm / pitch_mm
    search_px = int(math.ceil(CROSS_SEARCH_MM / pitch_mm))
    # a cross window holds the template (arm + 2 px) at every place of the search, with 2 px to spare
    cross_half_px = int(math.ceil(arm_px)) + 4 + search_px
    half_line_px = 0.5 * film.reseau_line_um * 1e-3 / pitch_mm
    # where the targets are (truth): only to place the operator's windows
    u_t, v_t, _ = fr.camera.project(fr.landmarks.local_m[points])
    crosses: dict = {}
    out = []
    spp = scene.mission.window_spp
    for k, i in enumerate(points):
        t0 = time.perf_counter()
        off = rng.uniform(-POINTING_PX, POINTING_PX, 2)
        win = render_window(fr, int(round(u_t[k] + off[0])), int(round(v_t[k] + off[1])), _window_half(rad_px),
                            int(i), spp=spp)
        timings["render_s"] += time.perf_counter() - t0
        tm = measure_target(win, rad_px)
        rec = {"frame": j, "id": truth.landmark_ids[i], "u_px": tm.u_px, "v_px": tm.v_px, "sigma_px": tm.sigma_px,
               "error_u_px": tm.u_px - u_t[k], "error_v_px": tm.v_px - v_t[k]}
        if not tm.ok:
            rec["flag"] = "target not measured"
            out.append((i, math.nan, math.nan, None, rec))
            continue
        x_nom, y_nom = (tm.u_px - cu) * pitch_mm, -(tm.v_px - cv) * pitch_mm
        q = cell_corners(x_nom, y_nom, reseau.nominal_mm, reseau.pitch_mm)
        fits = []
        for m in q:
            key = (int(reseau.rows[m]), int(reseau.cols[m]))
            if key not in crosses:
                un = cu + reseau.nominal_mm[m, 0] / pitch_mm
                vn = cv - reseau.nominal_mm[m, 1] / pitch_mm
                t0 = time.perf_counter()
                w = render_window(fr, int(round(un)), int(round(vn)), cross_half_px, 10_000 + int(m),
                                  spp=scene.mission.reseau_window_spp)
                timings["render_s"] += time.perf_counter() - t0
                crosses[key] = measure_cross(w, un, vn, arm_px, half_line_px, search_px=search_px)
            fits.append(crosses[key])
        if sum(c.ok for c in fits) < 3:
            rec["flag"] = "fewer than 3 reseau crosses measured in the cell"
            out.append((i, math.nan, math.nan, None, rec))
            continue
        c = film_corrected_mm(tm, fits, reseau.rows[q], reseau.cols[q], calibration)
        x, y = ideal_photo_mm(c.x_mm, c.y_mm, corr)
        s2 = sigma_sys_um**2 * 1e-6
        cov = np.diag([c.sigma_x_mm[0] ** 2 + s2, c.sigma_y_mm[0] ** 2 + s2])
        rec.update({"x_mm": float(x[0]), "y_mm": float(y[0]), "sigma_film_um": [float(c.sigma_x_mm[0] * 1e3),
                                                                              float(c.sigma_y_mm[0] * 1e3)],
                    "crosses": len(fits), "film_correction": c.method})
        out.append((i, float(x[0]), float(y[0]), cov, rec))
    # scoring only: each cross's error against its true scan position
    lut = {(int(r), int(c)): k for k, (r, c) in enumerate(zip(reseau.rows, reseau.cols))}
    for key, cf in crosses.items():
        k = lut[key]
        ut, vt = fr.camera.pixel_from_plate(reseau.true_mm[k:k + 1, 0], reseau.true_mm[k:k + 1, 1])
        timings.setdefault("crosses", []).append({"frame": j, "row": key[0], "col": key[1], "ok": cf.ok,
                                                  "sigma_px": [cf.sigma_u_px, cf.sigma_v_px],
                                                  "error_px": [float(cf.u_px - ut[0]), float(cf.v_px - vt[0])]})
    return out


def in_flight_calibration(truth: MissionTruth, catalog: Catalog, pp_mm, f_mm: float, distortion) -> dict:
    """The terrain camera's interior orientation recovered in flight (GOPSS 3.2.3): its star frame
    (scenes/mission.py ``calibration_star_scene``) rendered, measured and identified from its pixels, then f,
    x0, y0, k1, k2 adjusted from the team's pre-flight values (``pp_mm``, ``f_mm``, ``distortion``) with the
    pre-flight sigmas (adjust/interior_calibration.py ``calibrate_in_flight``). Returns the recovered camera,
    the covariance (5, 5) (um, um, um (y0 up), 1, 1), the rms per axis over the format of the photo
    displacement the k1, k2 covariance leaves (um), the stars used and, for scoring, the errors."""
    from stellarframe.adjust.interior_calibration import calibrate_in_flight, with_interior
    from stellarframe.scenes.forward import ForwardModel
    from stellarframe.scenes.mission import calibration_star_scene

    sc = calibration_star_scene(truth)
    run = simulate_stellar(sc, catalog)
    c = sc.camera
    k1, k2 = c.distortion.k1, c.distortion.k2
    # the team's pre-flight camera; the pre-flight k1, k2 sigmas are those of the simulated calibration
    delta = [(f_mm - c.focal_length_mm) * 1e3, (pp_mm[0] - c.principal_point_mm[0]) * 1e3,
             (pp_mm[1] - c.principal_point_mm[1]) * 1e3, distortion[0] - k1, distortion[1] - k2, 0.0, 0.0]
    sig_k = pre_flight_distortion_sigma(truth.scene)
    pre = with_interior(dataclasses.replace(sc, calibration=dataclasses.replace(
        sc.calibration, sigma_k1=sig_k[0], sigma_k2=sig_k[1], values="given")), delta)
    use = run.used
    hips = [int(str(i).split()[1]) for i in np.asarray(run.table.id)[use]]
    stars = catalog.by_hip(hips, ForwardModel(pre).epoch)
    cal = calibrate_in_flight(pre, run.centroids.u_px[use], run.centroids.v_px[use], run.centroids.cov_px2[use], stars)
    r = cal.scene.camera
    err = np.array([(r.focal_length_mm - c.focal_length_mm) * 1e3, (r.principal_point_mm[0] - c.principal_point_mm[0]) * 1e3,
                    (r.principal_point_mm[1] - c.principal_point_mm[1]) * 1e3, r.distortion.k1 - k1, r.distortion.k2 - k2])
    sig = np.sqrt(np.diag(cal.covariance))
    # the photo displacement of dk1, dk2 over the format: f x_n (dk1 r^2 + dk2 r^4), rms per axis
    W = c.width_px * c.pixel_pitch_um * 1e-3 / 2
    H = c.height_px * c.pixel_pitch_um * 1e-3 / 2
    x, y = (g.ravel() / c.focal_length_mm for g in np.meshgrid(np.linspace(-W, W, 21), np.linspace(-H, H, 11)))
    r2 = x * x + y * y
    G = np.concatenate([np.c_[x * r2, x * r2 * r2], np.c_[y * r2, y * r2 * r2]]) * c.focal_length_mm * 1e3
    rms = float(np.sqrt(np.mean(np.einsum("ij,jk,ik->i", G, cal.covariance[3:5, 3:5], G))))
    return {"camera": r, "covariance": cal.covariance.tolist(), "distortion_rms_um": rms, "n_stars": int(use.size),
            "chi2_pvalue": float(cal.solution.chi2_pvalue), "sigma": sig.tolist(),
            "truth": {"error": err.tolist(), "normalised_error": (err / sig).tolist()}}


def pre_flight_distortion_sigma(scene: Scene, draws: int = 40) -> tuple[float, float]:
    """The pre-flight calibration's sigmas of k1, k2: the scatter of :data:`CALIBRATION_POINTS`-point simulated
    calibrations (:func:`~.budget.simulated_distortion_calibration`) of the scene's design."""
    rng = stream(scene.scene.seed, "mission_calibration", 1)
    est = np.array([simulated_distortion_calibration(scene, rng, CALIBRATION_POINTS, CALIBRATION_SIGMA_UM)[:2]
                    for _ in range(draws)])
    s = np.std(est, axis=0, ddof=1)
    return float(s[0]), float(s[1])


def systematic_sigma_um(scene: Scene) -> tuple[float, dict | None]:
    """The residual systematic sigma per photo coordinate (um) the team books: ``mission.sigma_systematic_um``
    when the scene gives it, else the camera design's budget (:func:`~.budget.residual_systematics_um`,
    with the same pre-flight calibration as the trials); with that budget's record."""
    if scene.mission.sigma_systematic_um is not None:
        return float(scene.mission.sigma_systematic_um), None
    b = residual_systematics_um(scene, calibration_points=CALIBRATION_POINTS, calibration_sigma_um=CALIBRATION_SIGMA_UM,
                                mensuration_targets=MENSURATION_TARGETS)
    return b["total_um"], b


def fly(scene: Scene, *, catalog: Catalog | None = None, sigma_systematic_um: float | None = None) -> MissionRun:
    """One mission trial from pixels (the module docstring); the scene's seed draws every random part.
    ``sigma_systematic_um``: the booked residual systematics (:func:`systematic_sigma_um` of the scene when
    None; a campaign computes it once)."""
    budget = None
    if sigma_systematic_um is None:
        sigma_systematic_um, budget = systematic_sigma_um(scene)
    t_start = time.perf_counter()
    catalog = catalog or load_hipparcos()
    a = scene.adjustment
    if scene.measure.reseau_correction != "local":
        raise StellarframeInputError(f"{scene.source}: the mission's windowed read-out measures the four crosses of "
                                     "each target's cell: measure.reseau_correction must be \"local\"")
    truth = mission_truth(scene)
    t_truth = time.perf_counter()
    nf = len(truth.exposures)
    eph = _ephemeris(truth, stream(scene.scene.seed, "mission_ephemeris"))
    datum, O = eph["datum"], eph["O"]
    cal_rng = stream(scene.scene.seed, "mission_calibration")
    cam = scene.camera
    pp_team = np.asarray(cam.principal_point_mm) + cal_rng.normal(0, a.sigma_principal_point_um * 1e-3, 2)
    f_team = cam.focal_length_mm + cal_rng.normal(0, a.sigma_focal_um * 1e-3)
    dist_team = simulated_distortion_calibration(scene, cal_rng, CALIBRATION_POINTS, CALIBRATION_SIGMA_UM)
    interior_cov, in_flight = None, None
    if scene.mission.interior == "in-flight":
        in_flight = in_flight_calibration(truth, catalog, pp_team, f_team, dist_team)
        r = in_flight["camera"]
        pp_team, f_team = np.array(r.principal_point_mm), r.focal_length_mm
        dist_team = np.array([r.distortion.k1, r.distortion.k2, r.distortion.p1, r.distortion.p2])
        # (f, x0, y0) um^2 -> (x0, y0, f) mm^2
        C = np.asarray(in_flight["covariance"])[np.ix_([1, 2, 0], [1, 2, 0])] * 1e-6
        interior_cov = 0.5 * (C + C.T)
        sigma_systematic_um = math.hypot(sigma_systematic_um, in_flight["distortion_rms_um"])
    # 2. the stellar cameras
    att = stellar_attitudes(truth, catalog, a.sigma_relative_arcsec * RAD_PER_ARCSEC)
    t_stellar = time.perf_counter()
    ang_team, ang_true, J = np.zeros((nf, 3)), np.zeros((nf, 3)), np.zeros((3 * nf, 3 * nf))
    R_team_L = []
    for j, e in enumerate(truth.exposures):
        to_L = _c2t(e.terrain.scene.epoch_utc).T @ datum.R_local_from_ecef.T  # L axes -> GCRS axes
        Rt = att.R_cam_from_gcrs[j] @ to_L
        R_team_L.append(Rt)
        ang_team[j] = _angles(Rt, O[j])
        ang_true[j] = _angles(e.R_terrain_from_gcrs @ to_L, O[j])
        J[3 * j:3 * j + 3, 3 * j:3 * j + 3] = _angles_jacobian(Rt, O[j])
    angle_cov = J @ att.cov_rotvec_rad2 @ J.T
    # 3. the terrain frames
    eff = scene.effects
    timings = {"render_s": 0.0}
    win_rng = stream(scene.scene.seed, "mission_windows")
    visible, photo, cov, point_recs = [], [], [], []
    for j, e in enumerate(truth.exposures):
        S = eph["stations"][j]
        up = (S - eph["sphere_centre"]) / np.linalg.norm(S - eph["sphere_centre"])
        corr = PlateCorrections(
            f_mm=float(f_team), pp_mm=(float(pp_team[0]), float(pp_team[1])), distortion=tuple(dist_team),
            R_cam_from_local=R_team_L[j], up_local=up,
            height_m=float(np.linalg.norm(S - eph["sphere_centre"]) - eph["sphere_radius_m"] - scene.terrain.mean_height_m),
            earth_radius_m=eph["sphere_radius_m"] + scene.terrain.mean_height_m,
            v_cam_m_s=R_team_L[j] @ eph["velocity_local_m_s"][j], distortion_on=eff.distortion,
            aberration_on=eff.aberration, refraction_on=eff.refraction)
        seen = [i for i in range(len(truth.landmark_ids)) if abs(int(truth.model_of_landmark[i]) - j) <= 1]
        for i, x, y, c, rec in _measure_frame(truth, j, corr, scene, seen, win_rng, timings,
                                                  sigma_systematic_um):
            point_recs.append(rec)
            if c is None:
                continue
            visible.append((j, i))
            photo.append((x, y))
            cov.append(c)
    t_terrain = time.perf_counter()
    n_pts = len(truth.landmark_ids)
    seen_by = np.bincount([v[1] for v in visible], minlength=n_pts)
    if np.any(seen_by < 2):
        bad = [truth.landmark_ids[i] for i in np.nonzero(seen_by < 2)[0]]
        raise StellarframeInputError(f"{scene.source}: landmarks measured on fewer than two frames: {', '.join(bad)}")
    # 4. the combined adjustment
    S_true = np.array([datum.local_from_ecef(e.frame.camera.geom.ecef_from_local(e.frame.camera.geom.camera_local_m))
                       for e in truth.exposures])
    design = FrameDesign(
        f_mm=cam.focal_length_mm, pp_mm=tuple(cam.principal_point_mm), O_frames=O, angles_true=ang_true,
        dt_s=eph["dt_s"], stations_true=S_true, points_true=datum.local_from_ecef(truth.landmarks_ecef_m),
        point_ids=list(truth.landmark_ids), control=truth.control.copy(), visible=visible,
        sigma_image_mm=float(np.sqrt(np.mean([np.trace(c) / 2 for c in cov]))), sigma_pp_mm=a.sigma_principal_point_um * 1e-3,
        sigma_f_mm=a.sigma_focal_um * 1e-3, sigma_control_m=a.sigma_control_m, angle_cov=angle_cov, orbit=eph["arc"],
        elements_true=eph["el_true"], elements_cov=eph["el_cov"], sphere_centre=eph["sphere_centre"],
        sphere_radius_m=eph["sphere_radius_m"], nadir_height_m=np.full(nf, scene.terrain.mean_height_m),
        interior_cov_mm2=interior_cov,
        format_mm=(cam.width_px * cam.pixel_pitch_um * 1e-3, cam.height_px * cam.pixel_pitch_um * 1e-3),
        meta={"seed": scene.scene.seed, "geometry": datum,
              "height_m": float(np.linalg.norm(eph["stations"][nf // 2] - eph["sphere_centre"]) - eph["sphere_radius_m"]),
              "base_m": float(np.linalg.norm(eph["stations"][-1] - eph["stations"][0]) / max(nf - 1, 1)),
              "heading_local": eph["velocity_local_m_s"][nf // 2] / np.linalg.norm(eph["velocity_local_m_s"][nf // 2])})
    # the survey of the control targets (the truth plus its error); the landmarks have none
    survey = design.points_true + stream(scene.scene.seed, "mission_control").normal(0, a.sigma_control_m, (n_pts, 3))
    survey[~truth.control] = 0.0
    obs = Observations(np.array(photo), np.array([pp_team[0], pp_team[1], f_team]), eph["el_team"], ang_team,
                       survey, photo_cov_mm2=np.array(cov))
    t0 = time.perf_counter()
    sol = build_and_solve(design, obs)
    t_solve = time.perf_counter() - t0
    cols = landmark_columns(design, sol)
    # where each point lies along the track, from the first station (the strip's plot)
    heading = design.meta["heading_local"]
    cols["along_track_km"] = (sol.points - eph["stations"][0]) @ heading / 1e3
    ii, st, an = design.layout()
    sig_g = np.sqrt(np.diag(sol.cov_global))
    ang_err = (sol.x_global[an].reshape(-1, 3) - ang_true) / RAD_PER_ARCSEC
    ang_sig = sig_g[an].reshape(-1, 3) / RAD_PER_ARCSEC
    prior_err = (ang_team - ang_true) / RAD_PER_ARCSEC
    record = {
        "knowledge": "instrument team",
        "case": a.case, "frames": nf, "landmarks": int((~truth.control).sum()), "control_points": int(truth.control.sum()),
        "observations": len(visible),
        "sigma0_sq": sol.sigma0_sq, "redundancy": sol.redundancy, "chi2_pvalue": sol.chi2_pvalue,
        "iterations": sol.iterations,
        "orientation": [{"frame": j, "error_arcsec": dict(zip(("omega", "phi", "kappa"), ang_err[j].tolist())),
                         "sigma_arcsec": dict(zip(("omega", "phi", "kappa"), ang_sig[j].tolist())),
                         "stellar_prior_error_arcsec": dict(zip(("omega", "phi", "kappa"), prior_err[j].tolist())),
                         "stellar_prior_sigma_arcsec": dict(zip(("omega", "phi", "kappa"),
                                                                (np.sqrt(np.diag(angle_cov))[3 * j:3 * j + 3]
                                                                 / RAD_PER_ARCSEC).tolist()))}
                        for j in range(nf)],
        "camera": {"error_um": ((sol.x_global[ii] - [cam.principal_point_mm[0], cam.principal_point_mm[1],
                                                     cam.focal_length_mm]) * 1e3).tolist(),
                   "sigma_um": (sig_g[ii] * 1e3).tolist(), "parameters": ["x0", "y0", "f"]},
        "stellar": att.records,
        "points": point_recs,
        "crosses": timings.pop("crosses", []),
        "team": {"principal_point_error_um": ((pp_team - cam.principal_point_mm) * 1e3).tolist(),
                 "focal_error_um": float((f_team - cam.focal_length_mm) * 1e3),
                 "distortion": dist_team.tolist(), "distortion_true": list(cam.distortion.coefficients())[:4],
                 "sigma_systematic_um": sigma_systematic_um, "systematics_budget": budget,
                 "sigma_relative_arcsec": a.sigma_relative_arcsec, "interior": scene.mission.interior,
                 "in_flight_calibration": None if in_flight is None else
                 {k: v for k, v in in_flight.items() if k != "camera"}},
        "timings": {"truth_s": t_truth - t_start, "stellar_s": t_stellar - t_truth, "terrain_s": t_terrain - t_stellar,
                    "terrain_render_s": timings["render_s"], "solve_s": t_solve,
                    "total_s": time.perf_counter() - t_start},
    }
    return MissionRun(design, obs, sol, cols, record)


#: GOPSS 3.4.2's single-model groups: which of the adjustment's error sources each switches on
SINGLE_MODEL_SOURCES = MappingProxyType({
    "photogrammetric": ("image", "calibration"),  # the measured photo coordinates and the camera constants
    "orbital": ("orbit",),                          # the ephemeris
    "relative": ("attitude",),                      # the stellar cameras through their calibrated mounts
})


def single_model_analysis(run: MissionRun, draws: int = SINGLE_MODEL_DRAWS) -> dict:
    """GOPSS 3.4.2's single-model analysis of one flight: each error group of :data:`SINGLE_MODEL_SOURCES` switched
    on alone, at the covariances this flight measured from its pixels (the photo coordinates' own, the stellar
    attitude prior's, the ephemeris'), ``draws`` times through the combined adjustment; per group the rms
    landmark error along track, across and up (m, ft), and all groups together (the same draws summed, so the
    groups' squares add up to the whole as far as the adjustment is linear). The groups are propagated
    through the adjustment, not re-rendered: a source's pixels cannot be switched off alone."""
    from stellarframe.adjust.frame_adjustment import simulate_observations
    from .triangulate import landmark_errors_acu

    design, cov = run.design, run.observations.photo_cov_mm2
    lm = ~design.control
    seed = int(design.meta.get("seed", 0))
    exact = simulate_observations(design, np.random.default_rng(0), sources=(), photo_cov_mm2=cov)
    fields = ("photo_mm", "interior_prior", "station_prior", "angle_prior", "control_prior")
    errs: dict = {g: [] for g in (*SINGLE_MODEL_SOURCES, "all")}
    for d in range(draws):
        total = {f: np.array(getattr(exact, f), float) for f in fields}
        for k, (name, sources) in enumerate(SINGLE_MODEL_SOURCES.items()):
            obs = simulate_observations(design, stream(seed, "mission_single_model", k, d), sources=sources,
                                        photo_cov_mm2=cov)
            errs[name].append(landmark_errors_acu(design, build_and_solve(design, obs, covariance=False).points)[lm])
            for f in fields:
                total[f] += np.asarray(getattr(obs, f), float) - np.asarray(getattr(exact, f), float)
        obs = dataclasses.replace(exact, **total)
        errs["all"].append(landmark_errors_acu(design, build_and_solve(design, obs, covariance=False).points)[lm])
    out: dict = {"draws": draws, "groups": {}}
    for name, e in errs.items():
        rms = np.sqrt(np.mean(np.array(e) ** 2, axis=(0, 1)))
        sources = SINGLE_MODEL_SOURCES.get(name, tuple(x for v in SINGLE_MODEL_SOURCES.values() for x in v))
        out["groups"][name] = {"sources": list(sources), "rms_m": dict(zip(("along", "cross", "up"), rms.tolist())),
                               "rms_ft": dict(zip(("along", "cross", "up"), (rms / 0.3048).tolist()))}
    return out


def with_seed(scene: Scene, seed: int) -> Scene:
    """The scene with another seed (a trial)."""
    return dataclasses.replace(scene, scene=dataclasses.replace(scene.scene, seed=int(seed)))
