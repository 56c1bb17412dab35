"""The plate model's analytic Jacobian (adjust/plate.py) against central differences of the model itself."""

from __future__ import annotations

import numpy as np
import pytest

from stellarframe.adjust.plate import plate_jacobian, project_plate
from stellarframe.scenes.rotations import rotvec_matrix

#: central differences at step 1e-7 of a model of ~1500 px: truncation ~1e-11 px, rounding ~1e-6 px per unit
#: parameter; the Jacobian's entries reach 1.6e3 px per unit
FD_ABS_TOL_PX = 2e-5


@pytest.mark.parametrize("rotvec", [[0.0, 0.0, 0.0], [1e-8, -2e-8, 0.0], [0.01, -0.02, 0.03], [0.4, 0.2, -0.9]])
def test_plate_jacobian_matches_differences(rotvec):
    rng = np.random.default_rng(7)
    R0 = rotvec_matrix(np.array([0.3, -1.0, 2.0]))
    xy = rng.uniform(-0.15, 0.15, (25, 2))
    cam = np.column_stack([xy, np.ones(25)])
    cam /= np.linalg.norm(cam, axis=1)[:, None]
    p = np.concatenate([rotvec, [0.01, -0.05, 0.02]])
    dirs = cam @ (rotvec_matrix(p[:3]) @ R0)          # the stars near the boresight at p
    f0 = 1500.0

    def model(q):
        R = rotvec_matrix(q[:3]) @ R0
        return np.stack(project_plate(R, dirs, f0 * (1 + q[3]), q[4], q[5], 300.0, 200.0), 1)

    J = plate_jacobian(rotvec_matrix(p[:3]) @ R0, dirs, f0 * (1 + p[3]), p[4], p[5], p[:3], f0, True, True)
    h = 1e-7
    numeric = np.stack([(model(p + e) - model(p - e)) / (2 * h) for e in np.eye(6) * h], 2)
    assert J.shape == (25, 2, 6)
    np.testing.assert_allclose(J, numeric, rtol=0, atol=FD_ABS_TOL_PX)
    # without k2, without k1: the columns drop out in order
    J4 = plate_jacobian(rotvec_matrix(p[:3]) @ R0, dirs, f0 * (1 + p[3]), p[4], p[5], p[:3], f0, False, False)
    np.testing.assert_array_equal(J4, J[:, :, :4])
