"""Stellar aberration (relativistic) and solar light deflection: the truth model.

The formula is ERFA's ``eraAb`` (itself IERS Conventions / Klioner 2003): with ``p`` the natural
direction, ``v`` the observer's barycentric velocity in units of c, ``bm1 = sqrt(1 - |v|^2)`` and
``s`` the Sun-observer distance (au),

    p' ~ bm1 p + (1 + p.v / (1 + bm1)) v + (SRS / s) (v - (p.v) p),   normalised.

It is written here (not only called from ERFA) so that the renderer's Dr.Jit sensor can use the
identical expression; ``erfa.ab`` is the test oracle.
"""

from __future__ import annotations

import numpy as np

from .units import SPEED_OF_LIGHT_M_S

from .kernels import aberrate_xyz

__all__ = ["aberrate", "SCHWARZSCHILD_RADIUS_SUN_AU", "AU_M", "DAY_S"]

#: Schwarzschild radius of the Sun in au (ERFA_SRS).
SCHWARZSCHILD_RADIUS_SUN_AU = 1.97412574336e-8
#: Astronomical unit in metres (IAU 2012 B2).
AU_M = 149_597_870_700.0
DAY_S = 86_400.0


def aberrate(p_natural, v_obs_m_s, sun_distance_au: float) -> np.ndarray:
    """Apply relativistic stellar aberration.

    Parameters
    ----------
    p_natural : array_like, shape (N, 3) or (3,)
        Unit vectors of the natural (geometric, deflected) directions, BCRS axes.
    v_obs_m_s : array_like, shape (3,)
        Observer's barycentric velocity in m/s (Earth's plus the platform's; the Galilean sum is
        good to |v1||v2|/c^2 ~ 0.5 mas for a spacecraft, see docs/conventions.md).
    sun_distance_au : float
        Distance Sun-observer in au (enters the tiny gravitational term).

    Returns
    -------
    ndarray, same shape as ``p_natural``
        Unit vectors of the apparent (proper) directions.
    """
    p = np.asarray(p_natural, float)
    v = np.asarray(v_obs_m_s, float) / SPEED_OF_LIGHT_M_S
    if float(v @ v) >= 1.0:
        raise ValueError("observer speed must be below the speed of light")
    w2 = SCHWARZSCHILD_RADIUS_SUN_AU / float(sun_distance_au)
    q = aberrate_xyz(p[..., 0], p[..., 1], p[..., 2], tuple(v), w2, np)
    return np.stack(q, axis=-1)
