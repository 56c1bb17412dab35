"""Star identification in tracking mode: an attitude 1-2 degrees off, 30 % false detections, missing stars."""

import numpy as np
import pytest

from stellarframe.measure.identify import identify_tracking, match_nearest
from stellarframe.scenes.forward import ForwardModel
from stellarframe.scenes.loader import load_scene
from stellarframe.scenes.rotations import rotvec_matrix

from ..conftest import SCENES


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tracking_with_false_and_missing_stars(catalog, seed):
    rng = np.random.default_rng(seed)
    sc = load_scene(SCENES / "qian-stellar.toml")
    fm = ForwardModel(sc)
    fs = fm.field_stars(catalog)
    n = len(fs.stars)
    keep = rng.random(n) > 0.1  # 10 % of the stars are missed
    u = fs.u_px[keep] + rng.normal(0, 0.05, keep.sum())
    v = fs.v_px[keep] + rng.normal(0, 0.05, keep.sum())
    flux = 10 ** (-0.4 * fs.stars.mag[keep])
    n_false = int(0.3 * len(u) / 0.7)  # false detections make up 30 % of all detections
    fu = rng.uniform(0, 4095, n_false)
    fv = rng.uniform(0, 4095, n_false)
    ff = 10 ** (-0.4 * rng.uniform(2, 7, n_false))  # as bright as real stars, some brighter
    U, V, Fl = np.r_[u, fu], np.r_[v, fv], np.r_[flux, ff]
    truth = np.r_[np.nonzero(keep)[0], -np.ones(n_false, int)]
    axis = rng.normal(size=3)
    R0 = rotvec_matrix(axis / np.linalg.norm(axis) * np.radians(rng.uniform(1.0, 2.0))) @ fm.R_cam_from_icrs
    cam = fm.intrinsics
    rays = cam.rays(U, V)
    cone = catalog.cone(R0[2], cam.half_diagonal_rad() + np.radians(3), fm.epoch, sc.sky.magnitude_limit)
    dirs = fm.apparent(cone)
    res = identify_tracking(rays, Fl, dirs, R0, half_fov_rad=cam.half_diagonal_rad(), tol_rad=3e-5,
                            cat_mag=cone.mag)
    assert res is not None
    ang = np.degrees(np.arccos(np.clip((np.trace(res.R_cam_from_icrs @ fm.R_cam_from_icrs.T) - 1) / 2, -1, 1))) * 3600
    assert ang < 10.0  # arcsec: the vote's rotation, before any least squares
    hip_of_det = np.where(truth >= 0, fs.stars.hip[np.maximum(truth, 0)], -1)
    got = cone.hip[res.matches.cat]
    correct = got == hip_of_det[res.matches.det]
    assert correct.mean() >= 0.99  # essentially no false identification
    assert correct.sum() >= 0.95 * keep.sum()  # and nearly every visible star identified


def test_nearest_matching_reports_ambiguity():
    m = match_nearest([0.0, 10.0], [0.0, 0.0], [0.5, -0.5, 10.2], [0.0, 0.0, 0.0], 1.0)
    assert list(m.ambiguous) == [0] and list(m.det) == [1] and list(m.cat) == [2]


def test_direct_matching_equals_the_k_d_trees(monkeypatch):
    """Small sets are matched by comparing every pair (measure/identify.py DIRECT_MATCH_MAX_PAIRS), large ones by
    k-d trees: the two give the same matches, ambiguities and leftovers, a prediction exactly at the radius
    included (outside, as the trees' strict bound has it)."""
    from stellarframe.measure import identify

    rng = np.random.default_rng(1)
    for _ in range(300):
        nd, nc = int(rng.integers(0, 120)), int(rng.integers(0, 120))
        ud, vd = rng.uniform(0, 200, nd), rng.uniform(0, 200, nd)
        up, vp = rng.uniform(0, 200, nc), rng.uniform(0, 200, nc)
        m = min(nd, nc) // 2
        up[:m] = ud[:m] + rng.normal(0, 1.5, m)
        vp[:m] = vd[:m] + rng.normal(0, 1.5, m)
        if m > 2:
            up[0], vp[0] = ud[0] + 3.0, vd[0]
        r = float(rng.choice([1.0, 3.0, 5.0]))
        direct = identify.match_nearest(ud, vd, up, vp, r)
        with monkeypatch.context() as mp:
            mp.setattr(identify, "DIRECT_MATCH_MAX_PAIRS", -1)
            trees = identify.match_nearest(ud, vd, up, vp, r)
        for field in ("det", "cat", "ambiguous", "unmatched_det", "unmatched_cat"):
            np.testing.assert_array_equal(getattr(direct, field), getattr(trees, field), err_msg=field)
