"""The Earth, written once: WGS84 and IERS constants, geodetic <-> Earth-fixed (ERFA), the local
East-North-Up basis, and the Earth rotation angle's rate."""

from __future__ import annotations

import erfa
import numpy as np

__all__ = ["WGS84_A_M", "WGS84_F", "WGS84_B_M", "GM_EARTH_M3_S2", "OMEGA_EARTH_RAD_S", "ecef_from_geodetic",
           "geodetic_from_ecef", "enu_basis"]

#: WGS84 equatorial radius (semi-major axis) and flattening (ERFA's ``eform(1)``)
WGS84_A_M = 6_378_137.0
WGS84_F = 1.0 / 298.257223563
#: WGS84 polar radius, m
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
#: Earth's gravitational parameter (IERS Conventions 2010, Table 1.1), m^3/s^2
GM_EARTH_M3_S2 = 3.986004418e14
#: Earth's nominal rotation rate (IERS Conventions 2010, Table 1.1), rad/s
OMEGA_EARTH_RAD_S = 7.292115e-5


def ecef_from_geodetic(lat_rad, lon_rad, h_m) -> np.ndarray:
    """WGS84 geodetic -> ITRS (..., 3), m (ERFA ``gd2gc``)."""
    return np.asarray(erfa.gd2gc(1, np.asarray(lon_rad, float), np.asarray(lat_rad, float),
                                 np.asarray(h_m, float)))


def geodetic_from_ecef(xyz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ITRS (..., 3) m -> WGS84 (lat rad, lon rad, h m) (ERFA ``gc2gd``)."""
    lon, lat, h = erfa.gc2gd(1, np.asarray(xyz, float))
    return lat, lon, h


def enu_basis(lat_rad, lon_rad) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit East, North and Up vectors (..., 3), Earth-fixed axes, at latitude and longitude (rad):
    geodetic latitudes give the ellipsoid's normal as Up, geocentric ones the radial."""
    la = np.asarray(lat_rad, float)
    lo = np.asarray(lon_rad, float)
    east = np.stack([-np.sin(lo), np.cos(lo), np.zeros_like(lo)], axis=-1)
    north = np.stack([-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)], axis=-1)
    up = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], axis=-1)
    return east, north, up
