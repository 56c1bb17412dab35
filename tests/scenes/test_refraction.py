"""Astronomical refraction of a ground site against ERFA's observed-place code (eraAtioq)."""

import copy

import erfa
import numpy as np

from stellarframe.scenes.refraction import refract_towards_zenith, refraction_constants

MILLIARCSEC_RAD = np.pi / 180 / 3600 / 1000
REFRACTION_TOL_RAD = 1.0 * MILLIARCSEC_RAD  # docs/targets.md, Foundation: <= 1 mas at z <= 75 deg


def test_matches_erfa_atioq_up_to_75_degrees():
    phpa, tc, rh, wl_nm = 835.0, 10.0, 0.4, 550.0
    utc1, utc2 = erfa.dtf2d("UTC", 2026, 6, 1, 5, 0, 0.0)
    astrom = erfa.apio13(utc1, utc2, 0.0, np.radians(-105.0), np.radians(39.0), 1600.0, 0.0, 0.0,
                             phpa, tc, rh, wl_nm * 1e-3)
    refa, refb = refraction_constants(phpa, tc, rh, wl_nm)
    assert np.isclose(refa, astrom["refa"]) and np.isclose(refb, astrom["refb"])
    dry = copy.deepcopy(astrom)
    dry["refa"] = 0.0
    dry["refb"] = 0.0
    rng = np.random.default_rng(3)
    # CIRS places spread over the sky above the site
    ha = rng.uniform(-np.pi, np.pi, 4000)
    dec = rng.uniform(-0.6, 1.5, 4000)
    ri = (erfa.era00(utc1, utc2) + np.radians(-105.0) - ha) % (2 * np.pi)
    az0, zd0, *_ = erfa.atioq(ri, dec, dry)
    az1, zd1, *_ = erfa.atioq(ri, dec, astrom)
    ok = zd0 <= np.radians(75.0)
    # our model, in the horizon frame (zenith = +z), applied to the unrefracted direction
    p = np.stack([np.sin(zd0) * np.cos(az0), np.sin(zd0) * np.sin(az0), np.cos(zd0)], 1)
    q = refract_towards_zenith(p[ok], np.array([0.0, 0.0, 1.0]), refa, refb)
    zd_ours = np.arccos(np.clip(q[:, 2], -1, 1))
    az_ours = np.arctan2(q[:, 1], q[:, 0]) % (2 * np.pi)
    assert ok.sum() > 1000
    assert np.max(np.abs(zd_ours - zd1[ok])) <= REFRACTION_TOL_RAD
    daz = (az_ours - az1[ok] + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(daz * np.sin(zd1[ok]))) <= REFRACTION_TOL_RAD  # refraction is purely vertical
    # and it is the right size: ~ 48" at z = 45 deg for 835 hPa, 10 C
    at45 = np.abs(zd0[ok] - np.radians(45)) < np.radians(0.5)
    r45 = np.degrees(zd0[ok][at45] - zd_ours[at45]) * 3600
    assert np.all((r45 > 40) & (r45 < 55))
