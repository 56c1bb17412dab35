"""End to end: stellarframe run on the bundled scenes, determinism, and the CLI stage by stage."""

import json

import numpy as np
import pytest

from stellarframe.pipeline.cli import main

from ..conftest import SCENES

#: The attitude error must lie within this many of its own sigmas (docs/targets.md, Foundation); a 4-sigma excursion
#: has probability 6e-5 per angle, so a failure means a real inconsistency.
N_SIGMA = 4.0
#: docs/targets.md, Mitsuba star fields: astropy's WCS must map each truth star within 0.05 px of its forward-model pixel
WCS_TOL_PX = 0.05


@pytest.fixture(scope="module")
def qian_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("qian")
    a, b = d / "a", d / "b"
    assert main(["run", str(SCENES / "qian-stellar.toml"), "--out", str(a)]) == 0
    assert main(["run", str(SCENES / "qian-stellar.toml"), "--out", str(b)]) == 0
    return a, b


def test_products_are_all_there(qian_runs):
    a, _ = qian_runs
    for name in ("image.fits", "truth.csv", "stars.csv", "solution.json", "scene.toml", "provenance.json",
                 "report.html", "field.png", "residuals.png", "quiver.png", "centroid_errors.png"):
        assert (a / name).is_file(), name
    prov = json.loads((a / "provenance.json").read_text())
    assert prov["seed"] == 20260601 and len(prov["scene_hash"]) == 64
    assert prov["versions"]["stellarframe"] and prov["mitsuba_variant"].startswith("none")


def test_attitude_error_within_its_covariance(qian_runs):
    sol = json.loads((qian_runs[0] / "solution.json").read_text())
    assert sol["n_stars"] >= 100
    for k in ("ra", "dec", "swing"):
        assert abs(sol["truth"]["normalised_error"][k]) < N_SIGMA, (k, sol["truth"])
    # the a-posteriori m0 agrees with the stated centroid sigmas (chi-square test not rejected at 0.1 %)
    assert sol["chi2_pvalue"] > 1e-3


def test_same_seed_gives_byte_identical_products(qian_runs):
    a, b = qian_runs
    for name in ("image.fits", "solution.json", "truth.csv", "stars.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


@pytest.mark.slow
def test_a_different_seed_changes_the_noise_and_the_true_sky_only(tmp_path, qian_runs):
    from astropy.io import fits

    from stellarframe.pipeline.outputs import read_csv

    out = tmp_path / "s2"
    assert main(["render", str(SCENES / "qian-stellar.toml"), "--out", str(out), "--seed", "7"]) == 0
    a = fits.getdata(qian_runs[0] / "image.fits").astype(float)
    b = fits.getdata(out / "image.fits").astype(float)
    assert not np.array_equal(a, b)
    # the true positions are the catalogue places moved by their errors (tens of mas: < 0.01 px here)
    ta, tb = read_csv(qian_runs[0] / "truth.csv"), read_csv(out / "truth.csv")
    assert ta["id"] == tb["id"] and ta["ra_deg"] == tb["ra_deg"]
    du = np.array(ta["u_px"], float) - np.array(tb["u_px"], float)
    assert 0 < np.max(np.abs(du)) < 0.01
    # without catalogue errors only the noise changes
    o1, o2 = tmp_path / "n1", tmp_path / "n2"
    for o, seed in ((o1, "1"), (o2, "2")):
        assert main(["render", str(SCENES / "qian-stellar.toml"), "--out", str(o), "--seed", seed,
                     "--set", "sky.catalog_errors=false"]) == 0
    assert (o1 / "truth.csv").read_bytes() == (o2 / "truth.csv").read_bytes()


def test_fits_wcs_maps_every_truth_star(qian_runs):
    from astropy.io import fits
    from astropy.wcs import WCS

    from stellarframe.pipeline.outputs import read_csv

    hdr = fits.getheader(qian_runs[0] / "image.fits")
    w = WCS(hdr)
    t = read_csv(qian_runs[0] / "truth.csv")
    ra, dec = np.array(t["ra_deg"], float), np.array(t["dec_deg"], float)
    u, v = w.world_to_pixel_values(ra, dec)
    err = np.hypot(u - np.array(t["u_px"], float), v - np.array(t["v_px"], float))
    assert err.max() < WCS_TOL_PX
    assert hdr["BUNIT"] == "adu" and hdr["SEED"] == 20260601 and hdr["CTYPE1"] == "RA---TAN-SIP"


@pytest.mark.parametrize("scene", ["gopss-stellar", "ground-calibration"])
def test_other_bundled_scenes_run(tmp_path, scene):
    out = tmp_path / scene
    assert main(["run", str(SCENES / f"{scene}.toml"), "--out", str(out)]) == 0
    sol = json.loads((out / "solution.json").read_text())
    for k in ("ra", "dec", "swing"):
        assert abs(sol["truth"]["normalised_error"][k]) < N_SIGMA, (k, sol["truth"])


def test_measure_then_adjust_from_the_command_line(tmp_path, qian_runs):
    a, _ = qian_runs
    m = tmp_path / "m"
    assert main(["measure", str(a / "image.fits"), "--scene", str(SCENES / "qian-stellar.toml"), "--out", str(m)]) == 0
    assert (a / "stars.csv").read_bytes() == (m / "stars.csv").read_bytes()
    # adjust writes solution.json into the folder; with truth.csv beside it the truth is reported
    (m / "truth.csv").write_bytes((a / "truth.csv").read_bytes())
    assert main(["adjust", str(m), "--scene", str(SCENES / "qian-stellar.toml")]) == 0
    s1 = json.loads((a / "solution.json").read_text())
    s2 = json.loads((m / "solution.json").read_text())
    assert s2["ra_deg"] == pytest.approx(s1["ra_deg"], abs=1e-12)
    assert s2["n_stars"] == s1["n_stars"]


def test_measure_writes_ds9_regions_and_a_sextractor_fits_table(tmp_path, qian_runs):
    """The FITS pixel convention (x = u + 1) in every format: DS9 regions of the detections, the identified
    stars and the truth, and the SExtractor-named FITS table beside stars.csv."""
    from astropy.io import fits

    from stellarframe.pipeline.outputs import read_csv

    a, _ = qian_runs
    m = tmp_path / "m"
    assert main(["measure", str(a / "image.fits"), "--scene", str(SCENES / "qian-stellar.toml"), "--out", str(m),
                 "--fits-catalogue"]) == 0
    t = read_csv(m / "stars.csv")
    with fits.open(m / "stars.fits") as h:
        cat = h[1].data
        assert "u + 1" in " ".join(h[1].header["COMMENT"])
    assert np.allclose(cat["X_IMAGE"], np.array(t["u_px"], float) + 1)
    assert np.allclose(cat["Y_IMAGE"], np.array(t["v_px"], float) + 1)
    assert np.allclose(np.sqrt(cat["ERRX2_IMAGE"]), np.array(t["sigma_u_px"], float))
    assert list(cat["ID"]) == list(t["id"])
    circles = [ln for ln in (m / "detections.reg").read_text().splitlines() if ln.startswith("circle(")]
    assert len(circles) == len(t["u_px"])
    x, y = (float(c) for c in circles[0][7:].split(",")[:2])
    assert (x, y) == pytest.approx((float(t["u_px"][0]) + 1, float(t["v_px"][0]) + 1), abs=1e-4)
    named = [ln for ln in (m / "identified.reg").read_text().splitlines() if "text={HIP" in ln]
    assert len(named) == sum(1 for i in t["id"] if i)
    assert "text={HIP" in (a / "truth.reg").read_text()  # the render's truth, for scoring by eye
    with fits.open(a / "image.fits") as h:
        assert "u + 1" in " ".join(h[0].header["COMMENT"])


def test_measure_without_a_scene_detects_only(tmp_path, qian_runs):
    m = tmp_path / "m"
    assert main(["measure", str(qian_runs[0] / "image.fits"), "--out", str(m)]) == 0
    from stellarframe.pipeline.outputs import read_csv

    t = read_csv(m / "stars.csv")
    assert len(t["u_px"]) >= 100 and all(i == "" for i in t["id"])


def test_a_field_with_no_star_renders_sky_only(tmp_path, capsys):
    out = tmp_path / "empty"
    assert main(["render", str(SCENES / "qian-stellar.toml"), "--out", str(out), "--set", "sky.magnitude_limit=-1.5"]) == 0
    assert "no catalogue star" in capsys.readouterr().err
    from stellarframe.pipeline.outputs import read_csv

    assert len(read_csv(out / "truth.csv")["id"]) == 0


#: how closely two iterations of one adjustment from different starting attitudes agree, in stated sigmas
#: (measured: 1.5e-7 of the swing's sigma, 3e-9 of the chi-square)
SAME_SOLUTION_SIGMAS = 1e-6


def test_truth_leak_guard_measure_and_adjust_from_the_image_alone(tmp_path, qian_runs):
    """Render, keep only the image (every truth file deleted), then measure and adjust from the image and
    the scene file: the same solution as ``run``, which proves that no measuring or adjusting stage reads
    a truth file. (The scene file's own values, e.g. its attitude for identification, are what
    docs/architecture.md "Knowledge boundary" lists as still known to the chain.)"""
    import shutil

    a, _ = qian_runs
    r = tmp_path / "render"
    assert main(["render", str(SCENES / "qian-stellar.toml"), "--out", str(r)]) == 0
    for name in ("truth.csv", "truth.reg", "scene.toml", "provenance.json"):
        (r / name).unlink()
    assert sorted(p.name for p in r.iterdir()) == ["image.fits"]
    m = tmp_path / "m"
    assert main(["measure", str(r / "image.fits"), "--scene", str(SCENES / "qian-stellar.toml"), "--out", str(m)]) == 0
    assert main(["adjust", str(m), "--scene", str(SCENES / "qian-stellar.toml")]) == 0
    shutil.rmtree(r)  # nothing of the render is left to read
    s_run = json.loads((a / "solution.json").read_text())
    s = json.loads((m / "solution.json").read_text())
    assert "truth" not in s  # no truth file was there to score against
    # the same adjustment of the same stars, iterated from another start (``adjust`` from the scene's a-priori
    # attitude, ``run`` from the identification's) to a step below 1e-13 rad: the solutions agree to that
    # convergence, SAME_SOLUTION_SIGMAS of their stated sigmas, where reading the truth would move them by ~1
    sig = s_run["sigma_arcsec"]
    cos_dec = np.cos(np.radians(s_run["dec_deg"]))
    for k, sigma_deg in (("ra_deg", sig["ra"] / 3600 / cos_dec), ("dec_deg", sig["dec"] / 3600),
                         ("swing_deg", sig["swing"] / 3600)):
        assert abs(s[k] - s_run[k]) <= SAME_SOLUTION_SIGMAS * sigma_deg, (k, s[k] - s_run[k], sigma_deg)
    assert s["n_stars"] == s_run["n_stars"] and s["chi2"] == pytest.approx(s_run["chi2"], rel=SAME_SOLUTION_SIGMAS)


#: docs/targets.md, Identification: from a prior this far off, this share of the stars identified from the
#: exact attitude, and the attitude within this many of its sigmas
PRIOR_OFFSET_DEG = {"ra_deg": 0.02, "dec_deg": 0.02, "swing_deg": 0.1}
IDENTIFIED_SHARE = 0.90
PRIOR_ATTITUDE_SIGMAS = 4.0


def test_identification_from_an_a_priori_attitude(tmp_path, qian_runs):
    """measure + adjust from the image alone with the scene's attitude off by 0.02 / 0.02 / 0.1 deg."""
    a, _ = qian_runs
    base = SCENES / "qian-stellar.toml"
    off = [f"attitude.{k}={v}" for k, v in (("ra_deg", 120.0 + PRIOR_OFFSET_DEG["ra_deg"]),
                                           ("dec_deg", 25.0 + PRIOR_OFFSET_DEG["dec_deg"]),
                                           ("swing_deg", 3.0 + PRIOR_OFFSET_DEG["swing_deg"]))]
    from stellarframe.scenes.loader import load_scene

    s0 = load_scene(base)
    assert (s0.attitude.ra_deg, s0.attitude.dec_deg, s0.attitude.swing_deg) == (120.0, 25.0, 3.0)
    counts = {}
    for name, extra in (("exact", []), ("prior", off)):
        m = tmp_path / name
        sets = [x for o in extra for x in ("--set", o)]
        assert main(["measure", str(a / "image.fits"), "--scene", str(base), *sets, "--out", str(m)]) == 0
        assert main(["adjust", str(m), "--scene", str(base), *sets]) == 0
        sol = json.loads((m / "solution.json").read_text())
        counts[name] = sol["n_stars"]
        for ang, true in (("ra", 120.0), ("dec", 25.0), ("swing", 3.0)):
            err_arcsec = (sol[f"{ang}_deg"] - true) * 3600
            assert abs(err_arcsec) < PRIOR_ATTITUDE_SIGMAS * sol["sigma_arcsec"][ang], (name, ang, err_arcsec)
    assert counts["prior"] >= IDENTIFIED_SHARE * counts["exact"], counts


#: a design PSF width 15 % too narrow (issue found: held fixed it gave 1.46x the CRLB and sigmas 1.63x
#: too small); estimated from the frame, the stated sigmas stay within this of the right width's
PSF_DESIGN_ERROR = 0.85
STATED_SIGMA_AGREEMENT = 0.02


def test_psf_width_is_estimated_from_the_frame(tmp_path, qian_runs):
    a, _ = qian_runs
    base = SCENES / "qian-stellar.toml"
    out = {}
    for name, sets in (("design", []), ("narrow", ["--set", f"optics.psf_sigma_um={10.25 * PSF_DESIGN_ERROR}"])):
        m = tmp_path / name
        assert main(["measure", str(a / "image.fits"), "--scene", str(base), *sets, "--out", str(m)]) == 0
        assert main(["adjust", str(m), "--scene", str(base), *sets]) == 0
        out[name] = json.loads((m / "solution.json").read_text())
        psf = json.loads((m / "provenance.json").read_text())["inputs"]["psf_estimate"]
        assert abs(psf["sigma_px"] - 1.0) < 4 * psf["sigma_error_px"] + 1e-3, psf  # the rendered width is 1 px
    for ang in ("ra", "dec", "swing"):
        r = out["narrow"]["sigma_arcsec"][ang] / out["design"]["sigma_arcsec"][ang]
        assert abs(r - 1) < STATED_SIGMA_AGREEMENT, (ang, r)


#: trials of the pointing draw, and the two-sided 99.9 % bands they set on its mean and its sigma
POINTING_DRAWS = 400
POINTING_Z = 3.29


def test_pointing_draw_is_the_stated_gaussian_and_leaves_the_prior_its_own():
    """Each exposure's true pointing is a draw of attitude.pointing_sigma_deg about the scene's attitude
    (its own stream): the offsets' mean within 3.29 standard errors of zero, their std within the chi-square
    band of the stated sigma; a zero sigma returns the scene; the a-priori attitude is drawn about the
    drawn pointing, so the prior error keeps its own sigma."""
    import dataclasses

    from scipy import stats

    from stellarframe.pipeline.stellar import pointing_scene, prior_attitude_scene
    from stellarframe.scenes.loader import load_scene

    base = load_scene(SCENES / "qian-stellar.toml", ["attitude.pointing_sigma_deg=[0.05, 0.03, 0.2]"])
    plain = load_scene(SCENES / "qian-stellar.toml")
    assert pointing_scene(plain) is plain
    a0 = base.attitude
    d, prior = [], []
    for seed in range(POINTING_DRAWS):
        sc = pointing_scene(dataclasses.replace(base, scene=dataclasses.replace(base.scene, seed=seed)))
        a = sc.attitude
        d.append([(a.ra_deg - a0.ra_deg + 180) % 360 - 180, a.dec_deg - a0.dec_deg,
                  (a.swing_deg - a0.swing_deg + 180) % 360 - 180])
        p = prior_attitude_scene(sc).attitude
        prior.append(p.dec_deg - a.dec_deg)
    d = np.array(d)
    n = POINTING_DRAWS
    lo, hi = (np.sqrt(stats.chi2.ppf(q, n - 1) / (n - 1)) for q in (0.0005, 0.9995))
    for k, s in enumerate((0.05, 0.03, 0.2)):
        assert abs(d[:, k].mean()) < POINTING_Z * s / np.sqrt(n)
        assert lo < d[:, k].std(ddof=1) / s < hi
    assert lo < np.std(prior, ddof=1) / a0.prior_sigma_deg[1] < hi


#: k2's stated sigma may exceed its pre-flight one by the a-posteriori factor m0 (a chi-square of ~240 degrees
#: of freedom: m0 below 1.15 but for 0.05 % of frames)
K2_M0_MAX = 1.15
#: the pre-flight calibration the in-flight check starts from (sigmas: um, um, 1, 1)
PRE_FLIGHT = ["calibration.sigma_focal_um=30.0", "calibration.sigma_principal_point_um=15.0",
              "calibration.sigma_k1=0.004", "calibration.sigma_k2=0.002"]


def test_calibrate_recovers_the_camera_from_the_measured_frame(tmp_path, qian_runs, capsys):
    """`calibrate` on a run's measured, identified stars: the pre-flight values (a draw of PRE_FLIGHT's sigmas
    about the camera that rendered the frame) are improved, each recovered value within N_SIGMA of the truth;
    f, the principal point and k1 with sigmas below the pre-flight ones, k2 (r^4 <= 0.03 on this field: the
    frame barely sees it) held at its pre-flight sigma within the a-posteriori factor m0 (K2_M0_MAX); without
    pre-flight sigmas it refuses (exit 2, one line)."""
    import shutil

    d = tmp_path / "run"
    shutil.copytree(qian_runs[0], d)
    sets = [x for s in PRE_FLIGHT for x in ("--set", s)]
    assert main(["calibrate", str(d), "--scene", str(SCENES / "qian-stellar.toml"), *sets]) == 0
    rec = json.loads((d / "calibration.json").read_text())
    assert rec["knowledge"] == "instrument team" and rec["n_stars"] >= 100
    assert all(abs(z) < N_SIGMA for z in rec["truth"]["normalised_error"]), rec["truth"]
    pre = (30.0, 15.0, 15.0, 0.004, 0.002)
    got = (rec["sigma"]["focal_length_um"], *rec["sigma"]["principal_point_um"], rec["sigma"]["k1"], rec["sigma"]["k2"])
    assert all(g < p for g, p in zip(got[:4], pre[:4])), got
    assert got[4] <= K2_M0_MAX * pre[4]
    # a real frame's scene holds the team's own pre-flight values: taken as given, not drawn about
    assert main(["calibrate", str(d), "--scene", str(SCENES / "qian-stellar.toml"), *sets,
                 "--set", 'calibration.values="given"']) == 0
    given = json.loads((d / "calibration.json").read_text())
    assert given["pre_flight"]["focal_length_mm"] == 125.63 and given["pre_flight"]["k1"] == -0.02
    assert given["pre_flight"] != rec["pre_flight"]
    capsys.readouterr()
    assert main(["calibrate", str(d), "--scene", str(SCENES / "qian-stellar.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nothing to calibrate" in err[0]
