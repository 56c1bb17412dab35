"""Each error source's share of the combined adjustment's covariance (adjust/gauss_helmert.py
``group_covariances``, adjust/frame_adjustment.py ``source_covariances``; GOPSS 3.4.2's single-model analysis).

- The shares add up to the solution's own covariance.
- Each share is what that source alone does: draws of that source only (adjust/frame_adjustment.py
  ``simulate_observations(sources=...)``), solved by the full adjustment, scatter as the share says. The test is
  the mean Mahalanobis distance of the landmarks' errors in the share's range (chi-square with the share's rank
  per draw): with 150 draws it fails for a share 25 % off in variance (the orbit's, rank 6; the photo
  coordinates', rank 15, at 12 %).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from stellarframe.adjust.frame_adjustment import build_and_solve, simulate_observations, source_covariances
from stellarframe.adjust.gopss_cases import design_from_scene
from stellarframe.scenes.loader import load_scene

from ..conftest import SCENES

#: the shares' sum against the solution's covariance, relative to its largest element (float64 round-off of
#: N^-1 N_g N^-1 over sources spanning 20 decades of scale after equilibration)
SUM_REL = 1e-7
#: draws per source: the mean of chi-square(r) / r over n draws has a standard error sqrt(2 / (r n))
DRAWS = 150
#: the mean normalised distance lies within this many of its standard errors of 1 (false alarm 6e-5 per source)
SE_MAX = 4.0
#: eigenvalues of a share below this fraction of its largest are outside its range (the orbit's share has rank 6
#: in the 15 landmark coordinates; the rest is round-off)
RANK_REL = 1e-9


@pytest.fixture(scope="module")
def problem():
    design = design_from_scene(load_scene(SCENES / "gopss-three-photo.toml"))
    obs = simulate_observations(design, np.random.default_rng(5))
    sol = build_and_solve(design, obs)
    return design, obs, sol, source_covariances(design, obs, sol)


def test_the_shares_add_up_to_the_solution_covariance(problem):
    design, _, sol, shares = problem
    assert set(shares) == {"image", "calibration", "orbit", "attitude"}  # no control, no altimeter in this case
    g = sum(s[0] for s in shares.values())
    p = sum(s[1] for s in shares.values())
    d = np.sqrt(np.diag(sol.cov_global))
    assert np.max(np.abs(g - sol.cov_global) / np.outer(d, d)) < SUM_REL
    assert np.max(np.abs(p - sol.cov_points)) < SUM_REL * np.max(np.abs(sol.cov_points))
    for s in shares.values():  # each share is a covariance
        assert np.all(np.linalg.eigvalsh(s[1]) > -SUM_REL * np.max(np.abs(sol.cov_points)))


@pytest.mark.slow
@pytest.mark.parametrize("source", ["image", "orbit", "attitude"])
def test_each_share_is_what_that_source_alone_does(problem, source):
    design, _, sol, shares = problem
    n1 = sol.x_global.size
    C = shares[source][2][n1:, n1:]  # all points' coordinates with their cross terms (3 n, 3 n)
    w, V = np.linalg.eigh(C)
    keep = w > RANK_REL * w.max()
    r = int(keep.sum())
    d2 = []
    rng = np.random.default_rng(11)
    for _ in range(DRAWS):
        obs = simulate_observations(design, rng, sources=(source,))
        e = (build_and_solve(design, obs, covariance=False).points - design.points_true).ravel()
        y = V[:, keep].T @ e
        d2.append(float(np.sum(y * y / w[keep])) / r)
    se = math.sqrt(2.0 / (r * DRAWS))
    assert abs(np.mean(d2) - 1.0) < SE_MAX * se, (source, r, np.mean(d2), se)
