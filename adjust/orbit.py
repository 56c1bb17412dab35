"""Camera stations on a Keplerian arc (GOPSS eqs. 3.1-3.2) as adjustable, constrained parameters.

Elements ``(a_m, ex, ey, i_rad, raan_rad, u0_rad)`` with ``ex = e cos(omega)``, ``ey = e sin(omega)``
and ``u0 = omega + M0`` (the mean argument of latitude at the reference time): GOPSS's a, e, I,
Omega, omega and tau (``M0 = -n tau``) in the non-singular form, because a near-circular orbit
determines omega and M0 only through their sum (with the classical set the adjustment's normal
equations are near-singular and Gauss-Newton wanders along that direction).
``position_itrs(el, t)`` propagates two-body motion, rotates GCRS -> ITRS with the Earth
rotation angle at each time (the precession-nutation of the reference epoch is held over the few
seconds of a strip) and so gives the stations in the Earth-fixed frame of the ground points.
"""

from __future__ import annotations

import math

import numpy as np

from stellarframe.scenes.earth import GM_EARTH_M3_S2, OMEGA_EARTH_RAD_S
from stellarframe.scenes.platform import kepler_ab

__all__ = ["kepler_positions", "kepler_elements_at", "OrbitArc", "elements_from_state", "elements_covariance"]

def _solve_kepler(M, e):
    E = M + e * np.sin(M)
    for _ in range(30):
        dE = (E - e * np.sin(E) - M) / (1 - e * np.cos(E))
        E = E - dE
        if np.max(np.abs(dE)) < 1e-15:
            break
    return E


def kepler_positions(el, dt_s) -> np.ndarray:
    """GCRS positions (n, 3), m, at times dt_s (n,) after the reference epoch (GOPSS eq. 3.1-3.2)."""
    a, ex, ey, inc, raan, u0 = el
    e = math.hypot(ex, ey)
    argp = math.atan2(ey, ex)
    M0 = u0 - argp
    n = math.sqrt(GM_EARTH_M3_S2 / a**3)
    E = _solve_kepler(M0 + n * np.asarray(dt_s, float), e)
    AB = kepler_ab(a, e, inc, raan, argp)
    return (AB @ np.stack([np.cos(E) - e, np.sin(E)])).T


def kepler_elements_at(el, dt_s: float) -> tuple[float, float, float, float, float, float]:
    """The classical elements (a m, e, i, raan, argp, true anomaly rad) of the element set ``el`` (a, ex, ey,
    i, raan, u0) moved ``dt_s`` s along its Keplerian arc: the same ellipse and place as
    :func:`kepler_positions` (scenes/platform.py ``orbit_elements``' order, for a ``[platform]`` table)."""
    a, ex, ey, inc, raan, u0 = (float(x) for x in el)
    e = math.hypot(ex, ey)
    argp = math.atan2(ey, ex)
    E = float(_solve_kepler(u0 - argp + math.sqrt(GM_EARTH_M3_S2 / a**3) * float(dt_s), e))
    nu = 2 * math.atan2(math.sqrt(1 + e) * math.sin(E / 2), math.sqrt(1 - e) * math.cos(E / 2))
    return a, e, inc, raan, argp, nu


def elements_from_state(r, v) -> np.ndarray:
    """(a, ex, ey, i, raan, u0) of a GCRS state (m, m/s)."""
    r, v = np.asarray(r, float), np.asarray(v, float)
    mu = GM_EARTH_M3_S2
    h = np.cross(r, v)
    nvec = np.cross([0, 0, 1.0], h)
    evec = np.cross(v, h) / mu - r / np.linalg.norm(r)
    e = np.linalg.norm(evec)
    a = 1.0 / (2 / np.linalg.norm(r) - v @ v / mu)
    inc = math.acos(h[2] / np.linalg.norm(h))
    raan = math.atan2(nvec[1], nvec[0])
    argp = math.atan2(np.cross(nvec, evec) @ h / np.linalg.norm(h), nvec @ evec)
    nu = math.atan2(np.cross(evec, r) @ h / np.linalg.norm(h), evec @ r)
    E = 2 * math.atan2(math.sqrt(1 - e) * math.sin(nu / 2), math.sqrt(1 + e) * math.cos(nu / 2))
    M = E - e * math.sin(E)
    return np.array([a, e * math.cos(argp), e * math.sin(argp), inc, raan, argp + M])


class OrbitArc:
    """GCRS -> ITRS -> a local frame, for station positions of an element set."""

    def __init__(self, c2t_ref: np.ndarray, R_local_from_itrs: np.ndarray, origin_itrs: np.ndarray):
        self.c2t = np.asarray(c2t_ref, float)
        self.R = np.asarray(R_local_from_itrs, float)
        self.o = np.asarray(origin_itrs, float)

    def stations_local(self, el, dt_s) -> np.ndarray:
        p = kepler_positions(el, dt_s)
        th = OMEGA_EARTH_RAD_S * np.asarray(dt_s, float)
        c, s = np.cos(th), np.sin(th)
        q = p @ self.c2t.T
        # the Earth turns by theta during dt: ITRS(t) = R3(theta) ITRS(t_ref)
        x = c * q[:, 0] + s * q[:, 1]
        y = -s * q[:, 0] + c * q[:, 1]
        itrs = np.stack([x, y, q[:, 2]], axis=1)
        return (itrs - self.o) @ self.R.T


#: central-difference steps of the elements (a m, ex, ey, i, raan, u0 rad)
ELEMENT_STEPS = (1e-2, 1e-9, 1e-9, 1e-10, 1e-10, 1e-10)


def _state(el):
    """GCRS position and velocity at the epoch (velocity by a central difference of the arc)."""
    p = kepler_positions(el, np.array([-0.5, 0.0, 0.5]))
    return np.concatenate([p[1], (p[2] - p[0])])


def elements_covariance(el, sigma_position_m: float, sigma_velocity_m_s: float) -> np.ndarray:
    """The ephemeris prior on the elements (6, 6): position and velocity errors at the epoch, per axis,
    mapped through the inverse of d(state)/d(elements) (central differences)."""
    J = np.zeros((6, 6))
    for k, h in enumerate(ELEMENT_STEPS):
        d = np.zeros(6)
        d[k] = h
        J[:, k] = (_state(np.asarray(el) + d) - _state(np.asarray(el) - d)) / (2 * h)
    Ji = np.linalg.inv(J)
    cov = Ji @ np.diag([sigma_position_m**2] * 3 + [sigma_velocity_m_s**2] * 3) @ Ji.T
    return 0.5 * (cov + cov.T)
