"""The team's calibrated interior orientation (adjust/interior_calibration.py): the per-trial draw, a
perfect calibration changing nothing, and a calibration's errors reaching the attitude's covariance as the
closed form says (a principal-point error is a boresight error of sigma / f per axis where the field cannot tell
them apart)."""

import dataclasses

import numpy as np
import pytest

from stellarframe.scenes.loader import load_scene

from ..conftest import SCENES

#: a narrow field (2 deg) cannot separate a principal-point shift from a rotation: the boresight's added
#: variance is (sigma_pp / f)^2 within the few per cent the field's perspective still separates
NARROW_FIELD_REL_TOL = 0.05


def _scene(*extra):
    return load_scene(SCENES / "qian-stellar.toml", ["sky.catalog_errors=false", *extra])


def test_the_draw_is_per_seed_and_a_perfect_calibration_is_the_scene():
    from stellarframe.adjust.interior_calibration import calibrated_scene

    sc = _scene()
    assert calibrated_scene(sc) is sc
    cal = ["calibration.sigma_focal_um=5.0", "calibration.sigma_principal_point_um=2.0", "calibration.sigma_k1=1e-4"]
    a, b = calibrated_scene(_scene(*cal)), calibrated_scene(_scene(*cal))
    assert a.camera == b.camera and a.camera != sc.camera
    c = calibrated_scene(_scene(*cal, "scene.seed=7"))
    assert c.camera != a.camera  # a new trial, a new calibration
    assert a.attitude == sc.attitude and a.optics == sc.optics
    given = _scene(*cal, 'calibration.values="given"')  # a real frame: the scene's values are the team's
    assert calibrated_scene(given) is given


def _synthetic_stars(sc, n=60, half_field_deg=1.0, seed=0):
    """Stars on the camera's field at the true attitude: their exact pixels and catalogue records."""
    from stellarframe.scenes.catalog import StarSet
    from stellarframe.scenes.forward import ForwardModel

    fm = ForwardModel(sc)
    rng = np.random.default_rng(seed)
    t = np.radians(half_field_deg)
    xn, yn = rng.uniform(-t, t, n), rng.uniform(-t, t, n)
    d_cam = np.stack([xn, yn, np.ones(n)], 1)
    d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
    d_icrs = d_cam @ fm.R_cam_from_icrs
    ra = np.arctan2(d_icrs[:, 1], d_icrs[:, 0]) % (2 * np.pi)
    dec = np.arcsin(d_icrs[:, 2])
    z = np.zeros(n)
    stars = StarSet(np.arange(1, n + 1), ra, dec, z + 1e-6, z + 1e-6, z, z + 5.0, z)  # near-exact places
    u, v, _ = fm.project(fm.apparent(stars))
    return fm, stars, u, v


def test_a_principal_point_error_is_a_boresight_error_in_a_narrow_field():
    from stellarframe.adjust.interior_calibration import attitude_with_calibration

    sigma_um = 3.0
    sc = _scene(f"calibration.sigma_principal_point_um={sigma_um}")
    fm, stars, u, v = _synthetic_stars(sc)
    cov = np.broadcast_to(np.eye(2) * 0.03**2, (len(u), 2, 2)).copy()
    perfect = attitude_with_calibration(dataclasses.replace(sc, calibration=_scene().calibration), u, v, cov, stars)
    cal = attitude_with_calibration(sc, u, v, cov, stars)
    added = np.diag(cal.cov_euler_apriori_rad2 - perfect.cov_euler_apriori_rad2)
    expected = 2 * (sigma_um * 1e-3 / sc.camera.focal_length_mm) ** 2  # x0 and y0, each sigma_um
    dec = np.radians(sc.attitude.dec_deg)
    assert added[0] * np.cos(dec) ** 2 + added[1] == pytest.approx(expected, rel=NARROW_FIELD_REL_TOL)


def test_a_perfect_calibration_solves_as_before():
    from stellarframe.adjust.attitude import attitude_from_pixels
    from stellarframe.adjust.interior_calibration import attitude_with_calibration
    from stellarframe.render.stars import render_star_field
    from stellarframe.scenes.catalog import load_hipparcos
    from stellarframe.scenes.forward import ForwardModel

    sc = _scene("camera.width_px=1024", "camera.height_px=1024", "camera.pixel_pitch_um=41.0", "optics.psf_sigma_um=41.0")
    r = render_star_field(sc, load_hipparcos(), noise=False)
    f = r.field
    cov = np.broadcast_to(np.eye(2) * 0.01**2, (len(f.u_px), 2, 2)).copy()
    a = attitude_from_pixels(ForwardModel(sc), f.u_px, f.v_px, cov, f.stars)
    b = attitude_with_calibration(sc, f.u_px, f.v_px, cov, f.stars)
    assert np.allclose(a.cov_euler_apriori_rad2, b.cov_euler_apriori_rad2) and b.cov_euler_calibration_rad2 is None
    # a focal-length calibration of 20 um: the attitude's covariance can only grow
    c = attitude_with_calibration(_scene("camera.width_px=1024", "camera.height_px=1024", "camera.pixel_pitch_um=41.0",
                                         "optics.psf_sigma_um=41.0", "calibration.sigma_focal_um=20.0"),
                                  f.u_px, f.v_px, cov, f.stars)
    assert np.all(np.linalg.eigvalsh(c.cov_euler_apriori_rad2 - a.cov_euler_apriori_rad2) > -1e-20)
    assert c.calibration is not None


def _calibration_monte_carlo(sc, fm, stars, u, v, trials, noise_px, which):
    """Attitude errors (trials, 3) over per-trial calibration draws (and centroid noise of ``noise_px``,
    stated as the centroids' sigma, 0.03 px when there is none), and the mean stated variance ``which`` (3,)."""
    from stellarframe.adjust.interior_calibration import attitude_with_calibration, calibrated_scene
    from stellarframe.scenes.rotations import qian_angles

    sigma = noise_px or 0.03
    cov = np.broadcast_to(np.eye(2) * sigma**2, (len(u), 2, 2)).copy()
    truth = qian_angles(fm.R_cam_from_icrs)
    rng = np.random.default_rng(5)
    err, pred = [], []
    for k in range(trials):
        team = calibrated_scene(dataclasses.replace(sc, scene=dataclasses.replace(sc.scene, seed=1000 + k)))
        sol = attitude_with_calibration(team, u + rng.normal(0, 1, len(u)) * noise_px,
                                        v + rng.normal(0, 1, len(v)) * noise_px, cov, stars, R0=fm.R_cam_from_icrs)
        d = np.array([sol.ra_rad, sol.dec_rad, sol.swing_rad]) - truth
        err.append((d + np.pi) % (2 * np.pi) - np.pi)
        pred.append(np.diag(getattr(sol, which)))
    return np.array(err), np.mean(pred, axis=0)


#: draws of the site's weather in the propagation check, and the two-sided 99.9 % bands they set
WEATHER_DRAWS = 60
ALPHA = 1e-3


def test_the_weathers_error_reaches_the_covariance_as_a_monte_carlo_of_it_shows():
    """A ground site's barometer (5 hPa) and thermometer (2 C) errors, adjusted as weighted unknowns: their share of
    the attitude's covariance (``cov_euler_calibration_rad2``) against a Monte Carlo of the adjustment over the
    weather's draws with exact centroids (only the refraction correction errs): per angle, the empirical variance
    within the chi-square band of the predicted one and the mean error within 3.29 standard errors of zero."""
    from scipy import stats

    from stellarframe.adjust.interior_calibration import calibrated_scene

    extra = ["calibration.sigma_pressure_hpa=5.0", "calibration.sigma_temperature_c=2.0", "sky.catalog_errors=false"]
    sc = load_scene(SCENES / "ground-calibration.toml", extra)
    fm, stars, u, v = _synthetic_stars(sc, n=80, half_field_deg=4.0)
    team = calibrated_scene(dataclasses.replace(sc, scene=dataclasses.replace(sc.scene, seed=1000)))
    assert team.atmosphere != sc.atmosphere and team.camera == sc.camera
    err, pred = _calibration_monte_carlo(sc, fm, stars, u, v, WEATHER_DRAWS, 0.0, "cov_euler_calibration_rad2")
    lo, hi = stats.chi2.ppf([ALPHA / 2, 1 - ALPHA / 2], WEATHER_DRAWS) / WEATHER_DRAWS
    for k in range(3):
        ratio = np.mean(err[:, k] ** 2) / pred[k]  # the truth is known: no mean is fitted
        assert lo <= ratio <= hi, (k, ratio, lo, hi)
        assert abs(err[:, k].mean()) <= stats.norm.ppf(1 - ALPHA / 2) * np.sqrt(pred[k] / WEATHER_DRAWS)


#: trials of the self-calibration check (centroid noise and a calibration drawn per trial)
SELF_CAL_TRIALS = 400


def test_a_miscalibrated_principal_point_and_distance_move_the_stars_through_the_undistortion():
    """The principal point is the distortion's centre and the principal distance scales the distorted
    coordinates: with a strong k1 (-0.08 on an 8-degree half-field), 10 um errors of both move each star's
    ideal coordinates by the undistortion's Jacobian. Adjusted as weighted unknowns with that Jacobian
    (ForwardModel.interior_jacobian), the attitude's stated covariance matches a Monte Carlo over noise and
    calibration draws (a plain shift and scale understated it by 30 %): per angle the rms error over the
    stated sigma within the chi-square band of the trials, and the mean error within 3.29 standard errors."""
    from scipy import stats

    sc = _scene("calibration.sigma_principal_point_um=10.0", "calibration.sigma_focal_um=10.0",
                "camera.distortion.k1=-0.08")
    fm, stars, u, v = _synthetic_stars(sc, n=100, half_field_deg=8.0)
    err, pred = _calibration_monte_carlo(sc, fm, stars, u, v, SELF_CAL_TRIALS, 0.03, "cov_euler_apriori_rad2")
    lo, hi = stats.chi2.ppf([ALPHA / 2, 1 - ALPHA / 2], SELF_CAL_TRIALS) / SELF_CAL_TRIALS
    for k in range(3):
        assert lo <= np.mean(err[:, k] ** 2) / pred[k] <= hi, (k, np.sqrt(np.mean(err[:, k] ** 2) / pred[k]))
        assert abs(err[:, k].mean()) <= stats.norm.ppf(1 - ALPHA / 2) * np.sqrt(pred[k] / SELF_CAL_TRIALS)


#: trials of the in-flight calibration check
IN_FLIGHT_TRIALS = 200
#: the pre-flight calibration's sigmas (um, um, 1, 1): f, the principal point per axis, k1, k2
PRE_FLIGHT_SIGMAS = ("calibration.sigma_focal_um=30.0", "calibration.sigma_principal_point_um=15.0",
                     "calibration.sigma_k1=0.004", "calibration.sigma_k2=0.002")


def test_an_in_flight_calibration_recovers_the_interior_orientation_with_its_covariance():
    """GOPSS 3.2.3: the camera sees a star field; its principal distance, principal point and k1, k2 are
    recovered from that frame, starting from pre-flight values that err by a draw of the pre-flight sigmas
    (held as weighted constraints). Over trials (a new pre-flight draw and new centroid noise each), each
    recovered parameter's error over its stated sigma has zero mean (3.29 standard errors) and unit mean
    square (chi-square 99.9 % band): values and covariance are both right; the scene it returns holds the
    recovered values (the sign of y0 included)."""
    from scipy import stats

    from stellarframe.adjust.interior_calibration import calibrate_in_flight, calibrated_scene

    truth = _scene("camera.distortion.k2=0.005", *PRE_FLIGHT_SIGMAS)
    fm, stars, u, v = _synthetic_stars(truth, n=150, half_field_deg=8.0)
    sigma_px = 0.03
    cov = np.broadcast_to(np.eye(2) * sigma_px**2, (len(u), 2, 2)).copy()

    def values(c):
        return np.array([c.focal_length_mm * 1e3, c.principal_point_mm[0] * 1e3, c.principal_point_mm[1] * 1e3,
                         c.distortion.k1, c.distortion.k2])

    true_values = values(truth.camera)
    rng = np.random.default_rng(11)
    z = []
    for k in range(IN_FLIGHT_TRIALS):
        pre = calibrated_scene(dataclasses.replace(truth, scene=dataclasses.replace(truth.scene, seed=2000 + k)))
        cal = calibrate_in_flight(pre, u + rng.normal(0, sigma_px, len(u)), v + rng.normal(0, sigma_px, len(v)), cov,
                                  stars, R0=fm.R_cam_from_icrs)
        z.append((values(cal.scene.camera) - true_values) / np.sqrt(np.diag(cal.covariance)))
    z = np.array(z)
    lo, hi = stats.chi2.ppf([ALPHA / 2, 1 - ALPHA / 2], IN_FLIGHT_TRIALS) / IN_FLIGHT_TRIALS
    zq = stats.norm.ppf(1 - ALPHA / 2)
    for k in range(5):
        assert abs(z[:, k].mean()) <= zq / np.sqrt(IN_FLIGHT_TRIALS), (k, z[:, k].mean())
        assert lo <= np.mean(z[:, k] ** 2) <= hi, (k, np.mean(z[:, k] ** 2))


#: frames of the distortion-calibration check (a k1, k2 draw and centroid noise each)
DISTORTION_TRIALS = 400
#: the calibration's k1 sigma there: a one-sigma error moves the stars 0.071 px rms on the 8-degree half-field, 2.4x
#: the centroid noise (0.03 px), a pattern the global chi-square sees (k2's sigma is half of it)
DISTORTION_SIGMA_K1 = 3e-3
#: the global test's significance, whose rejection rate is tested
GLOBAL_TEST_ALPHA = 0.05


def _global_test_monte_carlo(sc, n_stars: int, half_field_deg: float, sigma_px: float, seed: int):
    """DISTORTION_TRIALS frames of the same stars, each with the team's calibration drawn (seed + k) and centroid
    noise: (frames the global test rejects at GLOBAL_TEST_ALPHA, errors (trials, 3), mean stated variances (3,))."""
    from stellarframe.adjust.interior_calibration import attitude_with_calibration, calibrated_scene
    from stellarframe.scenes.rotations import qian_angles

    fm, stars, u, v = _synthetic_stars(sc, n=n_stars, half_field_deg=half_field_deg)
    cov = np.broadcast_to(np.eye(2) * sigma_px**2, (len(u), 2, 2)).copy()
    truth = qian_angles(fm.R_cam_from_icrs)
    rng = np.random.default_rng(seed)
    err, pred, pvalue = [], [], []
    for k in range(DISTORTION_TRIALS):
        team = calibrated_scene(dataclasses.replace(sc, scene=dataclasses.replace(sc.scene, seed=seed + k)))
        assert team != sc
        sol = attitude_with_calibration(team, u + rng.normal(0, sigma_px, len(u)), v + rng.normal(0, sigma_px, len(v)),
                                        cov, stars, R0=fm.R_cam_from_icrs)
        d = np.array([sol.ra_rad, sol.dec_rad, sol.swing_rad]) - truth
        err.append((d + np.pi) % (2 * np.pi) - np.pi)
        pred.append(np.diag(sol.cov_euler_apriori_rad2))
        pvalue.append(sol.chi2_global_pvalue)
    return int(np.sum(np.array(pvalue) < GLOBAL_TEST_ALPHA)), np.array(err), np.mean(pred, axis=0)


def _assert_global_test_and_covariance(rejected, err, pred):
    """The global test rejects alpha of the frames (binomial 99.9 % band), and per angle the mean square error over
    the stated variance is in the chi-square band of the trials, the mean error within 3.29 standard errors."""
    from scipy import stats

    lo_n, hi_n = stats.binom.ppf([ALPHA / 2, 1 - ALPHA / 2], DISTORTION_TRIALS, GLOBAL_TEST_ALPHA)
    assert lo_n <= rejected <= hi_n, (rejected, lo_n, hi_n)
    lo, hi = stats.chi2.ppf([ALPHA / 2, 1 - ALPHA / 2], DISTORTION_TRIALS) / DISTORTION_TRIALS
    for k in range(3):
        assert lo <= np.mean(err[:, k] ** 2) / pred[k] <= hi, (k, np.sqrt(np.mean(err[:, k] ** 2) / pred[k]))
        assert abs(err[:, k].mean()) <= stats.norm.ppf(1 - ALPHA / 2) * np.sqrt(pred[k] / DISTORTION_TRIALS)


def test_a_distortion_calibrations_errors_are_in_the_covariance_and_in_the_global_chi_square():
    """A calibration's k1, k2 errors leave a radial pattern the attitude cannot take up. Adjusted as weighted unknowns
    (constrained to the calibrated values with their sigmas), the global chi-square test rejects alpha of the frames
    (its binomial 99.9 % band over the trials) and the stated covariance matches the Monte Carlo (each angle's mean
    square error over its stated variance in the chi-square band, the mean within 3.29 standard errors). Propagated
    after the fit instead (G Sigma G^T), the test rejected 86 % of these correctly calibrated frames and the right
    ascension's stated sigma was 1.26x too small."""
    sc = _scene(f"calibration.sigma_k1={DISTORTION_SIGMA_K1}", f"calibration.sigma_k2={DISTORTION_SIGMA_K1 / 2}",
                "camera.distortion.k1=-0.08")
    _assert_global_test_and_covariance(*_global_test_monte_carlo(sc, 100, 8.0, 0.03, 3000))


#: a site whose weather is barely known (pressure to 50 hPa, temperature to 20 K: a guess from the altitude and the
#: season): on the 8-degree half-field 35 deg from the zenith a one-sigma error of either leaves 0.017-0.021 px rms
#: of differential refraction that the attitude cannot take up (scripts: the weather Jacobian less its attitude
#: part), about twice the centroid noise below; at 5 hPa and 2 K it is 0.001 px, invisible to any test
POOR_WEATHER = ("calibration.sigma_pressure_hpa=50.0", "calibration.sigma_temperature_c=20.0",
                "sky.catalog_errors=false")
#: the centroid noise of the weather check (px)
WEATHER_CENTROID_PX = 0.01


def test_a_sites_weather_errors_are_in_the_covariance_and_in_the_global_chi_square():
    """A ground site's pressure and temperature errors scale the refraction correction, whose differential part
    across the field the attitude cannot take up. Adjusted as weighted unknowns (in sigmas, their derivatives the
    refraction correction's), the global test rejects alpha of the frames and the stated covariance matches the
    Monte Carlo, as for the distortion above: 19 of 400 frames rejected (band 7-36), sigma ratios 1.013 / 0.992 /
    1.019 (band 0.885-1.118), bias z +0.06 / -0.65 / +0.32. Propagated after the fit instead (G Sigma G^T), the
    test rejected 353 of these 400 correctly calibrated frames and the swing's stated sigma was 1.37x too large."""
    sc = load_scene(SCENES / "ground-calibration.toml", list(POOR_WEATHER))
    _assert_global_test_and_covariance(*_global_test_monte_carlo(sc, 100, 8.0, WEATHER_CENTROID_PX, 5000))


def test_a_common_centroid_shift_is_stated_as_the_shift_moves_the_attitude():
    """The PSF calibration's zero (a shift every centroid shares, measure/epsf_exposure_groups.py) joins the
    principal point's prior: the variance it adds to each angle is the square of what shifting every pixel by
    that sigma does to the solved attitude, and the campaign's analytic share (pipeline/campaign.py
    ``psf_zero_sigma_arcsec``, a rotation through the Euler angles' Jacobian) is the same figure."""
    from stellarframe.adjust.interior_calibration import attitude_with_calibration
    from stellarframe.measure.epsf import EffectivePsf
    from stellarframe.pipeline.campaign import psf_zero_sigma_arcsec
    from stellarframe.scenes.units import ARCSEC_PER_RAD

    sc = _scene()
    fm, stars, u, v = _synthetic_stars(sc)
    cov = np.broadcast_to(np.eye(2) * 0.03**2, (len(u), 2, 2)).copy()
    base = attitude_with_calibration(sc, u, v, cov, stars)
    for shift in ((0.3, 0.0), (0.0, 0.2)):
        stated = attitude_with_calibration(sc, u, v, cov, stars, common_shift_sigma_px=shift)
        added = np.diag(stated.cov_euler_apriori_rad2 - base.cov_euler_apriori_rad2)[:2]
        moved = attitude_with_calibration(sc, u + shift[0], v + shift[1], cov, stars)
        d = np.array([moved.ra_rad - base.ra_rad, moved.dec_rad - base.dec_rad])
        assert added == pytest.approx(d**2, rel=NARROW_FIELD_REL_TOL, abs=NARROW_FIELD_REL_TOL * float(d @ d))
        epsf = EffectivePsf(np.zeros((3, 3)), 6, 0, True, 1.0, zero_sigma_px=shift)
        rec = {"R_cam_from_icrs": base.R_cam_from_icrs, "dec_deg": float(np.degrees(base.dec_rad))}
        share = psf_zero_sigma_arcsec(rec, epsf, sc)
        assert [share["ra"], share["dec"]] == pytest.approx(np.abs(d) * ARCSEC_PER_RAD, rel=NARROW_FIELD_REL_TOL,
                                                             abs=NARROW_FIELD_REL_TOL * float(np.hypot(*d)) * ARCSEC_PER_RAD)
