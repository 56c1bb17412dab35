"""Real star fields (tests/data/real/starfields, 13 JPEGs with astrometry.net solutions): identify and
solve with no prior (docs/targets.md, Centroids and identification): boresight within 30" for at least 11
of 13, each with its covariance."""

import csv

import erfa
import numpy as np
import pytest

from ..conftest import real_data

pytestmark = [pytest.mark.slow, pytest.mark.real_data]

#: docs/targets.md, Centroids and identification: 30" on the boresight, for >= 11 of the 13 images. The reference solutions
#: are two solvers agreeing (a few arcsec systematic); 30" is 0.4 px on the 10-degree, 512-px frames.
BORESIGHT_TOL_ARCSEC = 30.0
MIN_WITHIN = 11
#: roll (position angle of north) of the references vs ours, where both are good
ROLL_TOL_DEG = 0.3


@pytest.fixture(scope="module")
def solutions():
    from stellarframe.measure.lost_in_space import solver_database
    from stellarframe.scenes.catalog import load_hipparcos
    from stellarframe.pipeline.solve import solve_image

    db, cat = solver_database(), load_hipparcos()
    d = real_data("starfields")
    rows = list(csv.DictReader(open(d / "solutions.csv")))
    out = []
    for r in rows:
        rec, table = solve_image(d / r["file"], float(r["fov_h_deg"]), db=db, catalogue=cat)
        out.append((r, rec, table))
    return out


def test_boresights_match_the_reference_solutions(solutions):
    within = 0
    for r, rec, _ in solutions:
        sep = np.degrees(erfa.seps(*np.radians([rec["ra_deg"], rec["dec_deg"], float(r["ra_deg"]), float(r["dec_deg"])]))) * 3600
        within += sep <= BORESIGHT_TOL_ARCSEC
        d_roll = (rec["roll_deg"] - float(r["roll_deg"]) + 180) % 360 - 180
        assert abs(d_roll) < ROLL_TOL_DEG, (r["file"], rec["roll_deg"], r["roll_deg"])
        assert abs(rec["fov_h_deg"] - float(r["fov_h_deg"])) / float(r["fov_h_deg"]) < 0.01
    assert within >= MIN_WITHIN, within


def test_each_solution_has_covariance_and_stars(solutions):
    for r, rec, table in solutions:
        assert rec["n_stars"] >= 20, r["file"]
        c = np.array(rec["covariance_euler_rad2"])
        assert np.all(np.isfinite(c)) and np.all(np.linalg.eigvalsh(c) > 0)
        assert 0 < rec["sigma_arcsec"]["boresight"] < 10
        assert sum(1 for i in table.id if i) == rec["n_stars"]


def test_solve_command_writes_products(tmp_path, capsys):
    from stellarframe.pipeline.cli import main

    d = real_data("starfields")
    out = tmp_path / "o"
    assert main(["solve", str(d / "jan1_g90_e50ms.jpg"), "--fov-deg", "10.95", "--out", str(out)]) == 0
    assert (out / "stars.csv").is_file() and (out / "solution.json").is_file()
    assert main(["solve", str(d / "jan1_g90_e50ms.jpg"), "--fov-deg", "0.1"]) == 2
    assert "--fov-deg" in capsys.readouterr().err


def test_the_plate_model_verdict_and_a_sigma_that_includes_the_misfit(solutions):
    """Each solution says whether the plate model passes its chi-square test; a rejected model's misfit
    widens the stated sigma by m0, a passing one never narrows it."""
    rejected = 0
    for r, rec, _ in solutions:
        pm = rec["plate_model"]
        assert pm["rejected"] == (pm["pvalue"] < pm["alpha"]), r["file"]
        prior = pm["sigma_boresight_a_priori_arcsec"]
        assert rec["sigma_arcsec"]["boresight"] == pytest.approx(prior * max(1.0, pm["m0"]), rel=1e-6), r["file"]
        rejected += pm["rejected"]
    # JPEG star fields with seeing: the simple plate model cannot be right on all of them
    assert rejected >= 1
