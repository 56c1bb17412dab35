"""The least-squares attitude: Jacobians, Monte Carlo consistency, data snooping, refusals,
self-calibration and an outside cross-check (scipy's Rotation.align_vectors)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stellarframe.adjust import precision as P
from stellarframe.adjust.attitude import AttitudeError, design_rotvec, euler_jacobian, solve_attitude
from stellarframe.adjust.montecarlo import consistency
from stellarframe.scenes.rotations import (R_cam_from_icrs_qian, attitude_from_R_cam_from_icrs, rotvec_matrix)

F_MM = 125.63
D_MM = F_MM / 6
#: docs/targets.md, Attitude and predicted precision: empirical / predicted sigma within [0.95, 1.05];
#: with 4000 trials the ratio's own
#: standard error is 1.1 %, so the band is 4.4 of those
RATIO_BAND = (0.95, 1.05)
MC_TRIALS = 4000
#: chi-square test at 5 %: rejection rate 5 % +- 1.5 % (binomial sigma at 4000 trials: 0.34 %)
CHI2_RATE_BAND = (0.035, 0.065)


def _stars(xy, R, f=F_MM):
    X = np.concatenate([np.asarray(xy) / f, np.ones((len(xy), 1))], 1)
    return (X / np.linalg.norm(X, axis=1, keepdims=True)) @ R


def test_design_and_euler_jacobians_match_finite_differences():
    R = R_cam_from_icrs_qian(*np.radians([120.0, 25.0, 3.0]))
    s = _stars(np.random.default_rng(0).uniform(-D_MM, D_MM, (10, 2)), R)
    h = 1e-7
    X = s @ R.T
    A = design_rotvec(X, F_MM)
    for k in range(3):
        e = np.zeros(3); e[k] = h
        Xp, Xm = s @ (rotvec_matrix(e) @ R).T, s @ (rotvec_matrix(-e) @ R).T
        num = (F_MM * Xp[:, :2] / Xp[:, 2:] - F_MM * Xm[:, :2] / Xm[:, 2:]) / (2 * h)
        assert np.allclose(A[:, :, k], num, rtol=1e-6, atol=1e-6)
        ap, am = (np.array(attitude_from_R_cam_from_icrs(rotvec_matrix(x) @ R)) for x in (e, -e))
        assert np.allclose(euler_jacobian(R)[:, k], (ap - am) / (2 * h), atol=1e-7)


@pytest.mark.parametrize("n", [5, 9, 25])
@pytest.mark.parametrize("dec_deg", [0.0, 25.0, 70.0, 89.9])
def test_monte_carlo_sigmas_are_honest(n, dec_deg):
    rng = np.random.default_rng(n * 1000 + int(dec_deg * 10))
    xy = P.layout_grid(n, D_MM) if n in (9, 25) else rng.uniform(-D_MM, D_MM, (n, 2))
    r = consistency(xy, F_MM, np.radians(120.0), np.radians(dec_deg), np.radians(3.0), 5.0, MC_TRIALS,
                    seed=n + int(dec_deg * 10))
    for angle, ratio in r.ratio.items():
        assert RATIO_BAND[0] <= ratio <= RATIO_BAND[1], (angle, ratio)
    assert CHI2_RATE_BAND[0] <= r.chi2_reject_rate <= CHI2_RATE_BAND[1], r.chi2_reject_rate


def test_data_snooping_finds_blunders():
    """20 % of the stars with 10-sigma gross errors: >= 95 % found, solution within 3 sigma."""
    rng = np.random.default_rng(11)
    truth = np.radians([120.0, 25.0, 3.0])
    R = R_cam_from_icrs_qian(*truth)
    sigma = 5e-3
    found = total = false_alarms = 0
    for trial in range(40):
        n = 25
        xy = rng.uniform(-D_MM, D_MM, (n, 2))
        s = _stars(xy, R)
        obs = xy + rng.normal(0, sigma, (n, 2))
        bad = rng.choice(n, 5, replace=False)
        ang = rng.uniform(0, 2 * np.pi, 5)
        obs[bad] += 10 * sigma * np.stack([np.cos(ang), np.sin(ang)], 1)
        sol = solve_attitude(s, obs[:, 0], obs[:, 1], np.tile(np.eye(2) * sigma**2, (n, 1, 1)), F_MM, R,
                             snooping=True)
        found += len(set(sol.rejected) & set(bad))
        false_alarms += len(set(sol.rejected) - set(bad))
        total += len(bad)
        err = np.array([sol.ra_rad, sol.dec_rad, sol.swing_rad]) - truth
        sig = np.sqrt(np.diag(sol.cov_euler_apriori_rad2))
        assert np.all(np.abs(err) < 3 * sig + 1e-15), (trial, err / sig)
    assert found / total >= 0.95, (found, total)
    assert false_alarms <= 0.02 * 40 * 20  # at alpha0 = 0.1 % per test, a handful at most


def test_refuses_too_few_and_degenerate_stars():
    R = np.eye(3)
    one = np.array([[0.0, 0.0, 1.0]])
    with pytest.raises(AttitudeError, match="at least 2"):
        solve_attitude(one, [0.0], [0.0], np.eye(2)[None] * 1e-6, F_MM, R)
    same = np.repeat(one, 4, axis=0)
    with pytest.raises(AttitudeError, match="collinear"):
        solve_attitude(same, np.zeros(4), np.zeros(4), np.tile(np.eye(2) * 1e-6, (4, 1, 1)), F_MM, R)
    with pytest.raises(AttitudeError, match="positive definite"):
        solve_attitude(np.array([[0, 0, 1.0], [0.01, 0, 1]]), [0, 1.2], [0, 0], np.zeros((2, 2, 2)), F_MM, R)


def test_two_stars_determine_the_attitude():
    R = R_cam_from_icrs_qian(*np.radians([10.0, -40.0, 30.0]))
    xy = np.array([[-10.0, 5.0], [12.0, -3.0]])
    sol = solve_attitude(_stars(xy, R), xy[:, 0], xy[:, 1], np.tile(np.eye(2) * 1e-6, (2, 1, 1)), F_MM,
                         rotvec_matrix([0.01, -0.02, 0.03]) @ R)
    assert np.allclose(sol.R_cam_from_icrs, R, atol=1e-12) and sol.redundancy == 1


def test_near_the_pole_nothing_breaks():
    R = R_cam_from_icrs_qian(*np.radians([200.0, 89.9, 10.0]))
    xy = P.layout_grid(9, D_MM)
    sol = solve_attitude(_stars(xy, R), xy[:, 0], xy[:, 1], np.tile(np.eye(2) * 25e-6, (9, 1, 1)), F_MM,
                         rotvec_matrix([0.01, 0.01, 0.02]) @ R)
    assert np.all(np.isfinite(sol.cov_euler_rad2))
    assert np.degrees(sol.dec_rad) == pytest.approx(89.9, abs=1e-9)
    # alpha0 + kappa0 couple at the pole: their errors are strongly anti-correlated... but the sum is fine
    c = sol.cov_euler_apriori_rad2
    rho = c[0, 2] / np.sqrt(c[0, 0] * c[2, 2])
    assert abs(rho) > 0.99


def test_covariance_matches_scipy_align_vectors_sensitivity():
    """Rotation.align_vectors' sensitivity matrix x sigma^2 is the rotation-vector covariance of
    frame A (the camera); in a narrow field, film-coordinate errors sigma are angles sigma/f."""
    f = 1000.0
    d = f / 40  # 1.4 deg half-field: cos^2 of the field angle within 0.1 % of 1
    R = R_cam_from_icrs_qian(*np.radians([40.0, 50.0, -20.0]))
    xy = np.random.default_rng(2).uniform(-d, d, (30, 2))
    s = _stars(xy, R, f)
    sigma_mm = 2e-3
    sol = solve_attitude(s, xy[:, 0], xy[:, 1], np.tile(np.eye(2) * sigma_mm**2, (30, 1, 1)), f, R)
    b_cam = s @ R.T
    rot, rssd, sens = Rotation.align_vectors(b_cam, s, return_sensitivity=True)
    assert np.allclose(rot.as_matrix(), R, atol=1e-12)
    cov_rv = sens * (sigma_mm / f) ** 2
    J = euler_jacobian(R)
    ours = np.sqrt(np.diag(sol.cov_euler_apriori_rad2))
    theirs = np.sqrt(np.diag(J @ cov_rv @ J.T))
    assert np.allclose(ours, theirs, rtol=0.02)


def test_self_calibration_recovers_focal_length_and_principal_point():
    f_true, x0, y0 = F_MM + 0.05, 0.02, -0.03
    R = R_cam_from_icrs_qian(*np.radians([300.0, -10.0, 45.0]))
    rng = np.random.default_rng(5)
    xy_ideal = rng.uniform(-D_MM, D_MM, (200, 2))
    s = _stars(xy_ideal, R, f_true)
    sigma = 1e-3
    obs = xy_ideal + np.array([x0, y0]) + rng.normal(0, sigma, xy_ideal.shape)
    sol = solve_attitude(s, obs[:, 0], obs[:, 1], np.tile(np.eye(2) * sigma**2, (200, 1, 1)), F_MM, R,
                         self_calibrate=True)
    cal = sol.calibration
    assert abs(cal["f_mm"] - f_true) < 4 * cal["sigma_f_mm"]
    assert abs(cal["x0_mm"] - x0) < 4 * cal["sigma_x0_mm"] and abs(cal["y0_mm"] - y0) < 4 * cal["sigma_y0_mm"]
    assert 0.2 < sol.m0_um < 5  # without calibration the 50 um focal-length error would dominate
