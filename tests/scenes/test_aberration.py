"""Relativistic aberration against ERFA, and GOPSS 3.2.4's image-shift check."""

import erfa
import numpy as np

from stellarframe.scenes.aberration import aberrate
from stellarframe.scenes.units import SPEED_OF_LIGHT_M_S

MICROARCSEC = np.pi / 180 / 3600 * 1e-6
ABERRATION_TOL_RAD = 1.0 * MICROARCSEC  # docs/targets.md, Foundation: <= 1 microarcsecond


def test_matches_erfa_ab_for_random_directions_and_velocities():
    rng = np.random.default_rng(7)
    for _ in range(50):
        p = rng.normal(size=(100, 3))
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        v = rng.normal(size=3)
        v *= rng.uniform(0, 45_000) / np.linalg.norm(v)  # up to Earth + a fast spacecraft
        s = rng.uniform(0.9, 1.1)
        vc = v / SPEED_OF_LIGHT_M_S
        ref = erfa.ab(p, vc, s, np.sqrt(1 - vc @ vc))
        ours = aberrate(p, v, s)
        ang = np.arctan2(np.linalg.norm(np.cross(ours, ref), axis=1), np.sum(ours * ref, axis=1))
        assert ang.max() <= ABERRATION_TOL_RAD


def test_gopss_3_2_4_image_shift():
    """GOPSS 3.2.4: v = 7 km/s, r = 200 mm: delta = v r / C ~ 0.234e-4 r ~ 5 um (C = 299,696 km/s).

    GOPSS's Delta = S_i A with A = (v/C) sin(theta) and sin(theta) = r / S_i: the velocity along the
    ray bundle's axis. We image a point at r = 200 mm with f = 304.8 mm (the 12-inch lens) through
    the rigorous aberration with the velocity along the axis and measure the displacement
    perpendicular to the ray at the distance S_i, which is GOPSS's Delta.
    """
    f_mm, r_mm, v_m_s = 304.8, 200.0, 7000.0
    d = np.array([[r_mm, 0.0, f_mm]]) / np.hypot(r_mm, f_mm)
    S = np.hypot(r_mm, f_mm)
    dp = aberrate(d, np.array([0.0, 0.0, v_m_s]), 1.0)
    angle = np.arccos(np.clip(np.sum(d * dp), -1, 1))
    delta_um = S * angle * 1e3
    gopss_um = 0.234e-4 * r_mm * 1e3  # their 0.234e-4 r (C = 299,696 km/s)
    assert abs(delta_um - gopss_um) / gopss_um < 0.005  # their rounding of v/C to 3 digits
    assert 4.5 < delta_um < 5.0  # "about 5 um"
    # the shift on the film itself is larger by 1/cos(field angle) (GOPSS neglects it)
    x_new = f_mm * dp[0, 0] / dp[0, 2]
    assert 5.0 < abs(x_new - r_mm) * 1e3 < 6.0
