"""Baarda's data snooping on the combined adjustment's photo observations (adjust/data_snooping.py).

- The residuals' stated covariance is the linear propagation of every error the adjustment has (the photo
  coordinates' own, the shared sources', the priors') through the whole solve, its gain taken by finite
  differences of whole solves: an oracle that does not use the module's algebra. The shared sources' cross terms
  matter: without them the stated sigmas are other numbers.
- Under the model the w's are standard normal: draws of every error source, shared ones included, give each
  coordinate's w a mean square within its chi-square band and the draws' mean w^2 within 3.29 standard errors of 1.
- A blunder is found: a target misread by 25 sigma in one frame (the observation with the most redundancy) is the
  one observation snooping removes, and the solution is then the adjustment without it; a landmark on two frames
  is reported, not removed.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import stats

from stellarframe.adjust.data_snooping import photo_w_tests, snoop, w_critical, without_observation
from stellarframe.adjust.frame_adjustment import build_and_solve, simulate_observations
from stellarframe.adjust.gopss_cases import design_from_scene
from stellarframe.scenes.loader import load_scene

from ..conftest import SCENES
from .shared_sources import interpolation_like_sources

#: the finite-difference gain against the adjustment's linearisation: the solves converge to ~1e-4 of a sigma
#: (adjust/frame_adjustment.py ``assemble``); a step of 1e-3 of a sigma's size leaves ~1e-4 relative in a gain, and
#: a residual's variance is a difference of two such terms (redundancy numbers down to ~0.1)
GAIN_REL = 5e-3
#: finite-difference steps in units of each input's sigma: well inside the linear range, far above the floor
STEP_SIGMAS = 1e-3
#: Monte Carlo draws (every source drawn, shared ones included)
DRAWS = 150
#: two-sided significance of the Monte Carlo's tests (the suite's convention for statistical tests)
ALPHA = 0.001
#: the blunder: this many of the observation's sigmas, far beyond any snooping threshold
BLUNDER_SIGMAS = 25.0


@pytest.fixture(scope="module")
def problem():
    """The three-photo case (5 landmarks on 3 frames) with every observation sharing two of six sources at
    interpolation-like weights, as a reseau cell's crosses are shared."""
    design = design_from_scene(load_scene(SCENES / "gopss-three-photo.toml"))
    n = len(design.visible)
    shared, L = interpolation_like_sources(n, 1.2 * design.sigma_image_mm, np.random.default_rng(11))
    own_only = np.broadcast_to(np.eye(2) * design.sigma_image_mm**2, (n, 2, 2)).copy()
    booked = own_only + np.einsum("k,ab->kab", np.sum(L**2, axis=1), np.eye(2))
    return design, shared, L, own_only, booked


def _draw(problem, rng):
    design, shared, L, own_only, booked = problem
    obs = simulate_observations(design, rng, photo_cov_mm2=own_only)
    return dataclasses.replace(obs, photo_mm=obs.photo_mm + L @ rng.standard_normal((L.shape[1], 2)),
                               photo_cov_mm2=booked, shared=shared)


def test_the_residuals_covariance_is_the_propagation_of_every_error(problem):
    design, shared, L, own_only, booked = problem
    obs = _draw(problem, np.random.default_rng(3))
    sol = build_and_solve(design, obs)
    tests = photo_w_tests(design, obs, sol)
    n = len(design.visible)

    def residuals(o):
        s = build_and_solve(design, o, covariance=False)
        return np.array([s.residuals[k] for k in range(n)]).ravel()

    # every input the adjustment has, as (perturb(obs, delta), the size of its unit draw): photo coordinates and
    # each prior's components (the columns of its covariance's Cholesky factor)
    columns = []
    for k in range(n):
        for c in range(2):
            def photo(o, d, k=k, c=c):
                p = o.photo_mm.copy()
                p[k, c] += d
                return dataclasses.replace(o, photo_mm=p)
            columns.append((photo, design.sigma_image_mm))
    priors = [("interior_prior", np.diag([design.sigma_pp_mm, design.sigma_pp_mm, design.sigma_f_mm])),
              ("station_prior", np.linalg.cholesky(design.elements_cov)),
              ("angle_prior", np.linalg.cholesky(design.angle_cov))]
    for name, chol in priors:
        for j in range(chol.shape[1]):
            unit = chol[:, j] / np.linalg.norm(chol[:, j])

            def prior(o, d, name=name, col=unit):
                v = np.asarray(getattr(o, name), float)
                return dataclasses.replace(o, **{name: (v.ravel() + d * col).reshape(v.shape)})
            columns.append((prior, np.linalg.norm(chol[:, j])))
    gains = []
    for perturb, size in columns:
        h = STEP_SIGMAS * size
        gains.append((residuals(perturb(obs, h)) - residuals(perturb(obs, -h))) / (2 * h) * size)
    K = np.array(gains).T  # (2 n, inputs): each input's unit-sigma draw's effect on the residuals
    n_photo = 2 * n
    # the photo inputs' covariance in units of sigma_image: own (identity) plus the shared sources' L L'
    Sx = np.eye(n_photo) + np.kron(L @ L.T, np.eye(2)) / design.sigma_image_mm**2
    Kp, Kq = K[:, :n_photo], K[:, n_photo:]
    # the priors' columns are already whitened (a Cholesky column each): their covariance is the identity
    q_oracle = np.einsum("ij,jk,ik->i", Kp, Sx, Kp) + np.einsum("ij,ij->i", Kq, Kq)
    q = tests.sigma_v_mm.ravel() ** 2
    assert np.max(np.abs(q / q_oracle - 1.0)) < GAIN_REL
    # and the shared cross terms matter: without them the stated sigmas are other numbers
    plain = photo_w_tests(design, dataclasses.replace(obs, shared=None), sol).sigma_v_mm.ravel() ** 2
    assert np.max(np.abs(plain / q_oracle - 1.0)) > 20 * GAIN_REL


def test_under_the_model_the_w_are_standard_normal(problem):
    design = problem[0]
    rng = np.random.default_rng(7)
    w2 = np.array([photo_w_tests(design, o, build_and_solve(design, o)).w.ravel() ** 2
                   for o in (_draw(problem, rng) for _ in range(DRAWS))])  # (draws, 2 n)
    # each coordinate's mean square: chi-square(DRAWS) / DRAWS, a two-sided band at ALPHA
    lo, hi = stats.chi2.ppf([ALPHA / 2, 1 - ALPHA / 2], DRAWS) / DRAWS
    ms = w2.mean(axis=0)
    assert np.all((ms > lo) & (ms < hi)), (ms.min(), ms.max(), lo, hi)
    # the draws' mean w^2 (the coordinates of one draw are correlated; the draws are independent): within
    # 3.29 standard errors of 1
    per_draw = w2.mean(axis=1)
    z = (per_draw.mean() - 1.0) / (per_draw.std(ddof=1) / np.sqrt(DRAWS))
    assert abs(z) < -stats.norm.ppf(ALPHA / 2), z


def test_snooping_removes_a_blunder_and_only_it(problem):
    design, shared, L, own_only, booked = problem
    obs = _draw(problem, np.random.default_rng(5))
    clean = snoop(design, obs)
    assert clean.rejected == () and clean.stopped == ""
    assert clean.tests.worst()[1] <= w_critical(0.001)
    # across the track (y): a landmark's three y observe its cross-track place alone, redundancy 2, and a blunder
    # in one shows in its own residual most. Along the track its three x observe its along-track place and its
    # height (parallax): redundancy 1, the three rays' residuals one number, and no test can tell which ray erred
    # (docs/mission.md "Data snooping"); the observation the adjustment checks best in y is taken
    k = int(np.argmax(clean.tests.redundancy[:, 1]))
    bad = obs.photo_mm.copy()
    bad[k, 1] += BLUNDER_SIGMAS * np.sqrt(booked[k, 1, 1])
    snooped = snoop(design, dataclasses.replace(obs, photo_mm=bad))
    frame, point = design.visible[k]
    assert [(r.frame, r.point_id, r.axis) for r in snooped.rejected] == [(frame, design.point_ids[point], "y")]
    assert snooped.rejected[0].w > 5 * w_critical(0.001)
    assert list(snooped.kept) == [i for i in range(len(design.visible)) if i != k]
    d2, o2 = without_observation(design, dataclasses.replace(obs, photo_mm=bad), k)
    ref = build_and_solve(d2, o2)
    assert np.array_equal(snooped.solution.points, ref.points)
    assert np.array_equal(snooped.solution.x_global, ref.x_global)


def test_a_landmark_on_two_frames_is_reported_not_removed(problem):
    design, shared, L, own_only, booked = problem
    obs = _draw(problem, np.random.default_rng(5))
    point = design.visible[4][1]
    # the landmark's third ray removed: it is on two frames, where a blunder in one cannot be told from the other
    third = [i for i, (_, p) in enumerate(design.visible) if p == point][-1]
    d2, o2 = without_observation(design, obs, third)
    k = [i for i, (_, p) in enumerate(d2.visible) if p == point][0]
    bad = o2.photo_mm.copy()
    bad[k, 1] += BLUNDER_SIGMAS * np.sqrt(booked[k, 1, 1])
    snooped = snoop(d2, dataclasses.replace(o2, photo_mm=bad))
    assert snooped.rejected == ()
    assert "on 2 frames" in snooped.stopped and design.point_ids[point] in snooped.stopped
    assert len(snooped.kept) == len(d2.visible)
