"""Photogrammetric refraction correction for a satellite terrain camera: the closed formula.

GOPSS 3.2.2 (Schmid): ``r_p'' = 2.330 tan(180 deg - alpha - theta) rho'' W / H`` -- the angle at the
camera between the refracted ray and the chord to the ground point. 2.330 m is the integrated
refractivity ``int (n - 1) dh`` of the standard atmosphere, W a meteorological factor (1 for the
standard atmosphere), H the camera height in metres, alpha the nadir angle at the camera and
theta the central angle between the nadir and the ground point, so that 180 - alpha - theta is
the zenith distance of the camera seen from the ground. With theta = 0 it is the flat-Earth form
``K tan(alpha)``, K = 2.330 W / H (about 7.8 urad at 300 km).

This is the *operational* model (docs/conventions.md "Physics"): render/ and scenes/atmosphere.py hold the
ray-traced truth, and their difference is the residual refraction error of the error budget.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SCHMID_INTEGRATED_REFRACTIVITY_M", "schmid_refraction_rad", "refraction_displacement_mm"]

#: Schmid's constant: the standard atmosphere's integrated refractivity int (n - 1) dh, metres.
SCHMID_INTEGRATED_REFRACTIVITY_M = 2.330


def schmid_refraction_rad(nadir_angle_rad, height_m: float, *, earth_radius_m: float = 6_371_000.0,
                          W: float = 1.0, curved: bool = True) -> np.ndarray:
    """Refraction angle at the camera, rad, for ground points seen at ``nadir_angle_rad``.

    ``curved``: the zenith distance at the ground is alpha + theta (spherical Earth of radius
    ``earth_radius_m``, ground at height 0); otherwise alpha (flat Earth).
    """
    a = np.asarray(nadir_angle_rad, float)
    z = a
    if curved:
        # the straight line from radius R + H at nadir angle alpha meets radius R at zenith angle z:
        # R sin z = (R + H) sin alpha
        z = np.arcsin(np.clip((earth_radius_m + height_m) / earth_radius_m * np.sin(a), -1.0, 1.0))
    return SCHMID_INTEGRATED_REFRACTIVITY_M * W / height_m * np.tan(z)


def refraction_displacement_mm(r_mm, focal_length_mm: float, height_m: float, **kw) -> np.ndarray:
    """Radial image displacement (mm, outwards) of the refraction at radial distance ``r_mm`` from
    the nadir point of a vertical photograph: ``dr = f (1 + r^2 / f^2) r_p``. Subtract it to correct."""
    r = np.asarray(r_mm, float)
    alpha = np.arctan(r / focal_length_mm)
    return focal_length_mm * (1.0 + (r / focal_length_mm) ** 2) * schmid_refraction_rad(alpha, height_m, **kw)
