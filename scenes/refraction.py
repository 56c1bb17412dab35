"""Astronomical refraction for a ground site (truth model for stellar calibration from the ground).

The refraction constants A, B (``R = A tan z + B tan^3 z``, z the observed zenith distance) come
from ``erfa.refco`` (pressure, temperature, humidity, wavelength). The displacement applied to a
topocentric direction of *unrefracted* zenith distance z uses ERFA's inversion of that formula
(``eraAtioq``)::

    dz = (A + B tan^2 z) tan z / (1 + (A + 3 B tan^2 z) / cos^2 z),

towards the zenith, in the vertical plane. ``erfa.atioq`` is the test oracle.
"""

from __future__ import annotations

import erfa
import numpy as np

from .kernels import refract_xyz

__all__ = ["refraction_constants", "refract_towards_zenith"]



def refraction_constants(pressure_hpa: float, temperature_c: float, relative_humidity: float,
                         wavelength_nm: float) -> tuple[float, float]:
    """A and B (rad) of the two-term refraction model, from ``erfa.refco``."""
    a, b = erfa.refco(pressure_hpa, temperature_c, relative_humidity, wavelength_nm * 1e-3)
    return float(a), float(b)


def refract_towards_zenith(p, zenith, refa: float, refb: float) -> np.ndarray:
    """Move unit vectors ``p`` (N, 3) towards the unit ``zenith`` (3,) by the refraction angle.

    Returns unit vectors of the observed (refracted) directions, shape (N, 3). Directions below
    the horizon are left as they are (a camera on the ground does not see them).
    """
    p = np.asarray(p, float)
    zen = np.asarray(zenith, float)
    zen = zen / np.linalg.norm(zen)
    q = refract_xyz(p[..., 0], p[..., 1], p[..., 2], tuple(zen), refa, refb, np)
    return np.stack(q, axis=-1)
