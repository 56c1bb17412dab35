"""Observer state: where the camera is and how fast it moves (BCRS/GCRS axes, SI units).

- Earth: barycentric and heliocentric position/velocity from ERFA ``epv00`` (TDB ~ TT).
- Ground site: ``erfa.pvtob`` (CIRS), rotated to GCRS with ``erfa.c2i06a`` (polar motion and
  DUT1 neglected, see :mod:`.timescales`).
- Orbit: a Keplerian osculating ellipse, GOPSS eq. (3.1)-(3.2), in GCRS axes.
- Inertial: a velocity given directly (``velocity_km_s``), GCRS axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import erfa
import numpy as np

from .earth import GM_EARTH_M3_S2, WGS84_A_M, enu_basis
from .rotations import R3
from .timescales import Epoch

__all__ = ["ObserverState", "earth_state", "kepler_ab", "kepler_state", "site_state", "orbit_elements", "orbit_state"]



@dataclass(frozen=True)
class ObserverState:
    """The observer at the epoch.

    Attributes
    ----------
    position_bary_au : ndarray (3,)
        Barycentric position, au (for parallax).
    velocity_bary_m_s : ndarray (3,)
        Barycentric velocity, m/s (for aberration).
    sun_to_observer_au : ndarray (3,)
        Heliocentric position of the observer, au (for light deflection).
    zenith_gcrs : ndarray (3,) or None
        Geodetic zenith of a ground site in GCRS axes (for refraction); None off the ground.
    platform_velocity_m_s : ndarray (3,)
        Velocity relative to the geocentre, m/s.
    """

    position_bary_au: np.ndarray
    velocity_bary_m_s: np.ndarray
    sun_to_observer_au: np.ndarray
    zenith_gcrs: np.ndarray | None
    platform_velocity_m_s: np.ndarray


def _pv_array(pv) -> np.ndarray:
    """ERFA's structured pv-vector -> float array (2, 3): position, velocity."""
    return np.array([pv["p"], pv["v"]], dtype=float)


def earth_state(epoch: Epoch):
    """(pvh, pvb) of the Earth from ``erfa.epv00``: heliocentric, barycentric; au and au/day."""
    pvh, pvb = erfa.epv00(epoch.tdb1, epoch.tdb2)
    return _pv_array(pvh), _pv_array(pvb)


def kepler_ab(a_m: float, e: float, i_rad: float, raan_rad: float, argp_rad: float) -> np.ndarray:
    """GOPSS eq. (3.1)'s matrix [[A, B]] = a R(Omega, I) R(omega) diag(1, sqrt(1 - e^2)), (3, 2) m: the
    position on the ellipse is [[A, B]] [cos E - e, sin E] for eccentric anomaly E."""
    cO, sO = math.cos(raan_rad), math.sin(raan_rad)
    cI, sI = math.cos(i_rad), math.sin(i_rad)
    cw, sw = math.cos(argp_rad), math.sin(argp_rad)
    left = np.array([[cO, -cI * sO], [sO, cI * cO], [0.0, sI]])
    mid = np.array([[cw, -sw], [sw, cw]])
    return a_m * left @ mid @ np.diag([1.0, math.sqrt(1 - e * e)])


def kepler_state(a_m: float, e: float, i_rad: float, raan_rad: float, argp_rad: float,
                 true_anomaly_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Geocentric position (m) and velocity (m/s) on a Keplerian ellipse, GOPSS eq. (3.1)-(3.2).

    ``[X0, Y0, Z0] = [[Ax, Bx], [Ay, By], [Az, Bz]] [cos E - e, sin E]`` with
    ``[[A, B]] = a R(Omega, I) R(omega) diag(1, sqrt(1 - e^2))``; the velocity is its time
    derivative with dE/dt = n / (1 - e cos E), n = sqrt(GM / a^3).
    """
    if not 0 <= e < 1:
        raise ValueError("eccentricity must be in [0, 1)")
    AB = kepler_ab(a_m, e, i_rad, raan_rad, argp_rad)
    nu = true_anomaly_rad
    E = 2 * np.arctan2(np.sqrt(1 - e) * np.sin(nu / 2), np.sqrt(1 + e) * np.cos(nu / 2))
    n = np.sqrt(GM_EARTH_M3_S2 / a_m**3)
    Edot = n / (1 - e * np.cos(E))
    r = AB @ np.array([np.cos(E) - e, np.sin(E)])
    v = AB @ np.array([-np.sin(E), np.cos(E)]) * Edot
    return r, v


def orbit_elements(platform) -> tuple[float, float, float, float, float, float]:
    """The Keplerian elements of a ``[platform]`` table of kind "orbit", read one way for every stage:
    (a_m, e, i_rad, raan_rad, argp_rad, true_anomaly_rad). ``altitude_km`` gives the semi-major axis as
    the equatorial radius plus that height (a circular orbit unless ``e`` is given); ``a_km`` gives it
    directly."""
    p = platform
    a_m = p.a_km * 1e3 if p.a_km is not None else WGS84_A_M + p.altitude_km * 1e3
    return (a_m, p.e, math.radians(p.i_deg), math.radians(p.raan_deg), math.radians(p.argp_deg),
            math.radians(p.true_anomaly_deg))


def orbit_state(platform) -> tuple[np.ndarray, np.ndarray]:
    """Geocentric position (m) and velocity (m/s), GCRS axes, of a ``[platform]`` of kind "orbit"
    (:func:`orbit_elements`, GOPSS eqs. 3.1-3.2 by :func:`kepler_state`)."""
    return kepler_state(*orbit_elements(platform))


def site_state(epoch: Epoch, latitude_deg: float, longitude_deg: float, height_m: float):
    """Geocentric position (m), velocity (m/s) and geodetic zenith of a ground site, GCRS axes."""
    theta = erfa.era00(epoch.utc1, epoch.utc2)  # UT1 ~ UTC
    pv = erfa.pvtob(np.radians(longitude_deg), np.radians(latitude_deg), height_m, 0.0, 0.0, 0.0, theta)
    pv = _pv_array(pv)
    c2i = erfa.c2i06a(epoch.tt1, epoch.tt2)  # GCRS -> CIRS
    i2c = c2i.T
    lat, lon = np.radians(latitude_deg), np.radians(longitude_deg)
    n_itrs = enu_basis(lat, lon)[2]
    # ITRS -> CIRS is a rotation by the Earth rotation angle about z (polar motion neglected)
    n_cirs = R3(-theta) @ n_itrs
    return i2c @ pv[0], i2c @ pv[1], i2c @ n_cirs
