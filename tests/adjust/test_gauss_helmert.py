"""The GOPSS combined adjustment (docs/targets.md, GOPSS combined adjustment): partitioned vs dense,
constraint limits, Monte Carlo
consistency, refusals."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import stats

from stellarframe.adjust.frame_adjustment import assemble, build_and_solve, simulate_observations
from stellarframe.adjust.gauss_helmert import Prior, normal_step, solve
from stellarframe.adjust.gopss_cases import design_from_scene
from stellarframe.pipeline.triangulate import monte_carlo
from stellarframe.scenes.errors import StellarframeInputError
from stellarframe.scenes.loader import load_scene

from ..conftest import SCENES

#: docs/targets.md, GOPSS combined adjustment: the partitioned solution equals the dense one (parameters and covariance), relative
PARTITIONED_REL = 1e-9
#: docs/targets.md, GOPSS combined adjustment: empirical / predicted variance over >= 1000 trials within the band
#: of the trial count: the chi-square band of a sample variance, at this false-alarm rate for the whole family of
#: parameters and coordinates tested (Bonferroni); a fixed 0.9-1.1 is 2.2 standard errors at 1000 trials, which
#: one of 33 quantities leaves about half the time
MC_FAMILY_ALPHA = 0.01
#: ... and the band must still catch a covariance 20 % optimistic in the variance
MC_DETECTABLE_VARIANCE_ERROR = 0.2
#: docs/targets.md, GOPSS combined adjustment: chi-square rejection at alpha = 5 %
CHI2_REJECTION = (0.03, 0.07)


def _problem(name, *over, seed=3):
    scene = load_scene(SCENES / f"{name}.toml", list(over))
    design = design_from_scene(scene)
    obs = simulate_observations(design, np.random.default_rng(seed))
    return scene, design, obs


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.parametrize("name,over", [
    ("gopss-three-photo", []),
    ("gopss-strip", ["adjustment.frames=4", "adjustment.landmarks=4"]),
    ("gopss-strip", ["adjustment.frames=4", "adjustment.orbit=false", "adjustment.altimeter=true"])])
def test_partitioned_equals_dense(name, over):
    """At the same linearisation, the Schur-complement solution (GOPSS eq. 3.58-3.65) and the full
    normal equations give the same corrections and covariances."""
    _, design, obs = _problem(name, *over)
    parts = assemble(design, obs)
    sol = build_and_solve(design, obs)
    lin = parts["options"]["linearise"]
    # one step from a point off the optimum, so that the corrections are not zero
    x1 = sol.x_global + 1e-3 * np.sqrt(np.diag(sol.cov_global))
    X = sol.points + 0.5
    a = normal_step(parts["blocks"], parts["priors"], x1, X, linearise=lin)
    b = normal_step(parts["blocks"], parts["priors"], x1, X, linearise=lin, dense=True)
    for got, ref in zip(a, b):
        assert _rel(got, ref) < PARTITIONED_REL
    # and the converged solutions agree to far below their sigmas
    dense = build_and_solve(design, obs, dense=True)
    assert np.max(np.abs(sol.x_global - dense.x_global) / np.sqrt(np.diag(sol.cov_global))) < 1e-3
    assert sol.redundancy == dense.redundancy


def test_loose_constraints_equal_the_unconstrained_solution():
    """A resection from control: loosening the station and attitude priors to 1e5 their size gives the
    solution without them."""
    _, design, obs = _problem("gopss-resection")
    parts = assemble(design, obs)
    kept = {id(p) for p in parts["priors"] if p.point is not None or p.name == "camera calibration"}
    keep = [p for p in parts["priors"] if id(p) in kept]
    free = solve(parts["blocks"], keep, parts["x0"], parts["X0"], **parts["options"])
    loosened = [dataclasses.replace(p, cov=p.cov * 1e10) for p in parts["priors"] if id(p) not in kept]
    loose = keep + loosened
    sol = solve(parts["blocks"], loose, parts["x0"], parts["X0"], **parts["options"])
    sig = np.sqrt(np.diag(free.cov_global))
    assert np.max(np.abs(sol.x_global - free.x_global) / sig) < 1e-3
    assert _rel(np.sqrt(np.diag(sol.cov_global)), sig) < 1e-3
    assert free.redundancy == sol.redundancy - sum(p.mean.size for p in loosened)


def test_tight_constraints_keep_the_priors():
    _, design, obs = _problem("gopss-three-photo")
    parts = assemble(design, obs)
    tight = [dataclasses.replace(p, cov=p.cov * 1e-12) for p in parts["priors"]]
    sol = solve(parts["blocks"], tight, parts["x0"], parts["X0"], **parts["options"])
    for p in tight:
        got = sol.x_global[p.index] if p.point is None else sol.points[p.point]
        assert np.max(np.abs(got - p.mean) / np.sqrt(np.diag(p.cov))) < 1e-3, p.name


@pytest.mark.slow
def test_monte_carlo_consistency_of_the_three_photo_model():
    """1000 trials of image and constraint noise: empirical variances over predicted within the band of the
    trial count for every camera, orbit and attitude parameter and every landmark coordinate (the family's
    false alarms at 1 %); chi-square rejection 5 %."""
    scene = load_scene(SCENES / "gopss-three-photo.toml")
    mc = monte_carlo(scene, 1000)
    k = len(mc["ratio_global"]) + mc["point_coordinates"]
    dof = mc["trials"] - 1
    lo, hi = stats.chi2.ppf([MC_FAMILY_ALPHA / (2 * k), 1 - MC_FAMILY_ALPHA / (2 * k)], dof) / dof
    assert hi < 1 + MC_DETECTABLE_VARIANCE_ERROR and lo > 1 - MC_DETECTABLE_VARIANCE_ERROR, (lo, hi)
    assert lo < mc["ratio_global_min"] and mc["ratio_global_max"] < hi, (lo, hi, mc["ratio_global"])
    assert lo < mc["ratio_points_min"] and mc["ratio_points_max"] < hi, (lo, hi, mc["ratio_points_min"],
                                                                         mc["ratio_points_max"])
    assert CHI2_REJECTION[0] <= mc["chi2_rejection_rate"] <= CHI2_REJECTION[1]


def test_refusals():
    _, design, obs = _problem("gopss-three-photo")
    parts = assemble(design, obs)
    bad = [dataclasses.replace(p, cov=-p.cov) if p.name == "orbit elements" else p for p in parts["priors"]]
    with pytest.raises(StellarframeInputError, match="orbit elements.*not positive definite"):
        solve(parts["blocks"], bad, parts["x0"], parts["X0"], **parts["options"])
    wrong = parts["priors"] + [Prior(np.zeros(3), np.eye(3), point=99, name="control gcp 99")]
    with pytest.raises(StellarframeInputError, match="point 99 does not exist"):
        solve(parts["blocks"], wrong, parts["x0"], parts["X0"], **parts["options"])
    # a landmark seen by one photograph only, and not constrained: singular
    d1 = dataclasses.replace(design, visible=[v for v in design.visible if not (v[1] == 0 and v[0] > 0)])
    with pytest.raises(StellarframeInputError, match="singular geometry"):
        build_and_solve(d1, dataclasses.replace(obs, photo_mm=obs.photo_mm[[i for i, v in enumerate(design.visible)
                                                                            if not (v[1] == 0 and v[0] > 0)]]))
