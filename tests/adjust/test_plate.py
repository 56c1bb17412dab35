"""The plate model's analytic Jacobian (adjust/plate_model.py) against central differences of the model itself
(adjust/plate.py project_plate), and the plate fit against SciPy's least squares."""

from __future__ import annotations

import numpy as np
import pytest

from stellarframe.adjust.plate import project_plate
from stellarframe.adjust.plate_model import plate_residuals
from stellarframe.scenes.rotations import rotvec_matrix

#: central differences at step 1e-7 of a model of ~1500 px: truncation ~1e-11 px, rounding ~1e-6 px per unit
#: parameter; the Jacobian's entries reach 1.6e3 px per unit
FD_ABS_TOL_PX = 2e-5
#: the compiled residuals against project_plate: the same arithmetic but for the rotation's rounding (Rodrigues'
#: formula written out against SciPy's), ~1e-16 of a 1500 px focal length
RESIDUAL_AGREEMENT_PX = 1e-9


@pytest.mark.parametrize("rotvec", [[0.0, 0.0, 0.0], [1e-8, -2e-8, 0.0], [0.01, -0.02, 0.03], [0.4, 0.2, -0.9]])
def test_plate_jacobian_matches_differences(rotvec):
    rng = np.random.default_rng(7)
    R0 = rotvec_matrix(np.array([0.3, -1.0, 2.0]))
    xy = rng.uniform(-0.15, 0.15, (25, 2))
    cam = np.column_stack([xy, np.ones(25)])
    cam /= np.linalg.norm(cam, axis=1)[:, None]
    p = np.concatenate([rotvec, [0.01, -0.05, 0.02]])
    dirs = cam @ (rotvec_matrix(p[:3]) @ R0)          # the stars near the boresight at p
    f0, cx, cy = 1500.0, 300.0, 200.0
    # whitening by the identity and zero measurements: the residuals are minus the model, interleaved (u, v)
    L = np.broadcast_to(np.eye(2), (25, 2, 2)).copy()
    zero = np.zeros(25)

    def model(q, k1=True, k2=True):
        R = rotvec_matrix(q[:3]) @ R0
        return np.stack(project_plate(R, dirs, f0 * (1 + q[3]), q[4] if k1 else 0.0, q[5] if k2 else 0.0, cx, cy), 1)

    r, J = plate_residuals(p, R0, dirs, f0, cx, cy, True, True, zero, zero, L, True)
    np.testing.assert_allclose(-r.reshape(25, 2), model(p), rtol=0, atol=RESIDUAL_AGREEMENT_PX)
    h = 1e-7
    numeric = np.stack([(model(p + e) - model(p - e)) / (2 * h) for e in np.eye(6) * h], 2)
    assert J.shape == (50, 6)
    np.testing.assert_allclose(-J.reshape(25, 2, 6), numeric, rtol=0, atol=FD_ABS_TOL_PX)
    # without k2, without k1: the columns drop out, and the model is the one without them
    q = np.concatenate([p[:4], [0.0, 0.0]])
    r4, J4 = plate_residuals(p[:4], R0, dirs, f0, cx, cy, False, False, zero, zero, L, True)
    np.testing.assert_allclose(-r4.reshape(25, 2), model(q, False, False), rtol=0, atol=RESIDUAL_AGREEMENT_PX)
    numeric4 = np.stack([(model(q + e, False, False) - model(q - e, False, False)) / (2 * h) for e in np.eye(6)[:4] * h], 2)
    np.testing.assert_allclose(-J4.reshape(25, 2, 4), numeric4, rtol=0, atol=FD_ABS_TOL_PX)
    # a whitening that is not the identity: r = L^T e, J = -L^T d(model)
    Lw = np.array([[2.0, 0.0], [0.5, 3.0]])
    uv = model(p) + rng.normal(0, 0.3, (25, 2))
    rw, Jw = plate_residuals(p, R0, dirs, f0, cx, cy, True, True, uv[:, 0].copy(), uv[:, 1].copy(),
                             np.broadcast_to(Lw, (25, 2, 2)).copy(), True)
    np.testing.assert_allclose(rw.reshape(25, 2), (uv - model(p)) @ Lw, rtol=0, atol=RESIDUAL_AGREEMENT_PX * 4)
    np.testing.assert_allclose(Jw.reshape(25, 2, 6), -np.einsum("ji,njk->nik", Lw, numeric), rtol=0,
                               atol=FD_ABS_TOL_PX * 4)


#: both minimisers converge to 1e-6 of each parameter's sigma or better; 1e-4 sigma is far below any difference
#: a user could see and far above the convergence left in either
SAME_MINIMUM_TOL_SIGMA = 1e-4
#: the two minima's chi-square agree to this (relative): both stop within 1e-6 sigma of the minimum, where the
#: chi-square differs from it by ~1e-12 of itself
SAME_MINIMUM_CHI2_RTOL = 1e-9


def test_solve_plate_reaches_scipys_least_squares_minimum():
    """The plate solution's own Levenberg-Marquardt against ``scipy.optimize.least_squares`` (MINPACK's LM, tight
    tolerances) on the same whitened problem: a 60-star frame with centroid noise, a 0.2 deg start error, focal
    length and k1 free, and one misidentified star 40 px off (the robust start passes it by; the least-squares
    minimum both reach includes it). Without the robust start, the same minimum."""
    from scipy.optimize import least_squares

    from stellarframe.adjust.plate import solve_plate

    rng = np.random.default_rng(11)
    R_true = rotvec_matrix(np.array([0.5, -0.8, 1.9]))
    n = 60
    xy = rng.uniform(-0.15, 0.15, (n, 2))
    cam = np.column_stack([xy, np.ones(n)])
    cam /= np.linalg.norm(cam, axis=1)[:, None]
    dirs = cam @ R_true
    f_true, k1_true, cx, cy = 1500.0, -0.05, 256.0, 256.0
    u, v = project_plate(R_true, dirs, f_true, k1_true, 0.0, cx, cy)
    sig = rng.uniform(0.1, 0.4, n)
    u = u + rng.normal(0, 1, n) * sig
    v = v + rng.normal(0, 1, n) * sig
    u[7] += 40.0
    cov = np.zeros((n, 2, 2))
    cov[:, 0, 0] = cov[:, 1, 1] = sig**2
    R0 = rotvec_matrix(np.radians([0.2, -0.1, 0.15])) @ R_true
    sol = solve_plate(dirs, u, v, cov, cx, cy, 1490.0, R0, fit_k1=True)

    def resid(p):
        R = rotvec_matrix(p[:3]) @ R0
        pu, pv = project_plate(R, dirs, 1490.0 * (1 + p[3]), p[4], 0.0, cx, cy)
        return np.concatenate([(u - pu) / sig, (v - pv) / sig])

    ref = least_squares(resid, np.zeros(5), method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14)
    R_ref = rotvec_matrix(ref.x[:3]) @ R0
    # the attitude's difference as a small rotation, the focal length and k1, each in units of its sigma
    d_rot = np.array(cv2_rodrigues(sol.R_cam_from_icrs @ R_ref.T))
    sig_rot = np.sqrt(np.diag(sol.cov_params)[:3])
    assert np.all(np.abs(d_rot) / sig_rot < SAME_MINIMUM_TOL_SIGMA)
    f_ref = 1490.0 * (1 + ref.x[3])
    assert abs(sol.f_px - f_ref) / (1490.0 * np.sqrt(sol.cov_params[3, 3])) < SAME_MINIMUM_TOL_SIGMA
    assert abs(sol.k1 - ref.x[4]) / np.sqrt(sol.cov_params[4, 4]) < SAME_MINIMUM_TOL_SIGMA
    np.testing.assert_allclose(sol.chi2, ref.fun @ ref.fun, rtol=SAME_MINIMUM_CHI2_RTOL)
    # the same without the robust start, from the same attitude
    sol2 = solve_plate(dirs, u, v, cov, cx, cy, 1490.0, R0, fit_k1=True, robust_start=False)
    np.testing.assert_allclose(sol2.chi2, sol.chi2, rtol=SAME_MINIMUM_CHI2_RTOL)


def cv2_rodrigues(R):
    import cv2

    return cv2.Rodrigues(np.ascontiguousarray(R))[0].ravel()
