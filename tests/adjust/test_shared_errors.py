"""Errors the photo observations share (adjust/shared_errors.py) in the combined adjustment's covariance.

- Closed form: the mean of n observations that share one error source of sigma_s, each with its own sigma, has
  variance sigma^2 / n + sigma_s^2; booked as independent it would be (sigma^2 + sigma_s^2) / n.
- The frame adjustment's covariance with shared errors is the linear propagation of the full observation
  covariance (own + shared cross terms) through the estimator, the estimator's gain taken by finite
  differences of whole solves: an oracle that does not use the module's algebra.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from stellarframe.adjust.frame_adjustment import build_and_solve, photo_gains, simulate_observations, source_covariances
from stellarframe.adjust.gopss_cases import design_from_scene
from stellarframe.adjust.shared_errors import SharedErrors, shared_covariance, source_part
from stellarframe.scenes.loader import load_scene

from ..conftest import SCENES
from .shared_sources import interpolation_like_sources

#: float64 round-off of the closed form (a handful of products of O(1) numbers)
CLOSED_FORM_REL = 1e-12
#: the finite-difference gain against the adjustment's linearisation: the solves converge to ~1e-4 of a sigma
#: (adjust/frame_adjustment.py ``assemble``), a step of 1e-3 mm leaves ~1e-4 relative in a gain
GAIN_REL = 2e-3
#: photo-coordinate step of the finite differences (mm): 1 um, well inside the linear range, far above the floor
STEP_MM = 1e-3


def test_a_shared_source_does_not_average_out():
    n, sigma, sigma_s = 7, 2.0, 0.5
    own = sigma**2 + sigma_s**2  # what each observation books: its own part and its share of the common source
    # the mean of n 2-D observations of a 2-vector: N = n / own, T_k = I / own
    Ninv = np.eye(2) * own / n
    T = np.broadcast_to(np.eye(2) / own, (n, 2, 2))
    shared = SharedErrors(("common",), np.array([sigma_s]), tuple(((0, 1.0),) for _ in range(n)))
    C = Ninv + shared_covariance(Ninv, T, shared)
    assert np.allclose(C, np.eye(2) * (sigma**2 / n + sigma_s**2), rtol=CLOSED_FORM_REL, atol=0)


@pytest.fixture(scope="module")
def shared_problem():
    design = design_from_scene(load_scene(SCENES / "gopss-three-photo.toml"))
    n = len(design.visible)
    rng = np.random.default_rng(11)
    shared, L = interpolation_like_sources(n, 0.6 * design.sigma_image_mm, rng)
    own = np.array([np.eye(2) * (design.sigma_image_mm**2 + np.sum(L[k] ** 2)) for k in range(n)])
    obs = dataclasses.replace(simulate_observations(design, rng, sources=(), photo_cov_mm2=own), shared=shared)
    return design, obs, own, shared


def _state(s):
    """A solution's parameters as one vector: globals first, then each point's 3 (photo_gains' order)."""
    return np.concatenate([s.x_global, s.points.ravel()])


def _source_loadings(shared: SharedErrors, n_obs: int, sources) -> np.ndarray:
    """(2 n_obs, 2 m): the photo coordinates' errors per unit error of the ``sources`` (m), axes interleaved."""
    L = np.zeros((2 * n_obs, 2 * len(sources)))
    col = {int(s): i for i, s in enumerate(sources)}
    for k, ld in enumerate(shared.loadings):
        for s, w in ld:
            if int(s) in col:
                i = col[int(s)]
                L[2 * k:2 * k + 2, 2 * i:2 * i + 2] = w * np.eye(2)
    return L


@pytest.fixture(scope="module")
def finite_difference_gain(shared_problem):
    """The estimator's gain (n, 2 n_obs) by central differences of whole solves: the oracle that does not use the
    module's algebra."""
    design, obs, _, _ = shared_problem
    n_obs = len(design.visible)
    base = build_and_solve(design, obs, covariance=False)
    K = np.zeros((_state(base).size, 2 * n_obs))
    for k in range(n_obs):
        for c in range(2):
            p, m = obs.photo_mm.copy(), obs.photo_mm.copy()
            p[k, c] += STEP_MM
            m[k, c] -= STEP_MM
            K[:, 2 * k + c] = (_state(build_and_solve(design, dataclasses.replace(obs, photo_mm=p), covariance=False))
                               - _state(build_and_solve(design, dataclasses.replace(obs, photo_mm=m), covariance=False))
                               ) / (2 * STEP_MM)
    return K


def test_the_adjustment_propagates_the_full_observation_covariance(shared_problem, finite_difference_gain):
    design, obs, own, shared = shared_problem
    sol = build_and_solve(design, obs)
    n_obs = len(design.visible)
    # the oracle: the full covariance of the 2 n_obs photo coordinates, and the gain by finite differences
    L = _source_loadings(shared, n_obs, range(len(shared.names)))
    # each observation's own part (what ``own`` books beyond its shares of the sources) plus the sources' L S L'
    sigma_full = L @ np.diag(np.repeat(shared.sigma_mm**2, 2)) @ L.T + np.eye(2 * n_obs) * design.sigma_image_mm**2
    K = finite_difference_gain
    image_share = K @ sigma_full @ K.T
    shares = source_covariances(design, obs, sol)
    got = shares["image"][2]
    d = np.sqrt(np.diag(image_share))
    assert np.max(np.abs(got - image_share) / np.outer(d, d)) < GAIN_REL
    # and the shared terms matter here: without them the image share is another matrix
    plain = source_covariances(design, dataclasses.replace(obs, shared=None), sol)["image"][2]
    assert np.max(np.abs(plain - image_share) / np.outer(d, d)) > 20 * GAIN_REL
    # the solution's covariance holds the same shared terms (the shares add up to it)
    n1 = sol.x_global.size
    total_g = sum(s[0] for s in shares.values())
    dg = np.sqrt(np.diag(sol.cov_global))
    assert np.max(np.abs(total_g - sol.cov_global) / np.outer(dg, dg)) < 1e-7
    assert n1 == sol.cov_global.shape[0]


def test_a_source_part_is_what_those_sources_alone_do(shared_problem, finite_difference_gain):
    # some sources' draws (the reseau's calibration in a flight, pipeline/reseau_part.py): the solution's move
    # equals a solve with only their errors added, and the booked covariance of that part equals the
    # finite-difference gain times their covariance (both relative to each parameter's whole image sigma)
    design, obs, _, shared = shared_problem
    n_obs = len(design.visible)
    sol = build_and_solve(design, obs)
    Ninv, _, T = photo_gains(design, obs, sol)
    picked = [0, 2, 3]
    draws = np.random.default_rng(5).standard_normal((len(picked), 2)) * shared.sigma_mm[picked][:, None]
    dx, cov = source_part(Ninv, T, shared, picked, draws)
    K = finite_difference_gain
    L_all = _source_loadings(shared, n_obs, range(len(shared.names)))
    whole = K @ (L_all @ np.diag(np.repeat(shared.sigma_mm**2, 2)) @ L_all.T
                 + np.eye(2 * n_obs) * design.sigma_image_mm**2) @ K.T
    d = np.sqrt(np.diag(whole))
    L = _source_loadings(shared, n_obs, picked)
    ref = K @ L @ np.diag(np.repeat(shared.sigma_mm[picked] ** 2, 2)) @ L.T @ K.T
    assert np.max(np.abs(cov - ref) / np.outer(d, d)) < GAIN_REL
    # the part is a real part: a tenth of the whole's variance or more in some parameter
    assert np.max(np.diag(ref) / d**2) > 0.1
    errors = obs.photo_mm + (L @ draws.ravel()).reshape(-1, 2)
    moved = (_state(build_and_solve(design, dataclasses.replace(obs, photo_mm=errors), covariance=False))
             - _state(build_and_solve(design, obs, covariance=False)))
    assert np.max(np.abs(dx - moved) / d) < GAIN_REL
