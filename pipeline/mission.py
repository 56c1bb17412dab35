"""``stellarframe mission``: the GOPSS system from pixels (docs/mission.md).

One trial (:func:`fly`) is three stages:

- :func:`acquire` (the world: the only stage that holds the truth) flies the mission of scenes/mission.py and
  reads it out: every stellar frame and the in-flight calibration frame rendered; every terrain frame read out
  in windows (render/terrain_windows.py) where the operator pointed at each landmark target (its place to the
  nearest pixel, moved by up to ``POINTING_PX``) and about the nominal scan places of the crosses of the reseau
  cells around it; and the team's knowledge drawn: an ephemeris (the true orbit plus one draw of
  ``adjustment.sigma_orbit_*``), a calibrated terrain camera (principal point and distance: the truth plus one
  draw of ``adjustment.sigma_principal_point_um`` / ``sigma_focal_um``; lens distortion: a simulated calibration
  of ``CALIBRATION_POINTS`` points at ``CALIBRATION_SIGMA_UM``, as ``stellarframe budget`` does), the nominal
  stellar mounts, the reseau calibration file, the targets' names and the frames each was transferred to, the
  control survey. These are the products (pipeline/mission_products.py), which can be written to disk.
- :func:`measure_and_adjust` (the team: the products only) solves every stellar frame from its pixels
  (identified from its a-priori attitude; pipeline/stellar.py ``measure_stellar``) and carries it to the
  terrain camera through its nominal mount (the two averaged with their covariances, the mounts' calibration
  error, common to every exposure, in the attitude prior's frame-to-frame covariance); with
  ``mission.interior = "in-flight"`` recovers the interior orientation from the calibration frame (GOPSS
  3.2.3); measures the targets and their cells' crosses, corrects film distortion by reseau interpolation, then
  lens distortion, aberration and refraction (measure/terrain_points.py); and runs the combined adjustment
  (adjust/frame_adjustment.py: orbit elements, camera constants, per-frame attitude, landmarks) on a design
  whose true fields are NaN.
- :func:`score` fills in the truth and computes every error.

tests/pipeline/test_mission.py runs the second stage in a fresh interpreter from the products on disk with
every source of the truth disabled, and gets the same solution. The local frame L of the adjustment is the
team's own: the system O of GOPSS eq. (3.8) at the middle exposure's *ephemeris* position.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import erfa
import numpy as np

from stellarframe.adjust.attitude import euler_jacobian
from stellarframe.adjust.data_snooping import snoop
from stellarframe.adjust.frame_adjustment import FrameDesign, Observations, build_and_solve
from stellarframe.adjust.shared_errors import SharedErrors
from stellarframe.adjust.orbit import OrbitArc, elements_covariance, elements_from_state, kepler_elements_at
from stellarframe.measure.terrain_points import (PlateCorrections, cell_corners, film_corrected_mm, ideal_photo_mm,
                                                 measure_cross, measure_target)
from stellarframe.render.stars import StarRender, render_star_field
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
from .mission_products import MissionProducts, StellarFrame, TerrainScans
from .stellar import measure_stellar, prior_attitude_scene, score_stellar, stellar_image, team_scene
from .drawn_parts import drawn_parts
from .single_model import single_model_analysis
from .triangulate import landmark_columns

__all__ = ["LocalDatum", "TeamAttitude", "MissionRun", "MissionMeasured", "fly", "acquire", "measure_and_adjust", "score",
           "team_geometry", "systematic_sigma_um", "in_flight_calibration",
           "pre_flight_distortion_sigma", "stellar_attitudes",
           "CALIBRATION_POINTS", "CALIBRATION_SIGMA_UM", "POINTING_PX"]

#: the pre-flight distortion calibration the team holds: points of known direction over the format, read
#: to this sigma (a collimator bank; GOPSS 3.2.3: "calibration data")
CALIBRATION_POINTS = 200
CALIBRATION_SIGMA_UM = 1.0
#: targets rendered and centroided against their truth for the mensuration term of the systematics budget
MENSURATION_TARGETS = 8
#: the operator points at a target to within this many pixels (uniform, per axis)
POINTING_PX = 1.5
#: window margins beyond the target's surround and the cross's arm, px
_MARGIN_PX = 4
#: the crosses of every reseau cell within this many pixels of a pointing are read out: the target is measured
#: within POINTING_PX (+ its rounding) of it, so its cell is among them even when it lies near a cell's edge
CELL_MARGIN_PX = POINTING_PX + 2.5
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
    measurements: tuple = ()  # pipeline/stellar.py StellarMeasurement per frame, exposure by exposure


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


def acquire(scene: Scene, catalog: Catalog) -> tuple[MissionProducts, MissionTruth, dict]:
    """The mission flown and read out (stage 1, the only one that holds the truth): every stellar frame and the
    in-flight calibration frame rendered, every terrain frame read out in windows, and the team's knowledge
    drawn (ephemeris, calibration, control survey). Returns the products (what the measuring stage receives,
    :class:`~.mission_products.MissionProducts`), the truth and the draws' true counterparts (for scoring)."""
    a = scene.adjustment
    if scene.measure.reseau_correction != "local":
        raise StellarframeInputError(f"{scene.source}: the mission's windowed read-out measures the four crosses of "
                                     "each target's cell: measure.reseau_correction must be \"local\"")
    truth = mission_truth(scene)
    nf = len(truth.exposures)
    mid = truth.exposures[nf // 2]
    # the ephemeris: the true elements at the middle exposure and one draw of their errors
    r, v = orbit_state(mid.terrain.platform)
    el_true = elements_from_state(r, v)
    el_cov = elements_covariance(el_true, a.sigma_orbit_position_m, a.sigma_orbit_velocity_m_s)
    el_team = stream(scene.scene.seed, "mission_ephemeris").multivariate_normal(el_true, el_cov)
    dts = np.array([e.dt_s - mid.dt_s for e in truth.exposures])
    geo = team_geometry(el_team, mid.terrain.scene.epoch_utc, dts)
    # the pre-flight calibration of the terrain camera
    cal_rng = stream(scene.scene.seed, "mission_calibration")
    cam = scene.camera
    pp_team = np.asarray(cam.principal_point_mm) + cal_rng.normal(0, a.sigma_principal_point_um * 1e-3, 2)
    f_team = cam.focal_length_mm + cal_rng.normal(0, a.sigma_focal_um * 1e-3)
    dist_team = simulated_distortion_calibration(scene, cal_rng, CALIBRATION_POINTS, CALIBRATION_SIGMA_UM)
    calibration = calibration_rendered = None
    if scene.mission.interior == "in-flight":
        calibration, calibration_rendered = _calibration_frame(truth, catalog, pp_team, f_team, dist_team, el_team)
    # the stellar frames, each with what the team knows of it: its a-priori attitude, its calibrated camera and
    # the orbit its ephemeris gives (for the aberration and parallax corrections), not the orbit flown
    stellar, stellar_rendered = [], []
    for e, dt in zip(truth.exposures, dts):
        frames, rendered = [], []
        for sc in e.stellar:
            rs = render_star_field(sc, catalog)
            frames.append(StellarFrame(stellar_image(rs, sc), with_team_orbit(team_scene(sc), el_team, dt)))
            rendered.append(rs)
        stellar.append(tuple(frames))
        stellar_rendered.append(rendered)
    # the terrain frames' windows, and the operator's point transfer (which frames show each target)
    win_rng = stream(scene.scene.seed, "mission_windows")
    scans, seen_by, reseaus, pointing = [], [], [], []
    for j, e in enumerate(truth.exposures):
        seen = [i for i in range(len(truth.landmark_ids)) if abs(int(truth.model_of_landmark[i]) - j) <= 1]
        height = float(np.linalg.norm(geo["stations"][j] - geo["sphere_centre"]) - geo["sphere_radius_m"]
                       - scene.terrain.mean_height_m)
        sc_j, pt_j = _scan_frame(e.frame, scene, seen, win_rng, height)
        scans.append(sc_j)
        pointing.append(pt_j)
        seen_by.append(seen)
        rs = e.frame.camera.reseau
        reseaus.append({"rows": rs.rows, "cols": rs.cols, "pitch_mm": rs.pitch_mm, "nominal_mm": rs.nominal_mm,
                        "calibrated_mm": rs.calibrated_mm})
    # the survey of the control targets (the truth plus its error, in the team's datum); the landmarks have none
    n_pts = len(truth.landmark_ids)
    survey = geo["datum"].local_from_ecef(truth.landmarks_ecef_m) + stream(scene.scene.seed, "mission_control").normal(
        0, a.sigma_control_m, (n_pts, 3))
    survey[~truth.control] = 0.0
    knowledge = {
        "elements": el_team, "elements_cov": el_cov, "mid_epoch_utc": mid.terrain.scene.epoch_utc, "dt_s": dts,
        "epochs_utc": [e.terrain.scene.epoch_utc for e in truth.exposures],
        "principal_point_mm": pp_team, "focal_mm": float(f_team), "distortion": np.asarray(dist_team, float),
        "mounts_nominal": np.array(truth.mounts_nominal), "reseau": reseaus, "landmark_ids": list(truth.landmark_ids),
        "seen_by": seen_by, "control": truth.control.copy(), "survey_ecef_m": geo["datum"].ecef_from_local(survey),
    }
    products = MissionProducts(scene, knowledge, tuple(stellar), calibration, tuple(scans))
    extras = {"elements_true": el_true, "stellar_rendered": stellar_rendered, "pointing": pointing,
              "calibration_rendered": calibration_rendered}
    return products, truth, extras


def team_geometry(el_team, mid_epoch_utc: str, dts) -> dict:
    """The frames the team's ephemeris defines: the datum L (GOPSS eq. 3.8's system at the middle exposure's
    *ephemeris* place), the arc, and per exposure the stations, Earth-fixed velocities (m/s) and systems O_j in
    L; the osculating sphere (centre in L, radius m)."""
    c2t = _c2t(mid_epoch_utc)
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
    return {"datum": datum, "arc": arc, "stations": S, "velocity_local_m_s": vel, "O": np.array(O),
            "sphere_centre": datum.local_from_ecef(centre_ecef), "sphere_radius_m": radius}


def _window_half(radius_px: float) -> int:
    return int(math.ceil(1.6 * radius_px)) + _MARGIN_PX


def _scan_geometry(scene: Scene, height_m: float) -> dict:
    """The read-out's sizes from the design and the ephemeris height (the team's knowledge): the targets' image
    radius, the cross windows' half size and search, the reseau line's half width (px)."""
    cam, film = scene.camera, scene.film
    pitch_mm = cam.pixel_pitch_um * 1e-3
    arm_px = film.reseau_arm_mm / pitch_mm
    search_px = int(math.ceil(CROSS_SEARCH_MM / pitch_mm))
    return {"pitch_mm": pitch_mm, "radius_px": 0.5 * scene.terrain.landmark_size_m / (height_m / cam.focal_length_mm
                                                                                      * pitch_mm),
            "arm_px": arm_px, "search_px": search_px,
            # a cross window holds the template (arm + 2 px) at every place of the search, with 2 px to spare
            "cross_half_px": int(math.ceil(arm_px)) + 4 + search_px,
            "half_line_px": 0.5 * film.reseau_line_um * 1e-3 / pitch_mm,
            "centre_px": ((cam.width_px - 1) / 2.0, (cam.height_px - 1) / 2.0)}


def _scan_frame(fr, scene: Scene, points: list, rng, height_m: float) -> tuple[TerrainScans, dict]:
    """The scanner operator's read-out of one frame: a window where the operator pointed at each target of
    ``points`` (its place to the nearest pixel, moved by up to :data:`POINTING_PX`: the truth places only
    these windows) and one about the nominal scan place of every cross of the reseau cells within
    :data:`CELL_MARGIN_PX` of that pointing (the cell the target will be measured in, and its neighbours when
    the target is near a cell's edge). Returns the scans and the pointings (for scoring)."""
    g = _scan_geometry(scene, height_m)
    pitch_mm, (cu, cv) = g["pitch_mm"], g["centre_px"]
    reseau = fr.camera.reseau
    u_t, v_t, _ = fr.camera.project(fr.landmarks.local_m[points])
    targets, crosses, pointing = {}, {}, {}
    spp = scene.mission.window_spp
    for k, i in enumerate(points):
        off = rng.uniform(-POINTING_PX, POINTING_PX, 2)
        up, vp = int(round(u_t[k] + off[0])), int(round(v_t[k] + off[1]))
        pointing[int(i)] = (up, vp)
        targets[int(i)] = render_window(fr, up, vp, _window_half(g["radius_px"]), int(i), spp=spp)
        m_px = CELL_MARGIN_PX
        cells = {int(m) for du in (-m_px, m_px) for dv in (-m_px, m_px)
                 for m in cell_corners((up + du - cu) * pitch_mm, -(vp + dv - cv) * pitch_mm, reseau.nominal_mm,
                                       reseau.pitch_mm)}
        for m in sorted(cells):
            key = (int(reseau.rows[m]), int(reseau.cols[m]))
            if key not in crosses:
                un = cu + reseau.nominal_mm[m, 0] / pitch_mm
                vn = cv - reseau.nominal_mm[m, 1] / pitch_mm
                crosses[key] = render_window(fr, int(round(un)), int(round(vn)), g["cross_half_px"], 10_000 + int(m),
                                             spp=scene.mission.reseau_window_spp)
    return TerrainScans(targets, crosses), pointing


def _measure_frame(scans: TerrainScans, reseau: dict, corr: PlateCorrections, scene: Scene, points: list,
                   sigma_sys_um: float) -> tuple[list, dict]:
    """Measure a frame's landmark targets ``points`` (indices) and their cells' crosses from its windows: per
    point (index, ideal x, y mm, covariance (2, 2) mm^2, record), and the cross fits by (row, col)."""
    g = _scan_geometry(scene, corr.height_m)
    pitch_mm, (cu, cv), rad_px = g["pitch_mm"], g["centre_px"], g["radius_px"]
    rows, cols, nominal = np.asarray(reseau["rows"]), np.asarray(reseau["cols"]), np.asarray(reseau["nominal_mm"])
    calibration = {(int(r), int(c)): (float(x), float(y), scene.film.reseau_calibration_um * 1e-3)
                   for r, c, (x, y) in zip(rows, cols, np.asarray(reseau["calibrated_mm"]))}
    crosses: dict = {}
    out = []
    for i in points:
        tm = measure_target(scans.targets[int(i)], rad_px)
        rec = {"index": int(i), "u_px": tm.u_px, "v_px": tm.v_px, "sigma_px": tm.sigma_px}
        if not tm.ok:
            rec["flag"] = "target not measured"
            out.append((i, math.nan, math.nan, None, rec, []))
            continue
        x_nom, y_nom = (tm.u_px - cu) * pitch_mm, -(tm.v_px - cv) * pitch_mm
        q = cell_corners(x_nom, y_nom, nominal, float(reseau["pitch_mm"]))
        fits = []
        for m in q:
            key = (int(rows[m]), int(cols[m]))
            if key not in scans.crosses:
                continue  # the target lies in a cell the read-out did not reach: that cross is missing
            if key not in crosses:
                un = cu + nominal[m, 0] / pitch_mm
                vn = cv - nominal[m, 1] / pitch_mm
                crosses[key] = measure_cross(scans.crosses[key], un, vn, g["arm_px"], g["half_line_px"],
                                             search_px=g["search_px"])
            fits.append((m, crosses[key]))
        if sum(c.ok for _, c in fits) < 3:
            rec["flag"] = "fewer than 3 reseau crosses measured in the cell"
            out.append((i, math.nan, math.nan, None, rec, []))
            continue
        qm = np.array([m for m, _ in fits])
        c = film_corrected_mm(tm, [f for _, f in fits], rows[qm], cols[qm], calibration)
        # the errors this point shares with others (adjust/shared_errors.py): each used cross's calibration
        # (the one reseau of every exposure) and its measurement (this exposure's), at the point's cell weights
        used = [(m, f) for m, f in fits if f.ok]
        w = cell_weights(x_nom, y_nom, nominal[[m for m, _ in used]])
        shared = []
        for (m, f), wm in zip(used, w):
            key = (int(rows[m]), int(cols[m]))
            shared.append((("reseau", *key), float(wm), scene.film.reseau_calibration_um * 1e-3))
            shared.append((("cross", *key), float(wm), math.hypot(f.sigma_u_px, f.sigma_v_px) / math.sqrt(2) * pitch_mm))
        x, y = ideal_photo_mm(c.x_mm, c.y_mm, corr)
        s2 = sigma_sys_um**2 * 1e-6
        cov = np.diag([c.sigma_x_mm[0] ** 2 + s2, c.sigma_y_mm[0] ** 2 + s2])
        rec.update({"x_mm": float(x[0]), "y_mm": float(y[0]), "sigma_film_um": [float(c.sigma_x_mm[0] * 1e3),
                                                                              float(c.sigma_y_mm[0] * 1e3)],
                    "crosses": len(fits), "film_correction": c.method})
        out.append((i, float(x[0]), float(y[0]), cov, rec, shared))
    return out, crosses


def cell_weights(x_mm: float, y_mm: float, corners_mm: np.ndarray) -> np.ndarray:
    """The interpolation weights (q,) of plate point (x, y) mm in its reseau cell's ``corners_mm`` (q, 2), as the
    film correction uses them (measure/film_correction.py): bilinear in four corners, barycentric (the affine)
    in three; they sum to one."""
    P = np.asarray(corners_mm, float)
    if len(P) == 4:
        lo, hi = P.min(axis=0), P.max(axis=0)
        a, b = (np.array([x_mm, y_mm]) - lo) / np.maximum(hi - lo, 1e-12)
        return np.array([(a if px > lo[0] + 1e-9 else 1 - a) * (b if py > lo[1] + 1e-9 else 1 - b) for px, py in P])
    A = np.vstack([P.T, np.ones(len(P))])
    return np.linalg.lstsq(A, np.array([x_mm, y_mm, 1.0]), rcond=None)[0]


def _shared_errors(shared_by: list) -> SharedErrors:
    """The observations' shared error sources (adjust/shared_errors.py) from each one's [(key, weight, sigma)]."""
    index: dict = {}
    sigma: list = []
    loads = []
    for sh in shared_by:
        row = []
        for key, w, sg in sh:
            if key not in index:
                index[key] = len(sigma)
                sigma.append(sg)
            row.append((index[key], w))
        loads.append(tuple(row))
    names = tuple(f"{k[0]} r{k[1]:02d}c{k[2]:02d}" + (f" frame {k[3]}" if len(k) > 3 else "") for k in index)
    return SharedErrors(names, np.array(sigma, float), tuple(loads))


def stellar_attitudes(frames, mounts_nominal, catalog: Catalog, sigma_mount_rad: float) -> TeamAttitude:
    """Solve every stellar frame from its pixels (pipeline/stellar.py ``measure_stellar``: identification from
    the frame's a-priori attitude, the team's calibrated camera) and carry each to the terrain camera through
    its nominal mount N_s; average the cameras of an exposure with weights (C_s + C_mount)^-1 (rotations in
    camera axes). ``frames``: per exposure, its :class:`~.mission_products.StellarFrame` per camera.

    The estimate of camera s errs by N_s^T (t_s + m_s): its stellar error t_s (covariance C_s: the solution's
    a-priori covariance, independent per frame) and its mount's calibration error m_s (sigma_mount per axis,
    the same at every exposure). The mean is sum_s A_sj (.) with A_sj = (sum W)^-1 W_sj, so its covariance
    between exposures j and k is sum_s A_sj C_mount A_sk^T, plus sum_s A_sj C_sj A_sj^T when j = k."""
    nf = len(frames)
    ns = len(mounts_nominal)
    Cm = np.eye(3) * sigma_mount_rad**2
    R_out, A, C_st, recs, meas = [], [], [], [], []
    for j, fe in enumerate(frames):
        ests, covs = [], []
        for s, (frame, N) in enumerate(zip(fe, mounts_nominal)):
            m = measure_stellar(frame.image, frame.team, catalog)
            sol = m.solution
            Jinv = np.linalg.inv(euler_jacobian(sol.R_cam_from_icrs))
            C = Jinv @ sol.cov_euler_apriori_rad2 @ Jinv.T
            ests.append(N.T @ sol.R_cam_from_icrs)
            covs.append(N.T @ C @ N)
            rec = m.record
            recs.append({"exposure": j, "camera": s + 1, "n_stars": rec["n_stars"],
                         "sigma_arcsec": rec["sigma_apriori_arcsec"], "chi2_pvalue": rec["chi2_pvalue"],
                         "identified": rec["identification"]["identified"]})
            meas.append(m)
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
    return TeamAttitude(np.array(R_out), 0.5 * (cov + cov.T), recs, tuple(meas))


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


def _calibration_frame(truth: MissionTruth, catalog: Catalog, pp_mm, f_mm: float, distortion, el_team
                       ) -> tuple[StellarFrame, StarRender]:
    """The in-flight calibration frame (scenes/mission.py ``calibration_star_scene``) rendered, with the team's
    pre-flight camera (``pp_mm``, ``f_mm``, ``distortion``) and the pre-flight sigmas as its knowledge: the
    frame's scene with its interior moved to the team's values (adjust/interior_calibration.py
    ``with_interior``), its calibration "given" (the team's own)."""
    from stellarframe.adjust.interior_calibration import with_interior
    from stellarframe.scenes.mission import calibration_star_scene

    sc = calibration_star_scene(truth)
    rendered = render_star_field(sc, catalog)
    c = sc.camera
    delta = [(f_mm - c.focal_length_mm) * 1e3, (pp_mm[0] - c.principal_point_mm[0]) * 1e3,
             (pp_mm[1] - c.principal_point_mm[1]) * 1e3, distortion[0] - c.distortion.k1,
             distortion[1] - c.distortion.k2, 0.0, 0.0]
    sig_k = pre_flight_distortion_sigma(truth.scene)
    pre = with_interior(dataclasses.replace(sc, calibration=dataclasses.replace(
        sc.calibration, sigma_k1=sig_k[0], sigma_k2=sig_k[1], values="given")), delta)
    # the team's knowledge of the frame: its a-priori attitude, the pre-flight camera as given (no draw) and the
    # ephemeris' orbit at the middle exposure (the elements' epoch)
    return StellarFrame(stellar_image(rendered, sc), with_team_orbit(prior_attitude_scene(pre), el_team, 0.0)), rendered


def in_flight_calibration(frame: StellarFrame, catalog: Catalog) -> dict:
    """The terrain camera's interior orientation recovered in flight (GOPSS 3.2.3) from its star frame: the
    stars measured and identified from the frame's pixels, then f, x0, y0, k1, k2 adjusted from the team's
    pre-flight values with the pre-flight sigmas (adjust/interior_calibration.py ``calibrate_in_flight``).
    Returns the recovered camera, the covariance (5, 5) (um, um, um (y0 up), 1, 1), the sigmas, the rms per
    axis over the format of the photo displacement the k1, k2 covariance leaves (um), the stars used and the
    fit's chi-square p-value."""
    from stellarframe.adjust.interior_calibration import calibrate_in_flight
    from stellarframe.scenes.forward import ForwardModel

    pre = frame.team
    m = measure_stellar(frame.image, pre, catalog)
    use = m.used
    hips = [int(str(i).split()[1]) for i in np.asarray(m.table.id)[use]]
    stars = catalog.by_hip(hips, ForwardModel(pre).epoch)
    cal = calibrate_in_flight(pre, m.centroids.u_px[use], m.centroids.v_px[use], m.centroids.cov_px2[use], stars,
                              R0=m.solution.R_cam_from_icrs)
    c = pre.camera
    # the photo displacement of dk1, dk2 over the format: f x_n (dk1 r^2 + dk2 r^4), rms per axis
    W = c.width_px * c.pixel_pitch_um * 1e-3 / 2
    H = c.height_px * c.pixel_pitch_um * 1e-3 / 2
    x, y = (g.ravel() / c.focal_length_mm for g in np.meshgrid(np.linspace(-W, W, 21), np.linspace(-H, H, 11)))
    r2 = x * x + y * y
    G = np.concatenate([np.c_[x * r2, x * r2 * r2], np.c_[y * r2, y * r2 * r2]]) * c.focal_length_mm * 1e3
    rms = float(np.sqrt(np.mean(np.einsum("ij,jk,ik->i", G, cal.covariance[3:5, 3:5], G))))
    return {"camera": cal.scene.camera, "covariance": cal.covariance.tolist(), "distortion_rms_um": rms,
            "n_stars": int(use.size), "chi2_pvalue": float(cal.solution.chi2_pvalue),
            "sigma": np.sqrt(np.diag(cal.covariance)).tolist()}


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


@dataclass(frozen=True, eq=False)
class MissionMeasured:
    """The measuring and adjusting stage's results (no truth): the design (its truth fields NaN), the
    observations, the solution, the team's attitude, the points' and crosses' records, the in-flight calibration
    and the booked systematic sigma, with the stage's timings."""

    design: FrameDesign
    observations: Observations
    solution: object
    attitude: TeamAttitude
    points: list
    crosses: dict
    in_flight: dict | None
    sigma_systematic_um: float
    timings: dict
    snooping: dict  # the data snooping's record (adjust/data_snooping.py ``Snooped.record``)


def measure_and_adjust(products: MissionProducts, catalog: Catalog, sigma_systematic_um: float) -> MissionMeasured:
    """Stage 2 (knowing only what the team knows: ``products``): the stellar frames solved and carried to the
    terrain camera, the in-flight calibration (when flown), every target and its cell's crosses measured in the
    windows and corrected, and the combined adjustment (module docstring, steps 2-4)."""
    t0 = time.perf_counter()
    scene, k = products.scene, products.knowledge
    a, cam, eff = scene.adjustment, scene.camera, scene.effects
    dts = np.asarray(k["dt_s"], float)
    nf = dts.size
    geo = team_geometry(np.asarray(k["elements"], float), k["mid_epoch_utc"], dts)
    datum, O = geo["datum"], geo["O"]
    pp_team, f_team = np.asarray(k["principal_point_mm"], float), float(k["focal_mm"])
    dist_team = np.asarray(k["distortion"], float)
    interior_cov, in_flight = None, None
    if products.calibration is not None:
        in_flight = in_flight_calibration(products.calibration, catalog)
        r = in_flight["camera"]
        pp_team, f_team = np.array(r.principal_point_mm), r.focal_length_mm
        dist_team = np.array([r.distortion.k1, r.distortion.k2, r.distortion.p1, r.distortion.p2])
        # (f, x0, y0) um^2 -> (x0, y0, f) mm^2
        C = np.asarray(in_flight["covariance"])[np.ix_([1, 2, 0], [1, 2, 0])] * 1e-6
        interior_cov = 0.5 * (C + C.T)
        sigma_systematic_um = math.hypot(sigma_systematic_um, in_flight["distortion_rms_um"])
    t_cal = time.perf_counter()
    att = stellar_attitudes(products.stellar, np.asarray(k["mounts_nominal"], float), catalog,
                            a.sigma_relative_arcsec * RAD_PER_ARCSEC)
    t_stellar = time.perf_counter()
    ang_team, J = np.zeros((nf, 3)), np.zeros((3 * nf, 3 * nf))
    R_team_L = []
    for j in range(nf):
        to_L = _c2t(k["epochs_utc"][j]).T @ datum.R_local_from_ecef.T  # L axes -> GCRS axes
        Rt = att.R_cam_from_gcrs[j] @ to_L
        R_team_L.append(Rt)
        ang_team[j] = _angles(Rt, O[j])
        J[3 * j:3 * j + 3, 3 * j:3 * j + 3] = _angles_jacobian(Rt, O[j])
    angle_cov = J @ att.cov_rotvec_rad2 @ J.T
    visible, photo, cov, point_recs, crosses, shared_by = [], [], [], [], {}, []
    for j in range(nf):
        S = geo["stations"][j]
        up = (S - geo["sphere_centre"]) / np.linalg.norm(S - geo["sphere_centre"])
        corr = PlateCorrections(
            f_mm=float(f_team), pp_mm=(float(pp_team[0]), float(pp_team[1])), distortion=tuple(dist_team),
            R_cam_from_local=R_team_L[j], up_local=up,
            height_m=float(np.linalg.norm(S - geo["sphere_centre"]) - geo["sphere_radius_m"] - scene.terrain.mean_height_m),
            earth_radius_m=geo["sphere_radius_m"] + scene.terrain.mean_height_m,
            v_cam_m_s=R_team_L[j] @ geo["velocity_local_m_s"][j], distortion_on=eff.distortion,
            aberration_on=eff.aberration, refraction_on=eff.refraction)
        pts, cr = _measure_frame(products.scans[j], k["reseau"][j], corr, scene, k["seen_by"][j], sigma_systematic_um)
        crosses[j] = cr
        for i, x, y, c, rec, sh in pts:
            point_recs.append({"frame": j, **rec})
            if c is None:
                continue
            visible.append((j, int(i)))
            photo.append((x, y))
            cov.append(c)
            # a cross's measurement is this exposure's; the reseau's calibration is every exposure's
            shared_by.append([((kind, r, c_) if kind == "reseau" else (kind, r, c_, j), wm, sg)
                              for (kind, r, c_), wm, sg in sh])
    t_terrain = time.perf_counter()
    ids = list(k["landmark_ids"])
    n_pts = len(ids)
    seen_by = np.bincount([v[1] for v in visible], minlength=n_pts)
    if np.any(seen_by < 2):
        bad = [ids[i] for i in np.nonzero(seen_by < 2)[0]]
        raise StellarframeInputError(f"{scene.source}: landmarks measured on fewer than two frames: {', '.join(bad)}")
    nan = math.nan
    design = FrameDesign(
        f_mm=nan, pp_mm=(nan, nan), O_frames=O, angles_true=np.full((nf, 3), nan), dt_s=dts,
        stations_true=np.full((nf, 3), nan), points_true=np.full((n_pts, 3), nan), point_ids=ids,
        control=np.asarray(k["control"], bool).copy(), visible=visible,
        sigma_image_mm=float(np.sqrt(np.mean([np.trace(c) / 2 for c in cov]))), sigma_pp_mm=a.sigma_principal_point_um * 1e-3,
        sigma_f_mm=a.sigma_focal_um * 1e-3, sigma_control_m=a.sigma_control_m, angle_cov=angle_cov, orbit=geo["arc"],
        elements_true=np.full(6, nan), elements_cov=np.asarray(k["elements_cov"], float),
        sphere_centre=geo["sphere_centre"], sphere_radius_m=geo["sphere_radius_m"],
        nadir_height_m=np.full(nf, scene.terrain.mean_height_m), interior_cov_mm2=interior_cov,
        format_mm=(cam.width_px * cam.pixel_pitch_um * 1e-3, cam.height_px * cam.pixel_pitch_um * 1e-3),
        meta={"seed": scene.scene.seed, "geometry": datum,
              "height_m": float(np.linalg.norm(geo["stations"][nf // 2] - geo["sphere_centre"]) - geo["sphere_radius_m"]),
              "base_m": float(np.linalg.norm(geo["stations"][-1] - geo["stations"][0]) / max(nf - 1, 1)),
              "heading_local": geo["velocity_local_m_s"][nf // 2] / np.linalg.norm(geo["velocity_local_m_s"][nf // 2]),
              "first_station": geo["stations"][0]})
    survey = datum.local_from_ecef(np.asarray(k["survey_ecef_m"], float))
    survey[~design.control] = 0.0
    obs = Observations(np.array(photo), np.array([pp_team[0], pp_team[1], f_team]), np.asarray(k["elements"], float),
                       ang_team, survey, photo_cov_mm2=np.array(cov), shared=_shared_errors(shared_by))
    t1 = time.perf_counter()
    # Baarda's data snooping on the measured photo coordinates, the shared reseau errors in the residuals'
    # covariance (adjust/data_snooping.py): a misread target is removed and the adjustment solved again
    snooped = snoop(design, obs, solution=build_and_solve(design, obs))
    design, obs, sol = snooped.design, snooped.observations, snooped.solution
    for r in snooped.rejected:
        for p in point_recs:
            if p["frame"] == r.frame and ids[p["index"]] == r.point_id and "x_mm" in p:
                p["rejected"] = f"data snooping: |w| {r.w:.2f} in {r.axis} > {snooped.tests.critical:.2f}"
    timings = {"in_flight_calibration_s": t_cal - t0, "stellar_s": t_stellar - t_cal, "terrain_s": t_terrain - t_stellar,
               "solve_s": time.perf_counter() - t1}
    return MissionMeasured(design, obs, sol, att, point_recs, crosses, in_flight, sigma_systematic_um, timings,
                           snooped.record())


def score(measured: MissionMeasured, products: MissionProducts, truth: MissionTruth, extras: dict,
          budget: dict | None = None) -> MissionRun:
    """Stage 3, scoring only: the design's truth filled in (:class:`MissionRun`'s), the landmark columns with
    their errors, and the trial's record (errors of the orientation, the camera constants, the stellar
    solutions, every target and cross, the in-flight calibration)."""
    scene, k = products.scene, products.knowledge
    cam = scene.camera
    nf = len(truth.exposures)
    datum, O = measured.design.meta["geometry"], measured.design.O_frames
    ang_true = np.zeros((nf, 3))
    for j, e in enumerate(truth.exposures):
        to_L = _c2t(k["epochs_utc"][j]).T @ datum.R_local_from_ecef.T
        ang_true[j] = _angles(e.R_terrain_from_gcrs @ to_L, O[j])
    S_true = np.array([datum.local_from_ecef(e.frame.camera.geom.ecef_from_local(e.frame.camera.geom.camera_local_m))
                       for e in truth.exposures])
    design = dataclasses.replace(measured.design, f_mm=cam.focal_length_mm, pp_mm=tuple(cam.principal_point_mm),
                                 angles_true=ang_true, stations_true=S_true,
                                 points_true=datum.local_from_ecef(truth.landmarks_ecef_m),
                                 elements_true=np.asarray(extras["elements_true"], float))
    sol, obs, att = measured.solution, measured.observations, measured.attitude
    cols = landmark_columns(design, sol)
    # where each point lies along the track, from the first station (the strip's plot)
    cols["along_track_km"] = (sol.points - design.meta["first_station"]) @ design.meta["heading_local"] / 1e3
    # GOPSS 3.4.2's single-model analysis from this flight's pixels (pipeline/single_model.py): each group's
    # predicted share and its own error with the other groups exact
    single, per_group = single_model_analysis(design, obs, sol)
    for g, v in per_group.items():
        for c, axis in enumerate(("along", "cross", "up")):
            cols[f"{g}_error_{axis}_m"] = v["error"].points_acu_m[:, c]
            cols[f"{g}_sigma_{axis}_m"] = v["sigma"].points_acu_m[:, c]
    # the parts of the photogrammetric share that the simulation draws as booked (pipeline/drawn_parts.py): the
    # reseau's calibration (one glass) and the camera constants' prior, which a campaign takes out of the share
    glass = truth.exposures[0].frame.camera.reseau
    parts = drawn_parts(design, obs, sol, {(int(r), int(c)): glass.calibrated_mm[q] - glass.true_mm[q]
                                           for q, (r, c) in enumerate(zip(glass.rows, glass.cols))})
    for name, (err, sig) in parts.items():
        for c, axis in enumerate(("along", "cross", "up")):
            cols[f"drawn_{name}_error_{axis}_m"] = err.points_acu_m[:, c]
            cols[f"drawn_{name}_sigma_{axis}_m"] = sig.points_acu_m[:, c]
    ii, st, an = design.layout()
    sig_g = np.sqrt(np.diag(sol.cov_global))
    ang_err = (sol.x_global[an].reshape(-1, 3) - ang_true) / RAD_PER_ARCSEC
    ang_sig = sig_g[an].reshape(-1, 3) / RAD_PER_ARCSEC
    prior_err = (np.asarray(obs.angle_prior) - ang_true) / RAD_PER_ARCSEC
    stellar = []
    for rec, m, (j, s) in zip(att.records, att.measurements, [(j, s) for j in range(nf)
                                                               for s in range(len(truth.mounts_nominal))]):
        scored = score_stellar(m, extras["stellar_rendered"][j][s], truth.exposures[j].stellar[s])
        stellar.append({**rec, "error_arcsec": scored["truth"]["error_arcsec"]})
    points = []
    for p in measured.points:
        j, i = p["frame"], p["index"]
        fr = truth.exposures[j].frame
        u_t, v_t, _ = fr.camera.project(fr.landmarks.local_m[[i]])
        points.append({**p, "id": truth.landmark_ids[i], "error_u_px": p["u_px"] - float(u_t[0]),
                       "error_v_px": p["v_px"] - float(v_t[0])})
    crosses = []
    for j, cr in measured.crosses.items():
        reseau = truth.exposures[j].frame.camera.reseau
        fr = truth.exposures[j].frame
        lut = {(int(r), int(c)): q for q, (r, c) in enumerate(zip(reseau.rows, reseau.cols))}
        for key, cf in cr.items():
            q = lut[key]
            ut, vt = fr.camera.pixel_from_plate(reseau.true_mm[q:q + 1, 0], reseau.true_mm[q:q + 1, 1])
            crosses.append({"frame": j, "row": key[0], "col": key[1], "ok": cf.ok, "sigma_px": [cf.sigma_u_px, cf.sigma_v_px],
                            "error_px": [float(cf.u_px - ut[0]), float(cf.v_px - vt[0])]})
    in_flight = None
    if measured.in_flight is not None:
        c = extras["calibration_rendered"].forward.scene.camera  # the calibration frame's true camera
        r = measured.in_flight["camera"]
        err = np.array([(r.focal_length_mm - c.focal_length_mm) * 1e3,
                        (r.principal_point_mm[0] - c.principal_point_mm[0]) * 1e3,
                        (r.principal_point_mm[1] - c.principal_point_mm[1]) * 1e3,
                        r.distortion.k1 - c.distortion.k1, r.distortion.k2 - c.distortion.k2])
        in_flight = {key: v for key, v in measured.in_flight.items() if key != "camera"}
        in_flight["truth"] = {"error": err.tolist(), "normalised_error": (err / np.asarray(in_flight["sigma"])).tolist()}
    pp_k, f_k = np.asarray(k["principal_point_mm"], float), float(k["focal_mm"])
    record = {
        "knowledge": "instrument team",
        "case": scene.adjustment.case, "frames": nf, "landmarks": int((~truth.control).sum()),
        "control_points": int(truth.control.sum()), "observations": len(design.visible),
        "sigma0_sq": sol.sigma0_sq, "redundancy": sol.redundancy, "chi2_pvalue": sol.chi2_pvalue,
        "iterations": sol.iterations, "sigma_image_um": float(design.sigma_image_mm * 1e3),
        "data_snooping": measured.snooping,
        "orientation": [{"frame": j, "error_arcsec": dict(zip(("omega", "phi", "kappa"), ang_err[j].tolist())),
                         "sigma_arcsec": dict(zip(("omega", "phi", "kappa"), ang_sig[j].tolist())),
                         "stellar_prior_error_arcsec": dict(zip(("omega", "phi", "kappa"), prior_err[j].tolist())),
                         "stellar_prior_sigma_arcsec": dict(zip(("omega", "phi", "kappa"),
                                                                (np.sqrt(np.diag(design.angle_cov))[3 * j:3 * j + 3]
                                                                 / RAD_PER_ARCSEC).tolist())),
                         # each group's share of this frame's orientation (pipeline/single_model.py)
                         "single_model": {g: {q: dict(zip(("omega", "phi", "kappa"),
                                                          (v[q].angles_rad[j] / RAD_PER_ARCSEC).tolist()))
                                              for q in ("error", "sigma")} for g, v in per_group.items()},
                         # the share's drawn parts (pipeline/drawn_parts.py)
                         "drawn_parts": {name: {q: dict(zip(("omega", "phi", "kappa"),
                                                            (v.angles_rad[j] / RAD_PER_ARCSEC).tolist()))
                                                for q, v in zip(("error", "sigma"), pv)} for name, pv in parts.items()}}
                        for j in range(nf)],
        "camera": {"error_um": ((sol.x_global[ii] - [cam.principal_point_mm[0], cam.principal_point_mm[1],
                                                     cam.focal_length_mm]) * 1e3).tolist(),
                   "sigma_um": (sig_g[ii] * 1e3).tolist(), "parameters": ["x0", "y0", "f"]},
        "stellar": stellar,
        "points": points,
        "crosses": crosses,
        "team": {"principal_point_error_um": ((pp_k - cam.principal_point_mm) * 1e3).tolist(),
                 "focal_error_um": float((f_k - cam.focal_length_mm) * 1e3),
                 "distortion": np.asarray(k["distortion"], float).tolist(),
                 "distortion_true": list(cam.distortion.coefficients())[:4],
                 "sigma_systematic_um": measured.sigma_systematic_um, "systematics_budget": budget,
                 "sigma_relative_arcsec": scene.adjustment.sigma_relative_arcsec, "interior": scene.mission.interior,
                 "in_flight_calibration": in_flight},
        "single_model": single,
        "draws": normalised_draws(design, obs, truth, k, extras["elements_true"], scene),
    }
    return MissionRun(design, obs, sol, cols, record)


def normalised_draws(design: FrameDesign, obs, truth: MissionTruth, knowledge: dict, elements_true,
                     scene: Scene) -> dict[str, list[float]]:
    """Scoring only: this flight's draws of the low-dimensional error sources, each whitened by the covariance
    the adjustment books for it, so that each component is N(0, 1) when the simulation draws what it states.

    ``mounts`` (3 per stellar camera): the mounts' calibration errors ``m_s`` (the mount flown is
    ``exp([m_s]x) N_s``) over ``adjustment.sigma_relative_arcsec``; ``orbit`` (6): the ephemeris' element errors
    whitened by their covariance (Cholesky); ``camera`` (3): the interior prior's (x0, y0, f) errors whitened by
    its covariance; ``control`` (3 per control point): the survey's errors over ``adjustment.sigma_control_m``.
    A campaign reports these draws' own sigma ratios beside the shares, as context, never as a failure
    (pipeline/mission_campaign.py): a group's share that fails while its draws fail alike was unlucky in its
    draws, not wrong in its propagation. The photo coordinates'
    errors (the reseau calibration, the grain) are many per trial and are not summarised here."""
    a = scene.adjustment
    sig_m = a.sigma_relative_arcsec * RAD_PER_ARCSEC
    mounts = [(_rotvec(np.asarray(t) @ np.asarray(n).T) / sig_m).tolist()
              for t, n in zip(truth.mounts_true, truth.mounts_nominal)]
    d_el = np.asarray(knowledge["elements"], float) - np.asarray(elements_true, float)
    orbit = np.linalg.solve(np.linalg.cholesky(np.asarray(knowledge["elements_cov"], float)), d_el)
    cam = scene.camera
    d_ip = np.asarray(obs.interior_prior, float) - [cam.principal_point_mm[0], cam.principal_point_mm[1],
                                                    cam.focal_length_mm]
    C_ip = (design.interior_cov_mm2 if design.interior_cov_mm2 is not None
            else np.diag(np.array([a.sigma_principal_point_um, a.sigma_principal_point_um, a.sigma_focal_um]) ** 2 * 1e-6))
    camera = np.linalg.solve(np.linalg.cholesky(np.asarray(C_ip, float)), d_ip)
    ctrl = np.asarray(design.control, bool)
    control = (np.asarray(obs.control_prior, float)[ctrl] - np.asarray(design.points_true, float)[ctrl]) / a.sigma_control_m
    return {"mounts": [v for m in mounts for v in m], "orbit": orbit.tolist(), "camera": camera.tolist(),
            "control": control.ravel().tolist()}


def fly(scene: Scene, *, catalog: Catalog | None = None, sigma_systematic_um: float | None = None) -> MissionRun:
    """One mission trial from pixels (the module docstring): :func:`acquire`, :func:`measure_and_adjust` (which
    receives the products only) and :func:`score`; the scene's seed draws every random part.
    ``sigma_systematic_um``: the booked residual systematics (:func:`systematic_sigma_um` of the scene when
    None; a campaign computes it once)."""
    budget = None
    if sigma_systematic_um is None:
        sigma_systematic_um, budget = systematic_sigma_um(scene)
    t0 = time.perf_counter()
    catalog = catalog or load_hipparcos()
    products, truth, extras = acquire(scene, catalog)
    t1 = time.perf_counter()
    measured = measure_and_adjust(products, catalog, sigma_systematic_um)
    t2 = time.perf_counter()
    run = score(measured, products, truth, extras, budget)
    run.record["timings"] = {"acquire_s": t1 - t0, **measured.timings, "measure_and_adjust_s": t2 - t1,
                             "total_s": time.perf_counter() - t0}
    return run


def with_team_orbit(scene: Scene, el_team, dt_s: float) -> Scene:
    """The scene with its ``[platform]`` the orbit the team's ephemeris gives (``el_team``: adjust/orbit.py's
    (a, ex, ey, i, raan, u0) at the middle exposure) ``dt_s`` s from its epoch, on its Keplerian arc: what a stellar
    frame's aberration and parallax corrections know of the camera's motion (scenes/forward.py
    ``observer_state``), where the rendered frame used the orbit flown."""
    a_m, e, i, raan, argp, nu = kepler_elements_at(el_team, dt_s)
    plat = dataclasses.replace(scene.platform, kind="orbit", altitude_km=None, a_km=a_m * 1e-3, e=e,
                               i_deg=math.degrees(i), raan_deg=math.degrees(raan), argp_deg=math.degrees(argp),
                               true_anomaly_deg=math.degrees(nu), velocity_km_s=None)
    return dataclasses.replace(scene, platform=plat)


def with_seed(scene: Scene, seed: int) -> Scene:
    """The scene with another seed (a trial)."""
    return dataclasses.replace(scene, scene=dataclasses.replace(scene.scene, seed=int(seed)))
