"""The analytic forward model: where does a star land on the film (the truth of every test).

catalogue place at epoch (:mod:`.catalog`, ERFA ``pmsafe``)
 -> parallax (observer's barycentric position)
 -> gravitational deflection by the Sun (``erfa.ldsun``)
 -> relativistic aberration, observer velocity = Earth (``epv00``) + platform (:mod:`.aberration`)
 -> refraction for a ground site (:mod:`.refraction`)
 -> camera frame: ``R_cam_from_icrs`` from Qian eq. (1) (:mod:`.rotations`)
 -> collinearity x = -f U/W, y = -f V/W (Qian eq. 1) -> OpenCV distortion -> pixel.

The inverse, pixel -> apparent direction, undistorts iteratively (:func:`.distortion.undistort`).
"""

from __future__ import annotations

from dataclasses import dataclass

import erfa
import numpy as np

from .aberration import AU_M, DAY_S, aberrate
from .camera import Intrinsics
from .kernels import distort_xy
from .camera_model import complex_step_jacobian_2x2
from .catalog import Catalog, StarSet
from .units import RAD_PER_MAS
from .model import Scene
from .platform import ObserverState, earth_state, orbit_state, site_state
from .refraction import refract_towards_zenith, refraction_constants
from .rotations import R_cam_from_icrs_qian
from .timescales import Epoch, parse_epoch_utc

__all__ = ["observer_state", "natural_directions", "sensor_effects", "apparent_directions", "ForwardModel",
           "FieldStars"]


def observer_state(scene: Scene, epoch: Epoch) -> ObserverState:
    """The camera's barycentric position and velocity at the epoch, from the [platform] table."""
    pvh, pvb = earth_state(epoch)
    p = scene.platform
    r_geo = np.zeros(3)
    v_geo = np.zeros(3)
    zenith = None
    if p.kind == "ground":
        r_geo, v_geo, zenith = site_state(epoch, p.latitude_deg, p.longitude_deg, p.height_m)
    elif p.kind == "orbit":
        r_geo, v_geo = orbit_state(p)
    if p.velocity_km_s is not None:
        v_geo = np.asarray(p.velocity_km_s, float) * 1e3
    pos_bary_au = pvb[0] + r_geo / AU_M
    vel_bary = pvb[1] * AU_M / DAY_S + v_geo
    sun_obs_au = pvh[0] + r_geo / AU_M
    return ObserverState(pos_bary_au, vel_bary, sun_obs_au, zenith, v_geo)


def natural_directions(stars: StarSet, observer: ObserverState, scene: Scene) -> np.ndarray:
    """Directions after parallax and solar deflection, before aberration and refraction, (N, 3).

    (The Mitsuba sensor applies the rest, :func:`sensor_effects`, in Dr.Jit.)
    """
    fx = scene.effects
    p = stars.unit
    if fx.parallax:
        px_rad = np.where(stars.parallax_mas > 0, stars.parallax_mas, 0.0) * RAD_PER_MAS
        # star position in au: unit / parallax; the observer's offset shifts it by up to px rad
        q = p - px_rad[:, None] * observer.position_bary_au[None, :]
        p = q / np.linalg.norm(q, axis=-1, keepdims=True)
    em = float(np.linalg.norm(observer.sun_to_observer_au))
    if fx.light_deflection:
        e = observer.sun_to_observer_au / em
        p = np.asarray(erfa.ldsun(p, e, em))
    return p


def sensor_effects(scene: Scene, observer: ObserverState) -> dict:
    """Parameters of the aberration and refraction steps (ICRS axes): velocity / c, SRS / s, zenith,
    refraction constants; None where the effect is off."""
    from .aberration import SCHWARZSCHILD_RADIUS_SUN_AU
    from .units import SPEED_OF_LIGHT_M_S

    fx = scene.effects
    em = float(np.linalg.norm(observer.sun_to_observer_au))
    out = {"velocity_c": None, "w2": SCHWARZSCHILD_RADIUS_SUN_AU / em, "zenith": None, "refa": 0.0, "refb": 0.0}
    if fx.aberration:
        out["velocity_c"] = observer.velocity_bary_m_s / SPEED_OF_LIGHT_M_S
    if fx.refraction:
        a = scene.atmosphere
        out["refa"], out["refb"] = refraction_constants(a.pressure_hpa, a.temperature_c, a.relative_humidity,
                                                        scene.optics.wavelength_nm)
        out["zenith"] = observer.zenith_gcrs
    return out


def apparent_directions(stars: StarSet, observer: ObserverState, scene: Scene) -> np.ndarray:
    """Apparent (observed) unit directions of ``stars`` for this observer, shape (N, 3)."""
    fx = scene.effects
    p = natural_directions(stars, observer, scene)
    em = float(np.linalg.norm(observer.sun_to_observer_au))
    if fx.aberration:
        p = aberrate(p, observer.velocity_bary_m_s, em)
    if fx.refraction:
        a = scene.atmosphere
        refa, refb = refraction_constants(a.pressure_hpa, a.temperature_c, a.relative_humidity,
                                          scene.optics.wavelength_nm)
        p = refract_towards_zenith(p, observer.zenith_gcrs, refa, refb)
    return p


@dataclass(frozen=True)
class FieldStars:
    """Catalogue stars that image inside the format (arrays of length N)."""

    stars: StarSet
    apparent: np.ndarray  # (N, 3) apparent directions, ICRS axes
    u_px: np.ndarray
    v_px: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray


class ForwardModel:
    """Scene -> pixels, and back. Built once per scene; vectorised over stars.

    Parameters
    ----------
    scene : Scene
    """

    def __init__(self, scene: Scene):
        self.scene = scene
        self.epoch = parse_epoch_utc(scene.scene.epoch_utc)
        self.observer = observer_state(scene, self.epoch)
        a = scene.attitude
        self.R_cam_from_icrs = R_cam_from_icrs_qian(np.radians(a.ra_deg), np.radians(a.dec_deg),
                                                    np.radians(a.swing_deg))
        self.intrinsics = Intrinsics.from_camera(scene.camera, distortion=scene.effects.distortion)

    def apparent(self, stars: StarSet) -> np.ndarray:
        return apparent_directions(stars, self.observer, self.scene)

    def project(self, directions_icrs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Apparent unit directions (N, 3), ICRS axes -> u, v (OpenCV pixels), in-front mask."""
        X = np.asarray(directions_icrs, float) @ self.R_cam_from_icrs.T
        return self.intrinsics.project(X)

    def pixel_to_direction(self, u, v) -> np.ndarray:
        """Pixels -> apparent unit directions in ICRS axes, (N, 3)."""
        return self.intrinsics.rays(u, v) @ self.R_cam_from_icrs

    # ---- the camera interface (scenes/camera_model.py) ------------------------------------------
    def rays(self, u_px, v_px) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N,) -> ray origins (N, 3, all at the camera) and apparent unit directions, ICRS axes."""
        d = self.pixel_to_direction(u_px, v_px)
        return np.zeros_like(d), d

    def ideal_from_pixel(self, u_px, v_px, cov_px2=None):
        """Pixels -> ideal (undistorted) film coordinates in Qian's frame (mm, x right, y down,
        docs/conventions.md) and, given the pixel covariance (N, 2, 2) px^2, theirs (mm^2), carried by
        the inverse of the distortion's Jacobian (exact, by the complex step)."""
        cam = self.intrinsics
        xn, yn = self._normalised(u_px, v_px)
        f = cam.focal_length_mm
        if cov_px2 is None:
            return f * xn, f * yn, None
        Jinv = self._undistortion_jacobian(xn, yn)
        cov_mm2 = Jinv @ np.asarray(cov_px2, float) @ np.transpose(Jinv, (0, 2, 1)) * cam.pixel_pitch_mm**2
        return f * xn, f * yn, cov_mm2

    def _normalised(self, u_px, v_px):
        r = self.intrinsics.rays(u_px, v_px)
        return r[:, 0] / r[:, 2], r[:, 1] / r[:, 2]

    def _undistortion_jacobian(self, xn, yn) -> np.ndarray:
        """d(undistorted) / d(distorted) normalised coordinates at undistorted (xn, yn): (N, 2, 2), the
        inverse of the distortion's Jacobian (exact, by the complex step)."""
        dist = self.intrinsics.dist
        return np.linalg.inv(complex_step_jacobian_2x2(lambda x, y: distort_xy(x, y, dist), xn, yn))

    def interior_jacobian(self, u_px, v_px, *, distortion: bool = False) -> np.ndarray:
        """d(ideal x, y) / d(f, x0, y0) at fixed pixels: (N, 2, 3), mm per mm, in Qian's frame; with
        ``distortion`` also d / d(k1, k2) (mm per unit): (N, 2, 5).

        The ideal coordinates are ``f undistort((u - cx) / f_px)``: the principal point is the distortion's
        centre and the principal distance scales the distorted coordinates, so a calibration error of either
        moves a star's ideal coordinates by the undistortion's Jacobian J^-1, not uniformly:
        ``d/d(x0, y0) = -J^-1`` (x0, y0 as offsets along Qian's x, y) and ``d/df = x_n - J^-1 x_d``. Without
        distortion these are ``-I`` and 0, the plain shift and scale of the collinearity equations. A
        distortion coefficient k moves them by ``-f J^-1 d(distort)/dk`` (the undistorted point must still
        distort onto the same pixel), its derivative by the complex step."""
        xn, yn = self._normalised(u_px, v_px)
        Jinv = self._undistortion_jacobian(xn, yn)
        cam = self.intrinsics
        xd = np.stack([(np.asarray(u_px, float) - cam.cx) / cam.f_px, (np.asarray(v_px, float) - cam.cy) / cam.f_px], -1)
        G = np.empty((len(xn), 2, 5 if distortion else 3))
        G[:, :, 0] = np.stack([xn, yn], -1) - np.einsum("nij,nj->ni", Jinv, xd)
        G[:, :, 1:3] = -Jinv
        if distortion:
            h = 1e-20
            for j, k in enumerate((0, 1)):  # k1, k2 in OpenCV's order
                c = [complex(x) for x in cam.dist]
                c[k] += 1j * h
                px, py = distort_xy(xn + 0j, yn + 0j, tuple(c))
                dk = np.stack([np.imag(px), np.imag(py)], -1) / h
                G[:, :, 3 + j] = -cam.focal_length_mm * np.einsum("nij,nj->ni", Jinv, dk)
        return G

    def jacobian(self, directions_icrs) -> np.ndarray:
        """d(u, v) / d(direction) at apparent directions (N, 3), ICRS axes: (N, 2, 3) px per unit.

        The pinhole part is written out (x = X / Z); the distortion's part by the complex step."""
        R = self.R_cam_from_icrs
        X = np.atleast_2d(np.asarray(directions_icrs, float)) @ R.T
        Z = X[:, 2]
        Jn = np.zeros((len(X), 2, 3))
        Jn[:, 0, 0] = Jn[:, 1, 1] = 1.0 / Z
        Jn[:, 0, 2] = -X[:, 0] / Z**2
        Jn[:, 1, 2] = -X[:, 1] / Z**2
        cam = self.intrinsics
        Jd = complex_step_jacobian_2x2(lambda x, y: distort_xy(x, y, cam.dist), X[:, 0] / Z, X[:, 1] / Z)
        return cam.f_px * (Jd @ Jn) @ R

    def boresight(self) -> np.ndarray:
        return self.R_cam_from_icrs[2].copy()

    def field_stars(self, catalog: Catalog, *, margin_px: float = 0.0) -> FieldStars:
        """Stars brighter than the scene's magnitude limit whose images fall inside the format.

        ``margin_px`` > 0 keeps stars that far outside the edge too (their PSF wings reach in).
        """
        cam = self.intrinsics
        # search a little wider than the format: distortion can pull stars in from outside
        radius = min(cam.half_diagonal_rad() * 1.3 + np.radians(0.5), np.radians(89.0))
        stars = catalog.cone(self.boresight(), radius, self.epoch, self.scene.sky.magnitude_limit)
        p = self.apparent(stars)
        X = p @ self.R_cam_from_icrs.T
        # keep only directions well in front (|field angle| < 89 deg) before distorting
        ok = X[:, 2] > np.cos(np.radians(89.0))
        u, v, front = cam.project(np.where(ok[:, None], X, [0.0, 0.0, 1.0]))
        keep = ok & front & cam.inside(u, v, -margin_px)
        idx = np.nonzero(keep)[0]
        # A strongly distorted model can fold over far off-axis; check that each kept image maps
        # back to its own direction (it must, for a valid camera model).
        x_mm, y_mm = cam.pixel_to_film_mm(u[idx], v[idx])
        return FieldStars(stars.take(idx), p[idx], u[idx], v[idx], x_mm, y_mm)
