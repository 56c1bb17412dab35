"""Reseau measurement on rendered frames (truth known) and on a real KH-9 scan (docs/targets.md, Reseau and error budget)."""

from __future__ import annotations

import numpy as np
import pytest

from stellarframe.measure.image_io import read_image
from stellarframe.measure.reseau import measure_reseau
from stellarframe.pipeline.cli import main
from stellarframe.pipeline.outputs import read_csv

from ..conftest import SCENES, real_data

KH9 = real_data("kh9-reseau")
#: docs/targets.md, Reseau and error budget: noise-free mark position error (rms)
NOISE_FREE_RMS_PX = 0.05
#: docs/targets.md, Reseau and error budget: fraction of the visible crosses found
FOUND_FRACTION = 0.99
#: a "match" further than this from its truth would be a false one (a quarter of an arm)
FALSE_MATCH_PX = 2.5
#: normalised errors (error / stated sigma) have unit spread within sampling and model error
SIGMA_RATIO_RANGE = (0.7, 1.3)
#: crosses this close to a landmark target are occluded by it (not "visible")
OCCLUDED_PX = 25.0


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """The bundled terrain frame on flat ground (albedo 0.5), with film grain and noise-free."""
    from stellarframe.pipeline.terrain import render_terrain
    from stellarframe.scenes.loader import load_scene

    out = {}
    for name, grain in (("grain", "9.0"), ("clean", "0.0")):
        scene = load_scene(SCENES / "gopss-terrain.toml", ["terrain.flat=true", f"film.rms_granularity={grain}",
                                                            "render.spp=1"])
        d = tmp_path_factory.mktemp(name) / "frame"
        render_terrain(scene, d, in_process=True)
        out[name] = d
    return out


def _truth(d):
    t = read_csv(d / "truth.csv")
    kind = np.array(t["kind"])
    u = np.array(t["u_px"], float)
    v = np.array(t["v_px"], float)
    lm = kind == "landmark"
    r = kind == "reseau"
    occluded = np.array([np.min(np.hypot(u[lm] - a, v[lm] - b)) < OCCLUDED_PX for a, b in zip(u[r], v[r])])
    return u[r], v[r], occluded


@pytest.mark.mitsuba
@pytest.mark.slow
@pytest.mark.parametrize("name", ["clean", "grain"])
def test_rendered_reseau_is_found_and_measured(frames, name):
    d = frames[name]
    res = measure_reseau(read_image(d / "frame.zarr").data, 23, 46, 100.0)
    tu, tv, occluded = _truth(d)
    ok = res.flag == 0
    err = np.hypot(res.u_px - tu, res.v_px - tv)
    visible = ~occluded
    assert ok[visible].mean() >= FOUND_FRACTION
    assert np.all(err[ok] < FALSE_MATCH_PX), "a mark matched to the wrong cross"
    assert np.sqrt(np.mean(err[ok & visible] ** 2)) <= NOISE_FREE_RMS_PX
    assert res.summary["labelling"] == "unique"
    assert abs(res.summary["pitch_px"] - 100.0 * (1 - 700e-6)) < 0.01  # the film's 700 ppm shrinkage
    if name == "grain":
        sel = ok & visible
        for axis, (m, t) in enumerate(((res.u_px, tu), (res.v_px, tv))):
            z = (m - t)[sel] / res.sigma_px[sel]
            assert SIGMA_RATIO_RANGE[0] < np.std(z) < SIGMA_RATIO_RANGE[1], axis


@pytest.mark.real_data
def test_real_kh9_scan():
    """KH-9 1216-5 (half a): 23 x 24 crosses at ~71.9 px; most lie on dark sea or bright ice and are
    not visible. The nodes an outside matched filter found (the rough list) are the visible ones we
    can check: >= 80 % of them recovered within 2 px, pitch within 0.5 px of 71.9."""
    img = read_image(KH9 / "kh9-1216-5-half-a.png").data
    res = measure_reseau(img, 23, 24, 71.9)
    rough = np.array([[float(x) for x in line.split(",")] for line in (KH9 / "half_a_reseau_rough.csv").read_text().splitlines()
                      if line and not line.startswith("#")])
    ok = res.flag == 0
    hits = 0
    for col, row, x, y in rough:
        d = np.hypot(res.u_px - x, res.v_px - y)
        k = int(np.nanargmin(d))
        hits += bool(d[k] < 2.0 and ok[k])
        if d[k] < 2.0:
            assert res.cols[k] == col  # the same column labels as the rough list (its rows start at 1)
    assert hits >= 0.8 * len(rough)
    assert ok.sum() >= 80
    assert abs(res.summary["pitch_px"] - 71.9) < 0.5
    assert res.summary["affine_residual_rms_px"] < 2.0


@pytest.mark.mitsuba
@pytest.mark.slow
def test_reseau_command_and_its_refusals(frames, tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["reseau", str(frames["grain"] / "frame.zarr"), "--rows", "23", "--cols", "46", "--pitch-px", "100",
                 "--out", str(out)]) == 0
    t = read_csv(out / "reseau.csv")
    assert list(t) == ["row", "col", "u_px", "v_px", "sigma_px", "flag"] and len(t["row"]) == 23 * 46
    capsys.readouterr()
    blank = tmp_path / "blank.png"
    import cv2

    noise = np.random.default_rng(1).integers(0, 20, (600, 800)).astype(np.uint8)
    cv2.imwrite(str(blank), np.full((600, 800), 200, np.uint8) + noise)
    cases = [
        ([str(blank), "--rows", "5", "--cols", "7", "--pitch-px", "100"], "no reseau"),
        ([str(frames["grain"] / "frame.zarr"), "--rows", "23", "--cols", "60", "--pitch-px", "100"], "more than the"),
        ([str(frames["grain"] / "frame.zarr"), "--rows", "23", "--cols", "46", "--pitch-px", "2"], "--pitch-px"),
        ([str(tmp_path / "nope.png"), "--rows", "23", "--cols", "46", "--pitch-px", "100"], "not found"),
        # an arm longer than the pitch (1e6 px tried to allocate 58 TiB) or negative
        ([str(blank), "--rows", "5", "--cols", "7", "--pitch-px", "100", "--arm-px", "1e6"], "--arm-px"),
        ([str(blank), "--rows", "5", "--cols", "7", "--pitch-px", "100", "--arm-px", "-3"], "--arm-px"),
    ]
    for args, words in cases:
        assert main(["reseau", *args, "--out", str(tmp_path / "bad")]) == 2
        assert words in capsys.readouterr().err
        assert not (tmp_path / "bad").exists()


#: draws of the banded cross
BAND_DRAWS = 20
#: px: a measured cross further than this from its truth is a gross error (the band's edge is 4 px off the centre)
GROSS_PX = 1.0
#: px: the fit near the band (a plane under the cross cannot follow the band: its centre moves a few hundredths)
BAND_FIT_PX = 0.2


def test_cross_search_is_not_drawn_along_an_arm_by_a_dark_band():
    """A broad dark band of ground across one arm, 4-12 px below the centre (a field's edge; found as a 7.5 px
    error, fitted and accepted, on 1 of 1,200 crosses rendered over the mission's textured ground): the scan's
    own correlation with the cross template peaks on the band in most draws, which shows the case is one that
    catches the old search; the search on the scan's thin dark features (its black top-hat) finds the cross, or
    says it has none, and never returns the band as a cross."""
    import math

    from stellarframe.measure.reseau import _template, cross_model, cv2_match, measure_cross_near

    arm, half, n, c0, search = 20.0, 0.6, 61, 30, 6
    V, U = np.mgrid[0:n, 0:n].astype(float)
    rng = np.random.default_rng(5)
    fooled = found = 0
    tpl = _template(arm, half)
    off = tpl.shape[0] // 2
    for _ in range(BAND_DRAWS):
        uc, vc = c0 + rng.uniform(-0.5, 0.5), c0 + rng.uniform(-0.5, 0.5)
        ground = 1.0 - 0.5 * ((V > vc + 4) & (V < vc + 12))
        img = (ground * (1.0 - 0.6 * cross_model(uc, vc, arm, half, U, V))
               + 0.02 * rng.standard_normal((n, n))).astype(np.float32)
        ncc = cv2_match(img, tpl)[c0 - off - search:c0 - off + search + 1, c0 - off - search:c0 - off + search + 1]
        fooled += abs(c0 - search + int(np.unravel_index(np.argmax(ncc), ncc.shape)[0]) - vc) > GROSS_PX
        f = measure_cross_near(img, c0, c0, arm, half, search_px=search)
        if f.ok:
            assert math.hypot(f.u_px - uc, f.v_px - vc) < BAND_FIT_PX
            found += 1
    assert fooled >= BAND_DRAWS // 2
    assert found >= BAND_DRAWS - 2
