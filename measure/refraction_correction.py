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

__all__ = ["SCHMID_INTEGRATED_REFRACTIVITY_M", "schmid_refraction_rad", "refraction_displacement_mm",
           "correct_plate_refraction"]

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


def correct_plate_refraction(x_mm, y_mm, focal_length_mm: float, R_cam_from_local, up_local, height_m: float,
                             **kw) -> tuple[np.ndarray, np.ndarray]:
    """Refraction-corrected plate coordinates (mm) of image points (x_mm, y_mm) of any photograph whose
    attitude is known: each apparent ray is turned towards the nadir by Schmid's r_p(alpha)
    (:func:`schmid_refraction_rad`, ``kw`` passed on) in the vertical plane through it.

    ``R_cam_from_local`` (3, 3) is the camera attitude (docs/conventions.md: x = f X / Z, y = -f Y / Z
    on the plate), ``up_local`` (3,) the unit vertical at the nadir, both in the same local axes.
    """
    f = focal_length_mm
    R = np.asarray(R_cam_from_local, float)
    up = np.asarray(up_local, float)
    mx, my = np.asarray(x_mm, float), np.asarray(y_mm, float)
    dl = np.c_[mx, -my, np.full_like(mx, f)] @ R  # camera -> local
    dl /= np.linalg.norm(dl, axis=1)[:, None]
    ca = -(dl @ up)
    alpha = np.arccos(np.clip(ca, -1, 1))
    rp = schmid_refraction_rad(alpha, height_m, **kw)
    tang = dl + ca[:, None] * up
    tang /= np.maximum(np.linalg.norm(tang, axis=1), 1e-300)[:, None]
    a2 = alpha - rp
    d2 = -np.cos(a2)[:, None] * up + np.sin(a2)[:, None] * tang
    c2 = d2 @ R.T
    return f * c2[:, 0] / c2[:, 2], -f * c2[:, 1] / c2[:, 2]
