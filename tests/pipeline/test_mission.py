"""The GOPSS system from pixels (scenes/mission.py, pipeline/mission.py, ``stellarframe mission``).

- The mission's truth is one consistent world: every exposure's camera on the team's Keplerian arc, one
  ground under every frame, the stellar cameras turned from the terrain camera by their mounts.
- One flight from rendered pixels locates its landmarks within their predicted sigmas, and every measured
  point and cross agrees with the truth it never read.
- The campaign's tests can fail: they pass on draws with the stated sigmas and flag a bias and a wrong sigma.
- Bad input: one line, exit 2.
"""

from __future__ import annotations

import json
import math

import erfa
import numpy as np
import pytest

from stellarframe.adjust.orbit import OrbitArc, elements_covariance, elements_from_state
from stellarframe.pipeline.cli import main
from stellarframe.pipeline.mission_campaign import CALIBRATION_PARAMETERS, COORDS, summarise_rows
from stellarframe.scenes.loader import load_scene
from stellarframe.scenes.mission import mission_truth
from stellarframe.scenes.platform import orbit_state
from stellarframe.scenes.rotations import R_cam_from_icrs_qian
from stellarframe.scenes.streams import stream
from stellarframe.scenes.terrain_frame import landmarks_at
from stellarframe.scenes.timescales import parse_epoch_utc

from ..conftest import SCENES

MISSION = SCENES / "gopss-mission.toml"
#: every exposure's camera lies on the two-body arc the adjustment models (GOPSS eqs. 3.1-3.2) to this
#: (the renderer's own ERFA rotation at each epoch against the arc's Earth rotation rate: ~1e-4 m)
ARC_TOL_M = 0.01
#: the stellar scenes' attitude (degrees in TOML, to 1e-12) reproduces mount x terrain attitude to this
ATTITUDE_TOL_RAD = 1e-9
#: a flight's landmark errors lie within this many predicted sigmas (0.6 % false alarms over 15 coordinates)
Z_MAX = 3.5
#: a cross measured on the 50 um scan, against its true scan position
CROSS_TOL_PX = 0.3
#: the fresh interpreter's solution against this process's, in the solution's sigmas: alone, the two agree to the
#: last bit; after other tests in the same process (libraries' thread pools and caches set by them) the last bits
#: of the measurements move the adjusted landmarks by up to 3e-6 sigma (3 cm on 11 m, seen once); a stage that
#: read the truth would move them by about a sigma
FRESH_PROCESS_TOL_SIGMA = 1e-4
#: the team's orbit from the true elements against the orbit flown, both Keplerian (the exposures' epochs are
#: rounded to the microsecond: 7.7 mm at 7.7 km/s)
TEAM_ORBIT_TOL_M = 0.01
TEAM_ORBIT_TOL_M_S = 1e-5
#: a whitened draw against its stream's unit normal: the mounts come back through a rotation matrix and SciPy's
#: rotation vector (~1e-10 of a 2" draw), the camera constants through mm sums (~1e-9 of a 5 um draw)
DRAW_TOL = 1e-6


@pytest.fixture(scope="module")
def truth():
    return mission_truth(load_scene(MISSION))


def test_exposures_lie_on_one_arc(truth):
    mid = truth.exposures[1]
    g = mid.frame.camera.geom
    ep = parse_epoch_utc(mid.terrain.scene.epoch_utc)
    arc = OrbitArc(erfa.c2t06a(ep.tt1, ep.tt2, ep.utc1, ep.utc2, 0.0, 0.0), g.R_local_from_ecef, g.origin_ecef_m)
    el = elements_from_state(*orbit_state(mid.terrain.platform))
    st = arc.stations_local(el, np.array([e.dt_s for e in truth.exposures]))
    for e, s in zip(truth.exposures, st):
        ge = e.frame.camera.geom
        assert np.linalg.norm(g.ecef_from_local(s) - ge.ecef_from_local(ge.camera_local_m)) < ARC_TOL_M
    assert truth.exposures[0].dt_s < 0 < truth.exposures[2].dt_s


def test_one_ground_and_landmarks_seen_by_every_frame(truth):
    lat, lon = truth.exposures[0].frame.landmarks.lat_deg, truth.exposures[0].frame.landmarks.lon_deg
    heights = []
    for e in truth.exposures:
        fr = e.frame
        heights.append(landmarks_at(fr.scene, fr.camera, fr.source, lat, lon, truth.landmark_ids).h_m)
        u, v, _ = fr.camera.project(fr.landmarks.local_m)
        c = fr.scene.camera
        assert np.all((u > 0) & (u < c.width_px - 1) & (v > 0) & (v < c.height_px - 1))
    # the same DEM nodes under every exposure: the same target heights, to the metre's last bit
    assert np.ptp(np.array(heights), axis=0).max() < 1e-6
    assert len(truth.landmark_ids) == truth.scene.adjustment.landmarks


def test_stellar_cameras_follow_their_mounts(truth):
    for e in truth.exposures:
        for sc, N in zip(e.stellar, truth.mounts_true):
            a = sc.attitude
            R = R_cam_from_icrs_qian(*np.radians([a.ra_deg, a.dec_deg, a.swing_deg]))
            assert np.abs(R - N @ e.R_terrain_from_gcrs).max() < ATTITUDE_TOL_RAD
            assert sc.scene.epoch_utc == e.terrain.scene.epoch_utc
    # the true mounts differ from the calibrated ones by the calibration error (2" per axis)
    d = [math.degrees(math.acos((np.trace(T @ N.T) - 1) / 2)) * 3600 for T, N in zip(truth.mounts_true, truth.mounts_nominal)]
    assert all(0.01 < x < 15 for x in d)


def test_the_stellar_frames_team_knows_the_ephemeris_not_the_orbit(truth):
    """A stellar frame's aberration and parallax corrections use the orbit the team's ephemeris gives
    (pipeline/mission.py ``with_team_orbit``): from the true elements it is the orbit flown at every exposure;
    from a draw of the ephemeris' errors it is off by those errors, not by zero."""
    from stellarframe.pipeline.mission import with_team_orbit

    mid = truth.exposures[len(truth.exposures) // 2]
    el_true = elements_from_state(*orbit_state(mid.terrain.platform))
    a = truth.scene.adjustment
    el_off = np.random.default_rng(3).multivariate_normal(
        el_true, elements_covariance(el_true, a.sigma_orbit_position_m, a.sigma_orbit_velocity_m_s))
    for e in truth.exposures:
        for sc in e.stellar:
            r0, v0 = orbit_state(sc.platform)
            r1, v1 = orbit_state(with_team_orbit(sc, el_true, e.dt_s - mid.dt_s).platform)
            assert np.linalg.norm(r1 - r0) < TEAM_ORBIT_TOL_M and np.linalg.norm(v1 - v0) < TEAM_ORBIT_TOL_M_S
            r2, v2 = orbit_state(with_team_orbit(sc, el_off, e.dt_s - mid.dt_s).platform)
            assert 10 * TEAM_ORBIT_TOL_M < np.linalg.norm(r2 - r0) < 10 * a.sigma_orbit_position_m
            assert 10 * TEAM_ORBIT_TOL_M_S < np.linalg.norm(v2 - v0) < 10 * a.sigma_orbit_velocity_m_s


#: the measuring stage run in a fresh interpreter from the products on disk, with every source of the truth
#: (the mission's, the frames', the renderers') replaced by a function that fails: the proof that it reads none
_MEASURE_WITHOUT_TRUTH = """
import json, sys
import numpy as np

def refuse(*args, **kwargs):
    raise AssertionError("the measuring stage asked for the truth")

import stellarframe.scenes.mission as sm
import stellarframe.scenes.terrain_frame as tf
import stellarframe.render.stars as rs
import stellarframe.render.terrain_windows as tw
import stellarframe.pipeline.mission as pm
for mod, names in ((sm, ("mission_truth", "calibration_star_scene")), (tf, ("terrain_frame",)),
                   (rs, ("render_star_field",)), (tw, ("render_window",)),
                   (pm, ("mission_truth", "render_star_field", "render_window", "acquire", "score"))):
    for n in names:
        setattr(mod, n, refuse)
from stellarframe.pipeline.mission_products import read_products
from stellarframe.scenes.catalog import load_hipparcos
m = pm.measure_and_adjust(read_products(sys.argv[1]), load_hipparcos(), float(sys.argv[2]))
json.dump({"points": m.solution.points.tolist(), "x": m.solution.x_global.tolist()}, open(sys.argv[3], "w"))
"""


@pytest.mark.mitsuba
@pytest.mark.slow
def test_one_flight_from_pixels_measured_where_the_truth_never_was(tmp_path):
    import subprocess
    import sys

    from stellarframe.pipeline.mission import acquire, measure_and_adjust, score, systematic_sigma_um
    from stellarframe.pipeline.mission_products import read_products, write_products
    from stellarframe.scenes.catalog import load_hipparcos

    scene = load_scene(MISSION)
    sigma_sys, budget = systematic_sigma_um(scene)
    cat = load_hipparcos()
    products, truth, extras = acquire(scene, cat)
    write_products(tmp_path / "products", products)
    # the measuring stage gets the products only (here from disk; in the subprocess below, with the truth's
    # sources disabled)
    measured = measure_and_adjust(read_products(tmp_path / "products"), cat, sigma_sys)
    # the design the adjustment ran on holds no truth: its true fields are NaN, yet the solution is finite
    d = measured.design
    assert np.isnan(d.points_true).all() and np.isnan(d.angles_true).all() and np.isnan(d.elements_true).all()
    assert np.isfinite(measured.solution.points).all()
    out = tmp_path / "measured.json"
    r = subprocess.run([sys.executable, "-c", _MEASURE_WITHOUT_TRUTH, str(tmp_path / "products"), repr(sigma_sys),
                        str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    fresh = json.loads(out.read_text())
    sig_pts = np.sqrt(np.einsum("pii->pi", measured.solution.cov_points))
    sig_x = np.sqrt(np.diag(measured.solution.cov_global))
    assert np.max(np.abs(np.array(fresh["points"]) - measured.solution.points) / sig_pts) < FRESH_PROCESS_TOL_SIGMA
    assert np.max(np.abs(np.array(fresh["x"]) - measured.solution.x_global) / sig_x) < FRESH_PROCESS_TOL_SIGMA
    # the command a team runs on its own products: the same solution, and no truth or error in what it writes
    from stellarframe.pipeline.cli import main
    from stellarframe.scenes.tables import read_csv

    assert main(["mission", "--from-products", str(tmp_path / "products"), "--out", str(tmp_path / "team")]) == 0
    lm = read_csv(tmp_path / "team" / "landmarks.csv")
    g = measured.design.meta["geometry"]
    np.testing.assert_allclose(np.c_[lm["x_m"], lm["y_m"], lm["z_m"]].astype(float),
                               g.ecef_from_local(measured.solution.points), rtol=0, atol=1e-6)
    assert not [c for c in lm if "error" in c or "true" in c]
    team_text = (tmp_path / "team" / "solution.json").read_text()
    assert '"knowledge": "instrument team"' in team_text
    assert "error" not in team_text and "truth" not in team_text and "NaN" not in team_text
    # scoring: the landmarks within their predicted sigmas, every cross near its true place
    run = score(measured, products, truth, extras, budget)
    rec, c = run.record, run.landmarks
    assert rec["knowledge"] == "instrument team"
    assert rec["observations"] == 3 * len(c["id"])  # every target measured on every frame
    # Baarda's data snooping on the measured photo coordinates: nothing misread on this flight, every coordinate
    # tested (adjust/data_snooping.py; tests/adjust/test_data_snooping.py finds a blunder)
    ds = rec["data_snooping"]
    assert ds["rejected"] == [] and ds["stopped"] == "" and 0 < ds["max_abs_w"] < ds["critical_w"]
    assert ds["tested_coordinates"] == 2 * rec["observations"]
    assert json.loads(team_text)["data_snooping"]["max_abs_w"] == ds["max_abs_w"]
    assert rec["chi2_pvalue"] > 1e-3
    for k in ("along", "cross", "up"):
        z = np.asarray(c[f"error_{k}_m"], float) / np.asarray(c[f"sigma_{k}_m"], float)
        assert np.all(np.abs(z) < Z_MAX), (k, z)
    for x in rec["crosses"]:
        assert x["ok"] and max(abs(e) for e in x["error_px"]) < CROSS_TOL_PX
    # the photogrammetric share's drawn parts (pipeline/drawn_parts.py): parts of it, never more than the share
    # together, and the share's rest within its own sigma
    for o in rec["orientation"]:
        sh, dp = o["single_model"]["photogrammetric"], o["drawn_parts"]
        assert set(dp) == {"reseau", "camera"}
        for a in ("omega", "phi", "kappa"):
            s_d2 = sum(v["sigma"][a] ** 2 for v in dp.values())
            assert all(v["sigma"][a] > 0 for v in dp.values()) and s_d2 <= sh["sigma"][a] ** 2 * (1 + ADDITIVITY_REL)
            rest = sh["error"][a] - sum(v["error"][a] for v in dp.values())
            assert abs(rest) < Z_MAX * math.sqrt(sh["sigma"][a] ** 2 - s_d2), (o["frame"], a)
    for k in ("along", "cross", "up"):
        s_g = np.asarray(c[f"photogrammetric_sigma_{k}_m"], float)
        s_d2 = sum(np.asarray(c[f"drawn_{p}_sigma_{k}_m"], float) ** 2 for p in ("reseau", "camera"))
        assert np.all(s_d2 <= s_g**2 * (1 + ADDITIVITY_REL))
        rest = np.asarray(c[f"photogrammetric_error_{k}_m"], float) - sum(
            np.asarray(c[f"drawn_{p}_error_{k}_m"], float) for p in ("reseau", "camera"))
        assert np.all(np.abs(rest) < Z_MAX * np.sqrt(s_g**2 - s_d2)), k
    for s in rec["stellar"]:
        assert s["n_stars"] >= 20 and s["chi2_pvalue"] > 1e-3
    # the error sources' own draws, whitened from what the scoring holds (the matrices flown, the ephemeris, the
    # team's camera constants), are the named streams' unit normals (scenes/mission.py, acquire's calibration)
    dr = rec["draws"]
    mounts = np.concatenate([stream(scene.scene.seed, "relative_orientation", s).standard_normal(3)
                             for s in range(len(truth.mounts_nominal))])
    np.testing.assert_allclose(dr["mounts"], mounts, rtol=0, atol=DRAW_TOL)
    cal = stream(scene.scene.seed, "mission_calibration").standard_normal(3)
    np.testing.assert_allclose(dr["camera"], cal, rtol=0, atol=DRAW_TOL)
    assert len(dr["orbit"]) == 6 and np.all(np.isfinite(dr["orbit"])) and dr["control"] == []
    # each stellar frame's team scene holds the ephemeris' orbit, not the one flown (which the renderer used)
    for frames, e in zip(products.stellar, truth.exposures):
        for f, sc in zip(frames, e.stellar):
            assert f.team.platform != sc.platform
            assert np.linalg.norm(orbit_state(f.team.platform)[0] - orbit_state(sc.platform)[0]) > TEAM_ORBIT_TOL_M


def _rows(n: int, rng, *, bias_m: float = 0.0, sigma_scale: float = 1.0) -> list[dict]:
    rows = []
    for t in range(n):
        r = {"trial": t, "seed": t, "ok": True, "reason": "", "chi2_pvalue": float(rng.uniform()), "sigma0_sq": 1.0,
             "time_s": 1.0, "cross_z_rms": 1.0, "target_error_rms_px": 0.01}
        common = rng.normal(0, 8.0)  # the landmarks of one trial share an orbit error
        for i in range(5):
            for k in ("along", "cross", "up"):
                r[f"lm{i}_{k}_sigma_m"] = 10.0
                r[f"lm{i}_{k}_error_m"] = sigma_scale * (common + rng.normal(0, 6.0)) + bias_m
        for j in range(3):
            for a in ("omega", "phi", "kappa"):
                r[f"f{j}_{a}_sigma_arcsec"] = 1.4
                r[f"f{j}_{a}_error_arcsec"] = rng.normal(0, 1.4)
        rows.append(r)
    return rows


def test_campaign_tests_can_fail():
    rng = np.random.default_rng(5)
    good = summarise_rows(_rows(200, rng))
    # 24 per-item tests at 0.27 % false alarms each, correlated through the common error: at most one may
    # fail by chance; the pooled tests and the chi-square rate none
    assert not [f for f in good["failures"] if "pooled" in f or "chi-square" in f], good["failures"]
    assert len(good["failures"]) <= 1, good["failures"]
    assert abs(good["landmarks"]["up"]["pooled"]["sigma_ratio"]["value"] - 1.0) < 0.1
    biased = summarise_rows(_rows(200, rng, bias_m=3.0))
    assert any("bias" in f for f in biased["failures"])
    wide = summarise_rows(_rows(200, rng, sigma_scale=1.3))
    assert any("pooled sigma ratio" in f for f in wide["failures"])


def test_snooping_summary_can_fail():
    from stellarframe.pipeline.mission_campaign import _snooping_summary

    rng = np.random.default_rng(4)
    # 30 coordinates a trial: under the model each trial's mean w^2 is chi-square(30) / 30
    for scale, passes in ((1.0, True), (1.15, False)):
        rows = [{"snooping_mean_w2": scale**2 * float(np.mean(rng.standard_normal(30) ** 2)), "snooping_rejected": 0,
                 "snooping_max_abs_w": 2.0} for _ in range(200)]
        s = _snooping_summary(rows)
        assert (s["failed"] == []) == passes, s["mean_w2_test"]


def test_cell_weights_interpolate_the_cell():
    # the shared errors' weights (adjust/shared_errors.py) are the film correction's: they sum to one, are
    # non-negative inside the cell and reproduce the point's own place from the corners' (bilinear and affine)
    from stellarframe.pipeline.mission import cell_weights

    corners = np.array([[10.0, 20.0], [20.0, 20.0], [10.0, 30.0], [20.0, 30.0]])
    rng = np.random.default_rng(3)
    for x, y in rng.uniform([10, 20], [20, 30], (20, 2)):
        for P in (corners, corners[[0, 1, 3]]):
            w = cell_weights(x, y, P)
            assert abs(w.sum() - 1.0) < 1e-12
            # bilinear weights are non-negative in the cell (three corners' affine weights may not be)
            assert len(P) == 3 or np.all(w > -1e-12)
            assert np.allclose(w @ P, [x, y], atol=1e-9)


def test_pooled_band_is_the_null_hypothesis_band():
    # the band of a pooled ratio is set under ratio 1: the same for the errors and for any multiple of them, so
    # errors 0.7x their sigmas (a common draw per trial: 16 trials) are tested against the band of 16 draws
    rng = np.random.default_rng(8)
    rows = _rows(16, rng)
    low = [dict(r) for r in rows]
    for r in low:
        for k in r:
            if k.endswith("_error_m") or k.endswith("_error_arcsec"):
                r[k] *= 0.7
    a, b = summarise_rows(rows), summarise_rows(low)
    for k in ("along", "cross", "up"):
        ra, rb = a["landmarks"][k]["pooled"]["sigma_ratio"], b["landmarks"][k]["pooled"]["sigma_ratio"]
        assert np.allclose(ra["band"], rb["band"], rtol=1e-12) and abs(rb["value"] - 0.7 * ra["value"]) < 1e-12


def _with_in_flight(rows: list[dict], rng, *, sigma_scale: float = 1.0) -> list[dict]:
    for r in rows:
        for name, s in zip(CALIBRATION_PARAMETERS, (0.066, 0.054, 0.087, 1.4e-6, 2.0e-6)):
            r[f"in_flight_{name}_sigma"] = s
            r[f"in_flight_{name}_error"] = sigma_scale * rng.normal(0, s)
        r["in_flight_stars"], r["in_flight_chi2_pvalue"] = 522, 0.5
    return rows


def _with_shares(rows: list[dict], rng, *, orbital_scale: float = 1.0, kappa_scale: float = 1.0) -> list[dict]:
    """The single-model shares' columns: a common orbital error per trial (its stated share 8 m), independent
    photogrammetric errors (6 m); per frame the photogrammetric share of the orientation (1.0" a common part
    of every frame's, 0.5" each frame's own). ``orbital_scale``: the orbital errors that much larger than stated;
    ``kappa_scale``: the photogrammetric kappa errors that much larger."""
    for r in rows:
        common = rng.normal(0, 8.0, 3)
        for i in range(5):
            for c, k in enumerate(("along", "cross", "up")):
                r[f"sm_orbital_lm{i}_{k}_sigma_m"] = 8.0
                r[f"sm_orbital_lm{i}_{k}_error_m"] = orbital_scale * common[c]
                r[f"sm_photogrammetric_lm{i}_{k}_sigma_m"] = 6.0
                r[f"sm_photogrammetric_lm{i}_{k}_error_m"] = rng.normal(0, 6.0)
        common_ang = rng.normal(0, 1.0, 3)
        for j in range(3):
            for c, a in enumerate(("omega", "phi", "kappa")):
                r[f"sm_photogrammetric_f{j}_{a}_sigma_arcsec"] = math.hypot(1.0, 0.5)
                r[f"sm_photogrammetric_f{j}_{a}_error_arcsec"] = ((kappa_scale if a == "kappa" else 1.0)
                                                                 * (common_ang[c] + rng.normal(0, 0.5)))
    return rows


def test_single_model_share_tests_can_fail():
    rng = np.random.default_rng(17)
    good = summarise_rows(_with_shares(_rows(200, rng), rng))
    assert set(good["single_model"]) == {"orbital", "photogrammetric"}
    assert not [f for f in good["failures"] if "share" in f], good["failures"]
    assert abs(good["single_model"]["orbital"]["up"]["predicted_sigma_m"] - 8.0) < 1e-9
    # the orbital share 1.3x larger than stated: its pooled ratio fails (each trial's landmarks share one draw, so
    # the band is the trials'), the photogrammetric one does not
    wide = summarise_rows(_with_shares(_rows(200, rng), rng, orbital_scale=1.3))
    bad = [f for f in wide["failures"] if "share" in f]
    assert bad and all(f.startswith("orbital share") for f in bad), bad
    # the groups' shares of the orientation: a kappa share 1.4x its stated sigma fails, and only it
    assert abs(good["single_model"]["photogrammetric"]["kappa"]["predicted_sigma_arcsec"] - math.hypot(1.0, 0.5)) < 1e-9
    wide = summarise_rows(_with_shares(_rows(200, rng), rng, kappa_scale=1.4))
    bad = [f for f in wide["failures"] if "share, orientation" in f]
    assert bad and all(f.startswith("photogrammetric share, orientation kappa") for f in bad), bad


def test_in_flight_campaign_tests_can_fail():
    rng = np.random.default_rng(11)
    good = summarise_rows(_with_in_flight(_rows(120, rng), rng))["in_flight_calibration"]
    assert all(good[n]["sigma_ratio"]["passed"] and good[n]["bias_z"]["passed"] for n in CALIBRATION_PARAMETERS)
    # covariance 1.3x optimistic (what 24 trials seemed to show): the ratio and the 3-sigma tail both fail
    wide = summarise_rows(_with_in_flight(_rows(120, rng), rng, sigma_scale=1.3))
    assert sum("in-flight" in f and "sigma ratio" in f for f in wide["failures"]) >= 3, wide["failures"]
    assert summarise_rows(_rows(20, rng))["in_flight_calibration"] is None  # pre-flight trials: no such section


@pytest.mark.parametrize("override,needle", [
    (['mission.stellar_scene="no-such.toml"'], "[mission] stellar_scene"),
    (['mission.stellar_scene="gopss-terrain.toml"'], "stellar one"),
    (['adjustment.case="resection"'], "[adjustment] case"),
])
def test_refusals(tmp_path, capsys, override, needle):
    args = ["mission", str(MISSION), "--out", str(tmp_path / "o")]
    for o in override:
        args += ["--set", o]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_refuses_a_stellar_scene_and_one_trial(tmp_path, capsys):
    assert main(["mission", str(SCENES / "qian-stellar.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "terrain" in capsys.readouterr().err
    assert main(["mission", str(MISSION), "--out", str(tmp_path / "o"), "--trials", "1"]) == 2
    assert "--trials" in capsys.readouterr().err


@pytest.mark.mitsuba
@pytest.mark.slow
def test_mission_command_campaign_resumes(tmp_path, capsys):
    from stellarframe.pipeline.commands import EXIT_TESTS_FAILED

    out = tmp_path / "m"
    code = main(["mission", str(MISSION), "--out", str(out), "--trials", "2", "--workers", "1"])
    # finished: 0 when the campaign's tests pass, 4 when one fails (two trials are a resumption test, not a precision
    # one), as campaign.json says
    expected = 0 if not json.loads((out / "campaign.json").read_text())["failures"] else EXIT_TESTS_FAILED
    assert code == expected
    first = capsys.readouterr().out
    assert "Monte Carlo: 2 of 2 trials" in first
    for f in ("solution.json", "landmarks.csv", "provenance.json", "report.html", "trials.parquet", "campaign.json"):
        assert (out / f).is_file(), f
    sol = json.loads((out / "solution.json").read_text())
    assert sol["knowledge"] == "instrument team" and sol["mission"]["frames"] == 3
    camp = json.loads((out / "campaign.json").read_text())
    assert camp["trials_ok"] == 2 and "landmarks" in camp
    # the single-model analysis from the pixels: every group's share tested, the geometric simulation's shares and
    # GOPSS's figures beside them in the report
    assert set(camp["single_model"]) == {"photogrammetric", "orbital", "relative"}
    assert set(sol["geometric_simulation"]["single_model"]["groups"]) == {"photogrammetric", "orbital", "relative", "all"}
    report = (out / "report.html").read_text()
    assert "Single-model analysis (GOPSS 3.4.2)" in report and "GOPSS vol. 3 part 1" in report
    # the groups' cross terms, in campaign.json and the report: three pairs per coordinate and angle
    assert {len(v) for v in camp["single_model_cross_terms"].values()} == {3}
    assert "Cross terms between the groups" in report and "photogrammetric x orbital" in report
    # the data snooping's campaign test, in campaign.json and on the console; its outcome in the report
    assert camp["data_snooping"]["mean_w2_test"]["n"] == 2 and "data snooping:" in first
    assert "without its drawn parts" in first
    assert "Data snooping (Baarda" in report
    # the photogrammetric share without its drawn parts, tested per coordinate and angle
    assert set(camp["drawn_parts"]) == {"along", "cross", "up", "omega", "phi", "kappa"}
    assert camp["drawn_parts"]["up"]["rest"]["sigma_ratio"]["n"] == 2
    assert set(camp["drawn_parts"]["up"]["parts"]) == {"reseau", "camera"}
    assert "without its drawn parts" in report
    batches = sorted((out / "batches").iterdir())
    stamp = [b.stat().st_mtime_ns for b in batches]
    # the same command again: the batches on disk are kept, none is run again; with --products the measuring
    # stage's inputs are written too, and read back
    assert main(["mission", str(MISSION), "--out", str(out), "--trials", "2", "--workers", "1", "--products"]) == expected
    assert [b.stat().st_mtime_ns for b in sorted((out / "batches").iterdir())] == stamp
    from stellarframe.pipeline.mission_products import read_products

    p = read_products(out / "products")
    assert len(p.stellar) == 3 and len(p.scans) == 3 and p.calibration is None
    assert "landmark_ids" in p.knowledge and not any("true" in k for k in p.knowledge)


#: the single-model groups' predicted squares add up to the adjustment's own sigma (N^-1 N_g N^-1 summed over
#: groups that cover every observation and constraint: round-off only)
ADDITIVITY_REL = 1e-6
#: the groups' errors from the pixels add up to the flight's own error: the adjustment is linear over a flight's
#: errors (tens of metres on a 300 km range) to about 1e-3 m
LINEARITY_M = 0.02


@pytest.mark.mitsuba
@pytest.mark.slow
def test_in_flight_calibration_and_single_model():
    from stellarframe.pipeline.mission import fly

    run = fly(load_scene(MISSION, ['mission.interior="in-flight"']))
    cal = run.record["team"]["in_flight_calibration"]
    assert cal["n_stars"] > 200 and cal["chi2_pvalue"] > 1e-3
    # f, x0, y0, k1, k2 recovered within 4 sigma (one frame; the Monte Carlo is the campaign's business)
    assert np.all(np.abs(cal["truth"]["normalised_error"]) < 4.0), cal["truth"]
    # the in-flight calibration is far better than the pre-flight one (5 um): the camera constants' sigmas
    assert max(run.record["camera"]["sigma_um"]) < 1.0
    c = run.landmarks
    for k in ("along", "cross", "up"):
        assert np.all(np.abs(np.asarray(c[f"error_{k}_m"], float) / np.asarray(c[f"sigma_{k}_m"], float)) < Z_MAX)
    sm = run.record["single_model"]["groups"]
    assert set(sm) == {"photogrammetric", "orbital", "relative", "all"}
    groups = ("photogrammetric", "orbital", "relative")
    lm = np.asarray(c["kind"]) == "landmark"
    for k in ("along", "cross", "up"):
        parts = math.sqrt(sum(sm[g]["predicted"]["m"][k] ** 2 for g in groups))
        assert abs(parts / sm["all"]["predicted"]["m"][k] - 1) < ADDITIVITY_REL
        predicted = float(np.sqrt(np.mean(np.asarray(c[f"sigma_{k}_m"], float)[lm] ** 2)))
        assert abs(sm["all"]["predicted"]["m"][k] / predicted - 1) < ADDITIVITY_REL
        # each group alone from the pixels: within its own predicted share, and the groups add up to the flight
        total = sum(np.asarray(c[f"{g}_error_{k}_m"], float) for g in groups)
        assert np.max(np.abs(total - np.asarray(c[f"error_{k}_m"], float))) < LINEARITY_M
        for g in groups:
            z = np.asarray(c[f"{g}_error_{k}_m"], float)[lm] / np.asarray(c[f"{g}_sigma_{k}_m"], float)[lm]
            assert np.all(np.abs(z) < Z_MAX), (g, k, z)


def test_products_round_trip_and_refuse_an_existing_folder(tmp_path):
    """write_products / read_products keep the knowledge's arrays and their dtypes; a second write into the same
    folder is refused with nothing left beside it (no staging folder)."""
    from stellarframe.pipeline.mission_products import MissionProducts, read_products, write_products
    from stellarframe.scenes.errors import DataError

    k = {"elements": np.arange(6, dtype=float), "control": np.array([True, False]), "ids": ["L1", "L2"],
         "reseau": [{"rows": np.arange(3, dtype=np.int64)}]}
    p = MissionProducts(load_scene(MISSION), k, (), None, ())
    write_products(tmp_path / "p", p)
    back = read_products(tmp_path / "p")
    assert np.array_equal(back.knowledge["elements"], k["elements"]) and back.knowledge["control"].dtype == bool
    assert back.knowledge["ids"] == ["L1", "L2"] and back.knowledge["reseau"][0]["rows"].dtype == np.int64
    with pytest.raises(DataError, match="exists"):
        write_products(tmp_path / "p", p)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p"]


#: the part of the orbital error a shared source puts into the photogrammetric one in the test below: the
#: photogrammetric share's own ratio moves by ~1 % (sqrt(6^2 + (0.15 x 8)^2) / 6 = 1.02, within its band), the
#: cross term by ~5 standard errors
SHARED_ORBITAL_PART = 0.15


def test_draws_summary_can_fail_and_is_not_a_failure():
    # unit-normal draws pass their chi-square band; draws 1.3x too large fail it (n = 200 x 6: band +-0.04), and
    # neither is listed among the campaign's failures (the draws are context for the shares, not a test of them)
    rng = np.random.default_rng(31)
    for scale, passed in ((1.0, True), (1.3, False)):
        rows = _rows(200, rng)
        for r in rows:
            for i, v in enumerate(scale * rng.standard_normal(6)):
                r[f"draw_mounts_{i}"] = float(v)
        out = summarise_rows(rows)
        d = out["draws"]["mounts"]
        assert d["all"]["passed"] is passed and d["all"]["n"] == 1200
        assert abs(d["all"]["value"] - scale) < 0.05 and len(d["per_component"]) == 6
        assert not [f for f in out["failures"] if "draw" in f]


def test_single_model_cross_terms_can_fail():
    # independent groups: their cross term in the whole's pooled ratio is zero within its standard error ...
    rng = np.random.default_rng(23)
    good = summarise_rows(_with_shares(_rows(200, rng), rng))
    ct = good["single_model_cross_terms"]
    assert set(ct) == set(COORDS)  # the orbital group has no orientation columns here
    assert not [f for f in good["failures"] if "cross term" in f], good["failures"]
    # ... and a source shared by two groups (a part of the orbit's error in the photo coordinates) fails it in
    # every coordinate, while the photogrammetric share's own sigma ratio still passes
    shared = _with_shares(_rows(200, rng), rng)
    for r in shared:
        for i in range(5):
            for k in COORDS:
                r[f"sm_photogrammetric_lm{i}_{k}_error_m"] += SHARED_ORBITAL_PART * r[f"sm_orbital_lm{i}_{k}_error_m"]
    out = summarise_rows(shared)
    bad = [f for f in out["failures"] if "cross term" in f]
    assert len(bad) == 3 and all("photogrammetric x orbital" in f for f in bad), out["failures"]
    assert all(out["single_model"]["photogrammetric"][k]["pooled"]["sigma_ratio"]["passed"] for k in COORDS)


def test_drawn_parts_summary_sees_the_measured_rest():
    # the photogrammetric share of the strip's orientation: 9 frames of one draw a trial, 70 % of it the reseau
    # calibration's part and 15 % the camera's prior (pipeline/drawn_parts.py). A rest 1.5x its sigma fails the
    # rest's test over 60 trials, where the share's own pooled ratio (1.08 in expectation) cannot tell; a rest that
    # follows the drawn parts fails the cross term; independent parts at their sigmas pass
    from stellarframe.pipeline.mission_campaign import _drawn_parts_summary, _pooled

    rng = np.random.default_rng(6)
    stems = [f"f{j}_phi" for j in range(9)]
    var = {"reseau": 0.7, "camera": 0.15, "rest": 0.15}

    def rows(rest_scale: float, follows: float) -> list[dict]:
        out = []
        for _ in range(60):
            d = {p: rng.normal(0.0, math.sqrt(var[p])) for p in ("reseau", "camera")}
            unit_d = (d["reseau"] + d["camera"]) / math.sqrt(var["reseau"] + var["camera"])
            o = rest_scale * math.sqrt(var["rest"]) * (follows * unit_d + math.sqrt(1 - follows**2) * rng.normal())
            row = {}
            for st in stems:
                row.update({f"sm_photogrammetric_{st}_error_arcsec": d["reseau"] + d["camera"] + o,
                            f"sm_photogrammetric_{st}_sigma_arcsec": 1.0})
                for p in d:
                    row.update({f"dp_{p}_{st}_error_arcsec": d[p], f"dp_{p}_{st}_sigma_arcsec": math.sqrt(var[p])})
            out.append(row)
        return out

    for scale, follows, passes in ((1.0, 0.0, True), (1.5, 0.0, False), (1.0, 0.6, False)):
        rs = rows(scale, follows)
        failures: list[str] = []
        s = _drawn_parts_summary(rs, stems, "arcsec", "orientation phi", failures)
        assert s is not None and (failures == []) == passes, (scale, follows, failures)
        assert abs(s["rest_part_of_variance"] - var["rest"]) < 1e-12
        assert abs(s["parts"]["camera"]["part_of_variance"] - var["camera"]) < 1e-12
        if scale > 1:
            assert any("without its drawn parts pooled sigma ratio" in f for f in failures)
            share = _pooled(np.array([[r[f"sm_photogrammetric_{st}_error_arcsec"] for st in stems] for r in rs]), "share")
            assert share["sigma_ratio"]["passed"], share
        if follows:
            assert any("cross term" in f for f in failures)
