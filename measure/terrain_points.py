"""Photo coordinates of terrain-frame points from scan pixels, as a photogrammetry lab measures them: the
landmark target's centroid, the reseau crosses of its lattice cell, the film-distortion correction by
reseau interpolation (measure/film_correction.py) and the systematic corrections (lens distortion,
aberration, refraction) with the team's calibrated values, each point with its covariance.

The corrections invert the renderer's chain in reverse order (scenes/frame_camera.py: ground ->
refraction -> aberration -> lens distortion -> film -> scanner):

1. scan pixels -> calibrated plate coordinates by bilinear interpolation in the cell's four crosses
   (GOPSS 3.2.1.3's second philosophy); this also removes the scanner's error and the film's deformation;
2. the lens distortion removed with the calibrated coefficients (``cv2.undistortPoints``);
3. the aberration by the camera's Earth-fixed velocity removed to first order (GOPSS 3.2.4);
4. the refraction removed by Schmid's formula along the team's attitude (GOPSS 3.2.2).

The result is the ideal photo coordinate of GOPSS eqs. (3.10)-(3.11). Its covariance is the film
correction's (the marks' calibration and measurement errors and the point's own centroid error, propagated
through the interpolation) plus ``sigma_systematic_mm`` per axis for what the corrections leave (the team's
error budget, ``stellarframe budget``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stellarframe.render.terrain_windows import ScanWindow

from .film_correction import correct_points, marks_from_measurement
from .refraction_correction import correct_plate_refraction
from .reseau import CrossFit, measure_cross_near
from .systematic import aberration_correction_mm, target_centroid, undistort_plate

__all__ = ["PlateCorrections", "TargetMeasurement", "measure_target", "measure_cross", "cell_corners",
           "film_corrected_mm", "ideal_photo_mm"]


@dataclass(frozen=True)
class PlateCorrections:
    """What the team applies to one frame's plate coordinates: its calibrated camera (principal distance
    ``f_mm``, principal point ``pp_mm`` (2,), Brown coefficients ``distortion``), its estimate of the
    frame's attitude ``R_cam_from_local`` (3, 3) (from the stellar cameras), the unit vertical ``up_local``
    (3,), the camera's height above the osculating sphere ``height_m`` and that sphere's radius
    ``earth_radius_m`` (from the ephemeris), the Earth-fixed velocity in camera axes ``v_cam_m_s`` (3,),
    and which effects to remove."""

    f_mm: float
    pp_mm: tuple
    distortion: tuple
    R_cam_from_local: np.ndarray
    up_local: np.ndarray
    height_m: float
    earth_radius_m: float
    v_cam_m_s: np.ndarray
    distortion_on: bool = True
    aberration_on: bool = True
    refraction_on: bool = True


@dataclass(frozen=True)
class TargetMeasurement:
    """A target's centroid (scan px) and its 1-sigma per axis (px)."""

    u_px: float
    v_px: float
    sigma_px: float

    @property
    def ok(self) -> bool:
        return bool(np.isfinite(self.u_px) and np.isfinite(self.v_px) and self.sigma_px > 0)


def measure_target(window: ScanWindow, radius_px: float) -> TargetMeasurement:
    """The centroid of the white disk target of a window, started at the window's centre (where the
    operator pointed): :func:`~.systematic.target_centroid`."""
    h, w = window.pixels.shape
    u, v, s = target_centroid(window.pixels, (w - 1) / 2.0, (h - 1) / 2.0, radius_px)
    return TargetMeasurement(u + window.u0, v + window.v0, s)


def measure_cross(window: ScanWindow, u_nominal_px: float, v_nominal_px: float, arm_px: float,
                  half_px: float, *, search_px: int = 3) -> CrossFit:
    """The reseau cross of a window near its nominal scan position (:func:`~.reseau.measure_cross_near`,
    searching ``search_px``), returned in frame pixels."""
    import dataclasses

    c = measure_cross_near(window.pixels, u_nominal_px - window.u0, v_nominal_px - window.v0, arm_px, half_px,
                           search_px=search_px)
    return dataclasses.replace(c, u_px=c.u_px + window.u0, v_px=c.v_px + window.v0)


def cell_corners(x_mm: float, y_mm: float, nominal_mm: np.ndarray, pitch_mm: float) -> np.ndarray:
    """Indices of the (up to four) reseau crosses whose nominal positions (n, 2) mm are the corners of the
    lattice cell holding plate point (x, y)."""
    d = np.abs(np.asarray(nominal_mm) - [x_mm, y_mm])
    return np.nonzero((d[:, 0] <= pitch_mm) & (d[:, 1] <= pitch_mm))[0][:4]


def film_corrected_mm(target: TargetMeasurement, crosses: list, rows, cols, calibration: dict):
    """Calibrated plate coordinates of a target from its cell's measured crosses (``CrossFit`` list with
    their lattice ``rows``, ``cols``) and the reseau calibration {(row, col): (x, y, sigma) mm}: the bilinear
    correction (measure/film_correction.py) with the target's own centroid sigma propagated."""
    u = [c.u_px for c in crosses]
    v = [c.v_px for c in crosses]
    s = [math.hypot(c.sigma_u_px, c.sigma_v_px) / math.sqrt(2) for c in crosses]
    flag = [0 if c.ok else 1 for c in crosses]
    marks = marks_from_measurement(rows, cols, u, v, s, flag, calibration, name="reseau calibration")
    # a cross that failed to fit (a target's surround or a dark field over it): the affine of the other three
    method = "bilinear" if len(marks) == 4 else "local-affine"
    return correct_points([target.u_px], [target.v_px], marks, method, sigma_point_px=target.sigma_px)


def ideal_photo_mm(x_mm, y_mm, c: PlateCorrections) -> tuple[np.ndarray, np.ndarray]:
    """Ideal photo coordinates (mm) of calibrated plate coordinates (n,) mm (the module docstring's steps
    2-4)."""
    x, y = np.atleast_1d(np.asarray(x_mm, float)), np.atleast_1d(np.asarray(y_mm, float))
    x0, y0 = c.pp_mm
    if c.distortion_on:
        x, y = undistort_plate(x, y, np.asarray(c.distortion, float), c.f_mm, (x0, y0))
    # the aberration and refraction corrections work about the principal point
    xr, yr = x - x0, y - y0
    if c.aberration_on:
        xr, yr = aberration_correction_mm(xr, yr, c.f_mm, c.v_cam_m_s)
    if c.refraction_on:
        xr, yr = correct_plate_refraction(xr, yr, c.f_mm, c.R_cam_from_local, c.up_local, c.height_m,
                                          earth_radius_m=c.earth_radius_m)
    return xr + x0, yr + y0
