"""Where a terrain (frame) camera is and how it points: GOPSS eqs. (3.1)-(3.11) in a local frame.

- The camera's geocentric state comes from the Keplerian orbit of GOPSS eqs. (3.1)-(3.2)
  (:func:`~.platform.kepler_state`, GCRS axes) and is rotated to the Earth-fixed ITRS with ERFA's
  ``c2t06a`` (polar motion neglected; UT1 ~ UTC).
- The local system O_j of GOPSS eq. (3.8) is built from the camera's geocentric latitude and
  longitude (eqs. 3.4-3.6) and the azimuth A0: local x points along azimuth A0, y 90 degrees to
  its left, z up along the geocentric radial. Its origin is where that radial meets the WGS84
  ellipsoid, so every coordinate in the scene stays below ~300 km (float32 keeps 2 cm there;
  Earth-centred coordinates would lose ~0.5 m, docs/conventions.md).
- The camera orientation R_j = R(kappa) R(phi) R(omega) of GOPSS eq. (3.7); photo coordinates
  (x - x0, y - y0, -f) ~ R_j O_j (X - X0) (eq. 3.9), so the canonical (OpenCV) camera frame is
  ``R_cam_from_local = diag(1, -1, -1) R_j`` (docs/conventions.md "Frames, units, pixels").
- The velocity that aberrates the terrain image is the camera's velocity relative to the
  Earth-fixed frame, ``v_itrs = C2T v_gcrs - omega_E x r_itrs``: in that frame the ground and the
  atmosphere are at rest, so there is no light-time term (GOPSS 3.2.4's "relative vehicle velocity").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import erfa
import numpy as np

from .units import SPEED_OF_LIGHT_M_S

from .errors import SceneError
from .model import Scene
from .earth import OMEGA_EARTH_RAD_S, WGS84_A_M, WGS84_B_M, WGS84_F, enu_basis, geodetic_from_ecef
from .platform import earth_state, orbit_state
from .rotations import gopss_O, gopss_R
from .timescales import parse_epoch_utc

__all__ = ["FrameGeometry", "frame_geometry", "local_system", "osculating_sphere", "collinearity_plate_mm"]

@dataclass(frozen=True)
class FrameGeometry:
    """The exterior orientation of one terrain frame, in its local system.

    Attributes
    ----------
    origin_ecef_m : ndarray (3,)
        ITRS position of the local origin (on the ellipsoid below the camera).
    R_local_from_ecef : ndarray (3, 3)
        GOPSS's O_j.
    camera_local_m, earth_centre_local_m : ndarray (3,)
        Camera and geocentre in the local system, m.
    velocity_local_m_s : ndarray (3,)
        Earth-fixed velocity of the camera, local axes.
    R_cam_from_local : ndarray (3, 3)
        diag(1, -1, -1) R_j.
    sun_local : ndarray (3,)
        Unit vector towards the Sun, local axes.
    azimuth_rad, lat0_rad, lon0_rad : float
        A0 and the camera's geocentric latitude and longitude (GOPSS eqs. 3.4-3.6).
    sphere_centre_local_m, r_surface_m :
        The sphere that osculates the ellipsoid at the origin (Gaussian mean radius sqrt(M N), centre
        on the geodetic normal): the layered atmosphere is concentric with it, so "height" in the
        refraction model departs from the ellipsoidal height by < 15 m within 300 km (a geocentric
        sphere would be off by ~700 m across a 2-degree footprint).
    """

    origin_ecef_m: np.ndarray
    R_local_from_ecef: np.ndarray
    camera_local_m: np.ndarray
    earth_centre_local_m: np.ndarray
    velocity_local_m_s: np.ndarray
    R_cam_from_local: np.ndarray
    sun_local: np.ndarray
    azimuth_rad: float
    lat0_rad: float
    lon0_rad: float
    sphere_centre_local_m: np.ndarray
    r_surface_m: float

    @property
    def beta(self) -> np.ndarray:
        """Earth-fixed camera velocity over c, local axes."""
        return self.velocity_local_m_s / SPEED_OF_LIGHT_M_S

    def local_from_ecef(self, xyz) -> np.ndarray:
        return (np.asarray(xyz, float) - self.origin_ecef_m) @ self.R_local_from_ecef.T

    def ecef_from_local(self, xyz) -> np.ndarray:
        return np.asarray(xyz, float) @ self.R_local_from_ecef + self.origin_ecef_m

    def local_from_enu(self, enu) -> np.ndarray:
        """(east, north, up) components at the nadir -> local axes."""
        a = self.azimuth_rad
        e, n, u = np.asarray(enu, float).T
        return np.stack([math.cos(a) * n + math.sin(a) * e, math.sin(a) * n - math.cos(a) * e, u], axis=-1)


def local_system(r_itrs_m, v_itrs_m_s, azimuth_rad: float | None = None):
    """GOPSS eq. (3.8)'s local system O_j of a camera at ITRS position ``r_itrs_m`` (3,) moving with
    Earth-fixed velocity ``v_itrs_m_s`` (3,): ``(O, origin_ecef_m, A0, phi0, lambda0)``, with A0 the
    ground-track azimuth unless ``azimuth_rad`` is given, phi0 and lambda0 the geocentric latitude and
    longitude (eqs. 3.4-3.6), and the origin where the geocentric radial meets the WGS84 ellipsoid."""
    r = np.asarray(r_itrs_m, float)
    v = np.asarray(v_itrs_m_s, float)
    lam0 = math.atan2(r[1], r[0])
    phi0 = math.atan2(r[2], math.hypot(r[0], r[1]))
    # East and North at the geocentric nadir, for A0
    east, north, _ = enu_basis(phi0, lam0)
    up = r / np.linalg.norm(r)
    A0 = math.atan2(float(v @ east), float(v @ north)) if azimuth_rad is None else float(azimuth_rad)
    # the geocentric radial meets the ellipsoid at r = 1 / sqrt((x^2 + y^2) / a^2 + z^2 / b^2)
    a, b = WGS84_A_M, WGS84_B_M
    rho = 1.0 / math.sqrt((up[0] ** 2 + up[1] ** 2) / a**2 + up[2] ** 2 / b**2)
    return gopss_O(A0, phi0, lam0), rho * up, A0, phi0, lam0


def osculating_sphere(origin_ecef_m) -> tuple[np.ndarray, float]:
    """The sphere that osculates the WGS84 ellipsoid at a point on it: (centre, ITRS m; radius m), the
    Gaussian mean radius sqrt(M N) along the geodetic normal (:class:`FrameGeometry`)."""
    origin = np.asarray(origin_ecef_m, float)
    lat_g, lon_g, _ = geodetic_from_ecef(origin)
    e2 = WGS84_F * (2 - WGS84_F)
    w = 1.0 - e2 * math.sin(float(lat_g)) ** 2
    N = WGS84_A_M / math.sqrt(w)
    M = WGS84_A_M * (1 - e2) / w**1.5
    R = math.sqrt(M * N)
    return origin - R * enu_basis(float(lat_g), float(lon_g))[2], R


def frame_geometry(scene: Scene) -> FrameGeometry:
    """The :class:`FrameGeometry` of a terrain scene (its platform must be an orbit)."""
    p, file = scene.platform, scene.source
    if p.kind != "orbit":
        raise SceneError('a terrain camera needs platform.kind = "orbit" (GOPSS eqs. 3.1-3.2)', file=file,
                         table="platform", key="kind")
    epoch = parse_epoch_utc(scene.scene.epoch_utc)
    r_gcrs, v_gcrs = orbit_state(p)
    c2t = erfa.c2t06a(epoch.tt1, epoch.tt2, epoch.utc1, epoch.utc2, 0.0, 0.0)
    r = c2t @ r_gcrs
    omega = np.array([0.0, 0.0, OMEGA_EARTH_RAD_S])
    v = c2t @ v_gcrs - np.cross(omega, r)
    az = None if scene.attitude.azimuth_deg is None else math.radians(scene.attitude.azimuth_deg)
    O, origin, A0, phi0, lam0 = local_system(r, v, az)
    east, north, _ = enu_basis(phi0, lam0)
    up = r / np.linalg.norm(r)
    att = scene.attitude
    Rj = gopss_R(math.radians(att.omega_deg), math.radians(att.phi_deg), math.radians(att.kappa_deg))
    R_cam = np.diag([1.0, -1.0, -1.0]) @ Rj
    t = scene.terrain
    if t.sun_elevation_deg is not None:
        el = math.radians(t.sun_elevation_deg)
        az = math.radians(t.sun_azimuth_deg if t.sun_azimuth_deg is not None else 180.0)
        sun_ecef = math.cos(el) * (math.sin(az) * east + math.cos(az) * north) + math.sin(el) * up
    else:
        pvh, _ = earth_state(epoch)
        sun_ecef = c2t @ (-pvh[0] / np.linalg.norm(pvh[0]))
        if float(sun_ecef @ up) < math.sin(math.radians(5.0)):
            el = math.degrees(math.asin(float(sun_ecef @ up)))
            raise SceneError(f"the Sun is {el:.1f} deg above the horizon at the nadir at this epoch (at least 5 "
                             "needed); pick another epoch or set terrain.sun_elevation_deg", file=file,
                             table="terrain", key="sun_elevation_deg")
    centre, R = osculating_sphere(origin)
    return FrameGeometry(origin_ecef_m=origin, sphere_centre_local_m=O @ (centre - origin), r_surface_m=R,
                         R_local_from_ecef=O, camera_local_m=O @ (r - origin),
                         earth_centre_local_m=O @ (-origin), velocity_local_m_s=O @ v, R_cam_from_local=R_cam,
                         sun_local=O @ sun_ecef, azimuth_rad=A0, lat0_rad=phi0, lon0_rad=lam0)


def collinearity_plate_mm(points_m, station_m, M, x0_mm: float, y0_mm: float, f_mm: float):
    """The collinearity equations of GOPSS eqs. (3.9)-(3.11), written once: ideal plate coordinates of
    ground points seen from a station.

    Parameters
    ----------
    points_m : ndarray (N, 3)
        Ground points, local frame, m.
    station_m : ndarray (3,)
        The perspective centre X0_j, same frame, m.
    M : ndarray (3, 3)
        ``R_j O_j`` (eq. 3.9): local axes -> the photo system (x right, y up, z out of the plate).
    x0_mm, y0_mm, f_mm : float
        Principal point and principal distance, mm.

    Returns
    -------
    x_mm, y_mm : ndarray (N,)
        ``x = x0 - f U/W``, ``y = y0 - f V/W`` with ``(U, V, W) = M (X - X0)`` (eqs. 3.10-3.11).
    W_m : ndarray (N,)
        The depth component; a point in front of the camera has W < 0.
    """
    UVW = (np.asarray(points_m, float) - np.asarray(station_m, float)) @ np.asarray(M, float).T
    W = UVW[:, 2]
    return x0_mm - f_mm * UVW[:, 0] / W, y0_mm - f_mm * UVW[:, 1] / W, W
