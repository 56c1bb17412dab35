"""The GOPSS system flown (docs/mission.md): a terrain camera on one orbit arc, exposed ``frames`` times
at the forward overlap of ``[adjustment]``, two stellar cameras fixed to it, and landmarks on the ground
that overlapping frames see.

This is the truth of a mission, for the renderers and for scoring:

- each exposure is the terrain scene at its own epoch (``epoch + dt_j``) and place on the orbit (the
  true anomaly propagated by two-body motion over ``dt_j``, GOPSS eqs. 3.1-3.2), with the scene's
  (omega, phi, kappa) about that exposure's own local system O_j (eq. 3.8);
- each stellar camera's attitude is the terrain camera's turned by its true relative orientation: the
  nominal mount of ``[mission]`` (the calibrated value the team holds) moved by one draw of
  ``adjustment.sigma_relative_arcsec`` per axis (the calibration's error, the same at every exposure);
  its scene is ``mission.stellar_scene`` at the exposure's epoch on the same orbit, so its stars carry the
  orbital and annual aberration of that instant;
- the landmarks are targets on the DEM in each model's triple overlap (``adjustment.landmarks`` per
  model), clear of every reseau cross in every frame that sees them (an operator would not point at a
  target under a cross).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from dataclasses import dataclass
from pathlib import Path

import erfa
import numpy as np

from .earth import GM_EARTH_M3_S2, geodetic_from_ecef
from .frame_geometry import frame_geometry
from .errors import SceneError
from .loader import load_scene
from .model import Scene
from .platform import orbit_elements
from .rotations import attitude_from_R_cam_from_icrs, rotvec_matrix
from .streams import stream, stream_seed
from .terrain_frame import TerrainFrame, frame_footprint_deg, ground_of_plate, landmarks_at, terrain_frame
from .timescales import parse_epoch_utc
from .units import RAD_PER_ARCSEC

__all__ = ["Exposure", "MissionTruth", "mission_truth", "frames_of", "exposure_times_s", "stellar_mount",
           "R_cam_from_gcrs", "calibration_star_scene"]

#: a landmark's black surround keeps this far (px) beyond a cross's arm from every reseau cross, in every frame
CROSS_CLEARANCE_PX = 2.0
#: landmark draws tried per landmark before the scene is refused
_MAX_DRAWS = 200


def frames_of(scene: Scene) -> int:
    """The number of frames of the scene's adjustment case (GOPSS 3.4: 1 / 3 / 9 by default)."""
    a = scene.adjustment
    n = a.frames if a.frames is not None else {"resection": 1, "three-photo": 3, "strip": 9}[a.case]
    if a.case == "three-photo" and n != 3:
        raise SceneError("the three-photo model has 3 frames", file=scene.source, table="adjustment", key="frames")
    if a.case == "strip" and n < 3:
        raise SceneError("a strip needs at least 3 frames", file=scene.source, table="adjustment", key="frames")
    return n


def exposure_times_s(scene: Scene, geom) -> np.ndarray:
    """Exposure times (nf,) s from the scene epoch, the middle frame at 0: one air base apart, the base
    being ``W / f * height * (1 - overlap)`` with the ground speed scaled down to the surface."""
    nf = frames_of(scene)
    cam = scene.camera
    W = cam.width_px * cam.pixel_pitch_um * 1e-3
    height = float(np.linalg.norm(geom.camera_local_m - geom.sphere_centre_local_m)) - geom.r_surface_m
    v_ground = float(np.linalg.norm(geom.velocity_local_m_s)) * geom.r_surface_m / (geom.r_surface_m + height)
    base_m = W / cam.focal_length_mm * height * (1 - scene.adjustment.overlap)
    return (np.arange(nf) - (nf - 1) / 2) * base_m / v_ground


def R_cam_from_gcrs(geom, epoch_utc: str) -> np.ndarray:
    """A terrain frame's camera attitude against the GCRS (= ICRS) axes: R_cam_from_local O_j C2T."""
    ep = parse_epoch_utc(epoch_utc)
    c2t = erfa.c2t06a(ep.tt1, ep.tt2, ep.utc1, ep.utc2, 0.0, 0.0)
    return geom.R_cam_from_local @ geom.R_local_from_ecef @ c2t


def stellar_mount(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """R_stellar_from_terrain (3, 3) of a stellar camera whose boresight has this azimuth (from the terrain
    camera's +x towards +y) and elevation above its focal plane, away from the ground (the terrain camera
    looks along +z); the stellar image's y axis points as nearly towards the ground as it can."""
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    z = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)])
    ref = np.array([0.0, 0.0, 1.0]) if elevation_deg < 89.0 else np.array([1.0, 0.0, 0.0])
    y = ref - (ref @ z) * z
    y /= np.linalg.norm(y)
    return np.array([np.cross(y, z), y, z])


@dataclass(frozen=True, eq=False)
class Exposure:
    """One exposure: its time from the epoch, the terrain scene there, its frame (with the mission's
    landmarks), the camera's true attitude against the GCRS and the stellar cameras' scenes (true
    attitudes)."""

    index: int
    dt_s: float
    terrain: Scene
    frame: TerrainFrame
    R_terrain_from_gcrs: np.ndarray
    stellar: tuple


@dataclass(frozen=True, eq=False)
class MissionTruth:
    """The mission's truth (for the renderers and scoring; the team holds only ``mounts_nominal``)."""

    scene: Scene
    exposures: tuple
    mounts_nominal: tuple      # R_stellar_from_terrain per stellar camera, as calibrated
    mounts_true: tuple         # the same, as flown
    landmark_ids: list
    landmarks_ecef_m: np.ndarray   # (n, 3)
    model_of_landmark: np.ndarray  # (n,) the frame whose triple overlap holds each landmark
    control: np.ndarray            # (n,) ground control (surveyed) rather than a landmark to locate


def _iso(epoch: _dt.datetime) -> str:
    return epoch.isoformat(timespec="microseconds")


def _exposure_scene(scene: Scene, index: int, dt_s: float) -> tuple[Scene, float]:
    """The terrain scene at ``dt_s`` from the epoch (to the microsecond): (scene, dt used)."""
    dt = round(dt_s * 1e6) / 1e6
    a_m, e, *_ , nu = orbit_elements(scene.platform)
    E = 2 * math.atan2(math.sqrt(1 - e) * math.sin(nu / 2), math.sqrt(1 + e) * math.cos(nu / 2))
    M = E - e * math.sin(E) + math.sqrt(GM_EARTH_M3_S2 / a_m**3) * dt
    E = M
    for _ in range(30):
        E -= (E - e * math.sin(E) - M) / (1 - e * math.cos(E))
    nu_j = 2 * math.atan2(math.sqrt(1 + e) * math.sin(E / 2), math.sqrt(1 - e) * math.cos(E / 2))
    base = _dt.datetime.fromisoformat(scene.scene.epoch_utc.strip().rstrip("Z"))
    # its own piece of film, flatness and grain (scenes/film.py PER_EXPOSURE_STREAMS); the same reseau and ground
    info = dataclasses.replace(scene.scene, epoch_utc=_iso(base + _dt.timedelta(microseconds=round(dt * 1e6))),
                               name=f"{scene.scene.name} exposure {index}", exposure=int(index))
    plat = dataclasses.replace(scene.platform, true_anomaly_deg=(math.degrees(nu_j) + 180.0) % 360.0 - 180.0)
    return dataclasses.replace(scene, scene=info, platform=plat), dt


def _stellar_template(scene: Scene) -> Scene:
    path = Path(scene.mission.stellar_scene)
    if not path.is_absolute():
        base = Path(scene.source).parent if not scene.source.startswith("<") else Path(".")
        path = base / path
    if not path.exists():
        raise SceneError(f"no stellar scene {path}", file=scene.source, table="mission", key="stellar_scene")
    st = load_scene(path)
    if st.scene.kind != "stellar":
        raise SceneError(f"{path} is a {st.scene.kind} scene; the stellar cameras need a stellar one",
                         file=scene.source, table="mission", key="stellar_scene")
    return st


def _stellar_scene(template: Scene, terrain: Scene, R_cam_from_gcrs_: np.ndarray, seed: int, name: str) -> Scene:
    ra, dec, swing = (math.degrees(x) for x in attitude_from_R_cam_from_icrs(R_cam_from_gcrs_))
    att = dataclasses.replace(template.attitude, ra_deg=ra % 360.0, dec_deg=dec, swing_deg=(swing + 180.0) % 360.0 - 180.0)
    info = dataclasses.replace(template.scene, name=name, seed=seed, epoch_utc=terrain.scene.epoch_utc)
    return dataclasses.replace(template, scene=info, attitude=att, platform=terrain.platform)


def _place_landmarks(scene: Scene, frames: list, model: int, n: int, rng, taken: list) -> list:
    """``n`` landmark places (lat, lon deg) in the triple overlap of frame ``model`` (its neighbours see
    them too), each clear of every reseau cross in every frame and inside all three formats."""
    cam = scene.camera
    W = cam.width_px * cam.pixel_pitch_um * 1e-3
    H = cam.height_px * cam.pixel_pitch_um * 1e-3
    tri = 0.5 * W * (2 * scene.adjustment.overlap - 1) * 0.9  # half-length of the triple overlap
    pitch_mm = cam.pixel_pitch_um * 1e-3
    f0 = frames[model]
    g = f0.camera.geom
    rad_px = 0.5 * scene.terrain.landmark_size_m / (float(g.camera_local_m[2]) / cam.focal_length_mm * pitch_mm)
    # the target's black surround (3 radii) must leave every cross's arms alone, or the cross's fit (and the
    # film correction of every target in its cells) is pulled by it
    clear = 3.0 * rad_px + scene.film.reseau_arm_mm / pitch_mm + CROSS_CLEARANCE_PX
    crosses = []
    for fr in frames:
        r = fr.camera.reseau
        crosses.append(None if r is None else np.c_[fr.camera.pixel_from_plate(r.true_mm[:, 0], r.true_mm[:, 1])])
    out = []
    for _ in range(n * _MAX_DRAWS):
        if len(out) == n:
            break
        x, y = rng.uniform(-tri, tri), rng.uniform(-0.42 * H, 0.42 * H)
        p = ground_of_plate(f0.camera, np.array([x]), np.array([y]), scene.terrain.mean_height_m)
        lat, lon, _ = geodetic_from_ecef(g.ecef_from_local(p))
        ok = True
        for k, fr in enumerate(frames[max(model - 1, 0):model + 2], start=max(model - 1, 0)):
            lm = landmarks_at(fr.scene, fr.camera, fr.source, np.degrees(lat), np.degrees(lon), ["probe"])
            px, py = fr.camera.plate_from_ground(lm.local_m)
            if abs(px[0]) > 0.49 * W - 3 * rad_px * pitch_mm or abs(py[0]) > 0.49 * H - 3 * rad_px * pitch_mm:
                ok = False
                break
            u, v = fr.camera.pixel_from_plate(px, py)
            if crosses[k] is not None and np.min(np.hypot(crosses[k][:, 0] - u[0], crosses[k][:, 1] - v[0])) <= clear:
                ok = False
                break
        # two targets must not overlap each other's surrounds either
        if ok and all(abs(lat[0] - a) * 6.37e6 > 4 * scene.terrain.landmark_size_m or
                      abs(lon[0] - b) * 6.37e6 * math.cos(lat[0]) > 4 * scene.terrain.landmark_size_m
                      for a, b in taken + out):
            out.append((float(lat[0]), float(lon[0])))
    if len(out) < n:
        raise SceneError(f"only {len(out)} of {n} landmarks fit the triple overlap of frame {model} clear of the reseau "
                         "crosses; lower adjustment.landmarks or terrain.landmark_size_m", file=scene.source,
                         table="adjustment", key="landmarks")
    return out


def mission_truth(scene: Scene) -> MissionTruth:
    """The mission of a terrain scene with ``[adjustment]`` (its case's frames) and ``[mission]``."""
    if scene.scene.kind != "terrain":
        raise SceneError('a mission needs a terrain scene (scene.kind = "terrain")', file=scene.source,
                         table="scene", key="kind")
    if scene.adjustment.case == "resection":
        raise SceneError("a mission locates landmarks on overlapping frames: adjustment.case must be three-photo or "
                         "strip", file=scene.source, table="adjustment", key="case")
    mi = scene.mission
    template = _stellar_template(scene)
    dts = exposure_times_s(scene, frame_geometry(scene))
    scenes, used = [], []
    for j, dt in enumerate(dts):
        sc, d = _exposure_scene(scene, j, float(dt))
        scenes.append(sc)
        used.append(d)
    # one ground grid under every exposure (a fractal grid is anchored at its extent: frames with their own
    # extents would each see other ground)
    fps = np.array([frame_footprint_deg(sc) for sc in scenes])
    ground = (float(fps[:, 0].min()), float(fps[:, 1].max()), float(fps[:, 2].min()), float(fps[:, 3].max()))
    frames = [terrain_frame(sc, ground_footprint_deg=ground) for sc in scenes]
    rng = stream(scene.scene.seed, "mission_landmarks")
    a = scene.adjustment
    nf = len(frames)
    places, model_of, control = [], [], []
    for j in range(1, nf - 1):
        got = _place_landmarks(scene, frames, j, a.landmarks, rng, places)
        places += got
        model_of += [j] * len(got)
        control += [False] * len(got)
        # ground control targets in the controlled models (GOPSS 3.4.3: a bridge between the end models, an
        # extension from the first), surveyed to adjustment.sigma_control_m
        if a.control == "all" or (a.control == "ends" and j in (1, nf - 2)) or (a.control == "first" and j == 1):
            got = _place_landmarks(scene, frames, j, a.control_points, rng, places)
            places += got
            model_of += [j] * len(got)
            control += [True] * len(got)
    ids = [f"gcp {int(np.sum(control[:i + 1]))}" if c else f"lm {i + 1 - int(np.sum(control[:i]))}"
           for i, c in enumerate(control)]
    lat = np.array([p[0] for p in places])
    lon = np.array([p[1] for p in places])
    nominal = tuple(stellar_mount(az, mi.stellar_elevation_deg) for az in mi.stellar_azimuth_deg)
    sig = scene.adjustment.sigma_relative_arcsec * RAD_PER_ARCSEC
    true = tuple(rotvec_matrix(stream(scene.scene.seed, "relative_orientation", s).standard_normal(3) * sig) @ R
                 for s, R in enumerate(nominal))
    exposures, ecef = [], None
    for j, (sc, fr) in enumerate(zip(scenes, frames)):
        lm = landmarks_at(sc, fr.camera, fr.source, np.degrees(lat), np.degrees(lon), ids)
        ecef = lm.ecef_m
        fr = dataclasses.replace(fr, landmarks=lm)
        Rt = R_cam_from_gcrs(fr.camera.geom, sc.scene.epoch_utc)
        stellar = tuple(_stellar_scene(template, sc, Rs @ Rt, stream_seed(scene.scene.seed, "mission_stellar", j, s),
                                       f"{scene.scene.name} exposure {j} stellar {s + 1}")
                        for s, Rs in enumerate(true))
        exposures.append(Exposure(j, used[j], sc, fr, Rt, stellar))
    return MissionTruth(scene, tuple(exposures), nominal, true, ids, np.asarray(ecef), np.array(model_of),
                        np.array(control, bool))


def calibration_star_scene(truth: MissionTruth, template: Scene | None = None) -> Scene:
    """The in-flight calibration frame (GOPSS 3.2.3): the terrain camera (its true interior orientation and
    distortion, its scan's pixels) turned to the zenith at the middle exposure, photographing the stars with
    ``mission.star_psf_sigma_um`` images down to ``mission.star_magnitude_limit``; the light and detector are
    the stellar cameras' (``mission.stellar_scene``: the film's response to starlight is not modelled). Its
    ``[calibration]`` states the pre-flight calibration's sigmas of the principal point and distance."""
    sc = truth.scene
    template = template or _stellar_template(sc)
    mid = truth.exposures[len(truth.exposures) // 2]
    # the camera's boresight from the nadir to the zenith: a half turn about its x axis
    R = np.diag([1.0, -1.0, -1.0]) @ mid.R_terrain_from_gcrs
    c = sc.camera
    cam = dataclasses.replace(template.camera, focal_length_mm=c.focal_length_mm, pixel_pitch_um=c.pixel_pitch_um,
                              width_px=c.width_px, height_px=c.height_px, principal_point_mm=c.principal_point_mm,
                              distortion=c.distortion)
    a = sc.adjustment
    out = _stellar_scene(template, mid.terrain, R, stream_seed(sc.scene.seed, "mission_stellar", 10_000),
                         f"{sc.scene.name} in-flight calibration")
    return dataclasses.replace(
        out, camera=cam, optics=dataclasses.replace(template.optics, psf_sigma_um=sc.mission.star_psf_sigma_um),
        sky=dataclasses.replace(template.sky, magnitude_limit=sc.mission.star_magnitude_limit),
        calibration=dataclasses.replace(template.calibration, sigma_focal_um=a.sigma_focal_um,
                                        sigma_principal_point_um=a.sigma_principal_point_um, values="drawn"))
