"""The GOPSS 3.4 adjustment cases, simulated from a terrain scene: truth and a-priori knowledge.

The scene's orbit, camera and attitude give the exposure stations of ``frames`` photographs taken
at the forward ``overlap`` (the middle one at the scene epoch); ground points are placed in the
models (triple overlaps) at random heights; observations are their exact photo coordinates plus
noise, and the constraints (calibration, ephemeris, stellar attitude, control) are the truth plus
their stated noise. Cases (GOPSS 3.4): ``resection`` (one frame, control points), ``three-photo``
(five landmarks on three adjacent frames, no control: "landmarks with respect to the orbit over
unknown areas"), ``strip`` (up to nine frames: extension from control in the first model, bridge
between control at both ends).
"""

from __future__ import annotations

import math

import erfa
import numpy as np

from stellarframe.scenes.errors import SceneError
from stellarframe.scenes.frame_geometry import collinearity_plate_mm, frame_geometry
from stellarframe.scenes.mission import frames_of
from stellarframe.scenes.model import Scene
from stellarframe.scenes.platform import kepler_state, orbit_elements
from stellarframe.scenes.rotations import gopss_O, gopss_R
from stellarframe.scenes.streams import stream
from stellarframe.scenes.timescales import parse_epoch_utc
from stellarframe.scenes.units import RAD_PER_ARCSEC

from .frame_adjustment import FrameDesign, angles_jacobian_rotvec
from .orbit import OrbitArc, elements_covariance, elements_from_state

__all__ = ["design_from_scene"]


def design_from_scene(scene: Scene, seed: int | None = None) -> FrameDesign:
    """The truth and a-priori knowledge of the scene's adjustment case."""
    a, p, cam = scene.adjustment, scene.platform, scene.camera
    file = scene.source
    if scene.scene.kind != "terrain":
        raise SceneError('triangulate needs a terrain scene (scene.kind = "terrain")', file=file, table="scene", key="kind")
    rng = stream(scene.scene.seed if seed is None else seed, "gopss_case")
    nf = frames_of(scene)
    geom = frame_geometry(scene)
    epoch = parse_epoch_utc(scene.scene.epoch_utc)
    a_m, e, i_rad, raan_rad, argp_rad, nu_rad = orbit_elements(p)
    e = max(e, 1e-3)  # the elements of a circular orbit are singular (argp); GOPSS's orbits are elliptic
    r0, v0 = kepler_state(a_m, e, i_rad, raan_rad, argp_rad, nu_rad)
    el_true = elements_from_state(r0, v0)
    c2t = erfa.c2t06a(epoch.tt1, epoch.tt2, epoch.utc1, epoch.utc2, 0.0, 0.0)
    RL = geom.R_local_from_ecef
    arc = OrbitArc(c2t, RL, geom.origin_ecef_m)
    f = cam.focal_length_mm
    W = cam.width_px * cam.pixel_pitch_um * 1e-3   # along track (film x, A0 = track azimuth)
    H = cam.height_px * cam.pixel_pitch_um * 1e-3
    height = float(np.linalg.norm(geom.camera_local_m - geom.sphere_centre_local_m)) - geom.r_surface_m
    v_ground = float(np.linalg.norm(geom.velocity_local_m_s)) * geom.r_surface_m / (geom.r_surface_m + height)
    base_m = W / f * height * (1 - a.overlap)
    dt = (np.arange(nf) - (nf - 1) / 2) * base_m / v_ground
    st = arc.stations_local(el_true, dt)
    # each frame's own O_j (GOPSS eq. 3.8) at its station, in L axes; the same A0 and attitude
    O = []
    for j in range(nf):
        itrs = st[j] @ RL + geom.origin_ecef_m
        lam, phi = math.atan2(itrs[1], itrs[0]), math.atan2(itrs[2], math.hypot(itrs[0], itrs[1]))
        O.append(gopss_O(geom.azimuth_rad, phi, lam) @ RL.T)
    O = np.array(O)
    ang = np.tile(np.radians([scene.attitude.omega_deg, scene.attitude.phi_deg, scene.attitude.kappa_deg]), (nf, 1))
    centre, R_s = geom.sphere_centre_local_m, geom.r_surface_m
    h0 = scene.terrain.mean_height_m

    def ground(j, x, y, h):
        M = gopss_R(*ang[j]) @ O[j]
        d = np.stack([x - cam.principal_point_mm[0], y - cam.principal_point_mm[1], np.full_like(x, -f)], -1) @ M
        d /= np.linalg.norm(d, axis=1)[:, None]
        s0 = st[j] - centre
        b = d @ s0
        c = s0 @ s0 - (R_s + h) ** 2
        t = -b - np.sqrt(b * b - c)
        return st[j] + t[:, None] * d

    pts, ids, ctl = [], [], []

    def add(j, n, kind, along_half):
        if n <= 0:
            return
        x = rng.uniform(-along_half, along_half, n)
        y = rng.uniform(-0.42 * H, 0.42 * H, n)
        hh = h0 + a.relief_m * rng.standard_normal(n)
        for q in ground(j, x, y, hh):
            pts.append(q)
            ids.append(f"{'gcp' if kind else 'lm'} {len(ids) + 1}")
            ctl.append(kind)

    if a.case == "resection":
        # one photograph intersects nothing: control points only (landmarks need two frames)
        add(0, max(a.control_points, 0), True, 0.42 * W)
    else:
        tri = 0.5 * W * (2 * a.overlap - 1) * 0.9  # half-length of a triple overlap, along track
        for j in range(1, nf - 1):
            controlled = a.control == "all" or (a.control == "ends" and j in (1, nf - 2)) or (a.control == "first" and j == 1)
            add(j, a.landmarks, False, tri)
            if controlled:
                add(j, a.control_points, True, tri)
    if not pts:
        raise SceneError("no ground points: set adjustment.landmarks or control_points", file=file, table="adjustment",
                         key="landmarks")
    P = np.array(pts)
    design_kw = {}
    # which frames see each point
    vis = []
    for j in range(nf):
        x, y, depth = collinearity_plate_mm(P, st[j], gopss_R(*ang[j]) @ O[j], *cam.principal_point_mm, f)
        for i in np.where((np.abs(x) < 0.49 * W) & (np.abs(y) < 0.49 * H) & (depth < 0))[0]:
            vis.append((j, int(i)))
    # the stellar attitude prior: two stellar cameras, each through a calibrated relative orientation
    ns = a.stellar_cameras
    s2, r2 = (a.sigma_stellar_arcsec * RAD_PER_ARCSEC) ** 2, (a.sigma_relative_arcsec * RAD_PER_ARCSEC) ** 2
    rot_cov = np.zeros((3 * nf, 3 * nf))
    for j in range(nf):
        for k in range(nf):
            # camera s: stellar error (own frame) + relative-orientation error (all frames); mean of ns
            rot_cov[3 * j:3 * j + 3, 3 * k:3 * k + 3] = np.eye(3) * ((s2 if j == k else 0.0) + r2) / ns
    J = np.zeros((3 * nf, 3 * nf))
    for j in range(nf):
        J[3 * j:3 * j + 3, 3 * j:3 * j + 3] = angles_jacobian_rotvec(ang[j])
    angle_cov = J @ rot_cov @ J.T
    # the ephemeris prior on the elements: position and velocity errors at the epoch
    el_cov = None
    if a.orbit:
        el_cov = elements_covariance(el_true, a.sigma_orbit_position_m, a.sigma_orbit_velocity_m_s)
    else:
        design_kw["station_cov"] = np.eye(3) * a.sigma_orbit_position_m**2
    nadir_h = np.full(nf, h0)
    return FrameDesign(
        f_mm=f, pp_mm=tuple(cam.principal_point_mm), O_frames=O, angles_true=ang, dt_s=dt, stations_true=st,
        points_true=P, point_ids=ids, control=np.array(ctl, bool), visible=vis, sigma_image_mm=a.sigma_image_um * 1e-3,
        sigma_pp_mm=a.sigma_principal_point_um * 1e-3, sigma_f_mm=a.sigma_focal_um * 1e-3, sigma_control_m=a.sigma_control_m,
        angle_cov=angle_cov, orbit=arc if a.orbit else None, elements_true=el_true if a.orbit else None, elements_cov=el_cov,
        altimeter_sigma_m=a.sigma_altimeter_m if a.altimeter else None, sphere_centre=centre, sphere_radius_m=R_s,
        nadir_height_m=nadir_h, format_mm=(W, H),
        meta={"geometry": geom, "height_m": height, "base_m": base_m, "heading_local": geom.velocity_local_m_s /
              np.linalg.norm(geom.velocity_local_m_s)}, **design_kw)

