"""Hipparcos 2 loading, proper motion against erfa.pmsafe, cone search and photometry."""

import time

import erfa
import numpy as np
import pytest

from stellarframe.scenes.catalog import load_hipparcos
from stellarframe.scenes.units import RAD_PER_MAS
from stellarframe.scenes.photometry import expected_electrons
from stellarframe.scenes.timescales import parse_epoch_utc

MICROARCSEC_RAD = RAD_PER_MAS * 1e-3
PM_TOL_RAD = 1.0 * MICROARCSEC_RAD  # docs/targets.md, Foundation: <= 1 microarcsecond


def test_all_stars_load_and_the_cache_is_fast(tmp_path, monkeypatch):
    monkeypatch.setenv("STELLARFRAME_CACHE", str(tmp_path))
    cold = load_hipparcos()
    assert len(cold) == 117_955
    assert list(tmp_path.glob("hip2-*.npz")), "the binary cache was not written"
    t0 = time.perf_counter()
    warm = load_hipparcos()
    assert time.perf_counter() - t0 < 0.5
    assert np.array_equal(warm.columns["ra_rad"], cold.columns["ra_rad"])
    # spot check against the ReadMe of I/311: HIP 1 has Hp = 9.2043
    assert warm.columns["hp_mag"][0] == pytest.approx(9.2043)


def test_a_corrupt_cache_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("STELLARFRAME_CACHE", str(tmp_path))
    load_hipparcos()
    f = next(tmp_path.glob("hip2-*.npz"))
    f.write_bytes(b"garbage")
    assert len(load_hipparcos()) == 117_955


def test_proper_motion_matches_pmsafe(catalog):
    # Barnard's star (10.4"/yr), Kapteyn's star, 61 Cyg A and some ordinary stars
    hips = [87937, 24186, 104214, 1, 2, 3, 32349, 91262]
    epoch = parse_epoch_utc("2026-06-01T00:00:00")
    got = catalog.by_hip(hips, epoch)
    rows = [int(np.nonzero(catalog.hip == h)[0][0]) for h in hips]
    c = catalog.columns
    dec0 = c["dec_rad"][rows]
    ra, dec, *_ = erfa.pmsafe(c["ra_rad"][rows], dec0, c["pmra_mas_yr"][rows] * RAD_PER_MAS / np.cos(dec0),
                              c["pmdec_mas_yr"][rows] * RAD_PER_MAS, c["plx_mas"][rows] / 1000.0, 0.0,
                              2448349.0625, 0.0, epoch.tt1, epoch.tt2)
    sep = erfa.seps(got.ra_rad, got.dec_rad, ra, dec)
    assert np.max(sep) <= PM_TOL_RAD
    # and the motion is really there: Barnard's star moved ~6 arcmin since J1991.25
    moved = erfa.seps(got.ra_rad[0], got.dec_rad[0], c["ra_rad"][rows[0]], c["dec_rad"][rows[0]])
    assert 5.5 * 60 < moved / RAD_PER_MAS / 1000 < 6.5 * 60


def test_cone_search_equals_brute_force(catalog):
    epoch = parse_epoch_utc("2026-06-01T00:00:00")
    centre = np.array([0.3, -0.5, 0.8]); centre /= np.linalg.norm(centre)
    r = np.radians(8.0)
    got = catalog.cone(centre, r, epoch, 8.0)
    allstars = catalog.by_hip(catalog.hip[catalog.columns["hp_mag"] <= 8.0], epoch)
    brute = set(allstars.hip[allstars.unit @ centre >= np.cos(r)])
    assert set(got.hip) == brute and len(brute) > 100


def test_unknown_hip_is_a_data_error(catalog):
    from stellarframe.scenes.errors import DataError

    with pytest.raises(DataError, match="HIP 999999"):
        catalog.by_hip([999999], parse_epoch_utc("2026-01-01T00:00:00"))


def test_photometry_zero_point_and_slope():
    # 1 m^2 collecting area, 1 s, QE 1: a magnitude-0 star gives the zero point itself
    d_mm = 2000 / np.sqrt(np.pi)
    n0 = expected_electrons(0.0, aperture_mm=d_mm, exposure_s=1.0, quantum_efficiency=1.0)
    assert n0 == pytest.approx(8.4e9, rel=1e-12)
    n5 = expected_electrons(5.0, aperture_mm=d_mm, exposure_s=1.0, quantum_efficiency=1.0)
    assert n0 / n5 == pytest.approx(100.0, rel=1e-12)  # 5 magnitudes = a factor 100 (Pogson)
