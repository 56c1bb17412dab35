"""`stellarframe render` on terrain scenes: products, Dask tiles, resume after SIGKILL, determinism,
and the refusals of bad terrain input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from stellarframe.pipeline.cli import main
from stellarframe.pipeline.outputs import read_csv

from ..conftest import SCENES

zarr = pytest.importorskip("zarr")

SCENE = SCENES / "gopss-terrain.toml"
BASE = SCENE.read_text()
#: a 256 x 256 window in 4 tiles of 128: small enough for CI, enough tiles to resume and to seam
WINDOW = ["--set", "render.window_px=[2048, 1024, 256, 256]", "--set", "render.tile_px=128", "--set", "render.spp=2",
          "--set", "render.threads=1"]


def _frame(out: Path) -> np.ndarray:
    return zarr.open_array(str(out / "frame.zarr"), mode="r")[:]


@pytest.mark.mitsuba
@pytest.mark.slow
def test_render_window_through_a_dask_cluster(tmp_path, capsys):
    out = tmp_path / "frame"
    assert main(["render", str(SCENE), "--out", str(out), "--workers", "2", *WINDOW]) == 0
    arr = zarr.open_array(str(out / "frame.zarr"), mode="r")
    assert arr.shape == (256, 256) and arr.chunks == (128, 128) and arr.dtype == np.float32
    assert arr.attrs["window_px"] == [2048, 1024, 256, 256]
    img = arr[:]
    assert np.all(np.isfinite(img)) and 0.01 < img.mean() < 1.0
    truth = read_csv(out / "truth.csv")
    kinds = set(truth["kind"])
    assert kinds == {"reseau", "landmark"}
    n_reseau = sum(k == "reseau" for k in truth["kind"])
    assert n_reseau == 23 * 46  # 10 mm crosses on the 228.6 x 457.2 mm format, arms inside it
    assert (out / "reseau_calibration.csv").exists()
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["mitsuba_variant"].startswith(("llvm_ad", "cuda_ad")) and len(prov["scene_hash"]) == 64
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frame"], "partial or staging folders left behind"


@pytest.mark.mitsuba
def test_same_command_twice_gives_the_same_frame(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for o in (a, b):
        assert main(["render", str(SCENE), "--out", str(o), "--workers", "0", *WINDOW]) == 0
    assert np.array_equal(_frame(a), _frame(b))
    assert (a / "truth.csv").read_bytes() == (b / "truth.csv").read_bytes()


@pytest.mark.mitsuba
@pytest.mark.slow
def test_sigkilled_render_resumes_and_equals_an_uninterrupted_one(tmp_path):
    """Kill the render (SIGKILL) after its first tile; the rerun keeps the finished tiles, renders the
    rest, and the frame equals one rendered in one go."""
    out = tmp_path / "k"
    cmd = [sys.executable, "-m", "stellarframe.pipeline", "render", str(SCENE), "--out", str(out), "--workers", "0",
           *WINDOW, "--set", "render.spp=64"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    partial = None
    t0 = time.time()
    while time.time() - t0 < 120:
        parts = list(tmp_path.glob(".k.partial-*"))
        if parts and (parts[0] / "tiles").exists() and len(list((parts[0] / "tiles").iterdir())) >= 1:
            partial = parts[0]
            break
        time.sleep(0.05)
    assert partial is not None, "no tile finished"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    kept = {p.name for p in (partial / "tiles").iterdir() if not p.name.endswith(".tmp")}
    assert 1 <= len(kept) < 4 and not out.exists()
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "resumed" in res.stdout and f"{4 - len(kept)} this run" in res.stdout
    ref = tmp_path / "ref"
    assert main(["render", str(SCENE), "--out", str(ref), "--workers", "0", *WINDOW, "--set", "render.spp=64"]) == 0
    assert np.array_equal(_frame(out), _frame(ref))
    assert not list(tmp_path.glob(".k.partial-*"))


def _edit(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


def _npy(path: Path, arr) -> str:
    np.save(path, arr)
    return path.name


BAD = [
    ("DEM with NaN", lambda d: _edit(BASE, "[terrain]\n", f'[terrain]\ndem = "{_npy(d / "dem.npy", _holey())}"\n'
                                     "dem_extent_deg = [36.0, 43.0, 46.0, 52.0]\n"),
     ["[terrain] dem", "holes", "row"]),
    ("DEM too small for the frame",
     lambda d: _edit(BASE, "[terrain]\n", f'[terrain]\ndem = "{_npy(d / "dem.npy", np.zeros((50, 40)))}"\n'
                                                  "dem_extent_deg = [39.0, 40.0, 48.0, 49.0]\n"),
     ["[terrain] dem", "covers"]),
    ("DEM without a georeference",
     lambda d: _edit(BASE, "[terrain]\n", f'[terrain]\ndem = "{_npy(d / "dem.npy", np.zeros((50, 40)))}"\n'),
     ["[terrain] dem_extent_deg"]),
    ("corrupt DEM file", lambda d: (d / "dem.npy").write_bytes(b"not numpy") and _edit(
        BASE, "[terrain]\n", '[terrain]\ndem = "dem.npy"\ndem_extent_deg = [36.0, 43.0, 46.0, 52.0]\n'),
     ["[terrain] dem", "cannot read"]),
    ("texture of the wrong shape",
     lambda d: _edit(BASE, "[terrain]\n", f'[terrain]\ndem = "{_npy(d / "dem.npy", np.zeros((141, 121)))}"\n'
                                                 f'albedo = "{_npy(d / "alb.npy", np.full((100, 400), 0.3))}"\n'
                                                 "dem_extent_deg = [36.0, 43.0, 46.0, 52.0]\n"),
     ["[terrain] albedo", "does not match"]),
    ("reseau pitch larger than the format", lambda d: _edit(BASE, "reseau_pitch_mm = 10.0", "reseau_pitch_mm = 300.0"),
     ["[film] reseau_pitch_mm", "exceeds the format"]),
    ("crosses that overlap", lambda d: _edit(BASE, "reseau_arm_mm = 1.0", "reseau_arm_mm = 6.0"),
     ["[film] reseau_arm_mm", "overlap"]),
    ("tile window outside the frame", lambda d: BASE + "window_px = [4500, 0, 256, 256]\n",
     ["[render] window_px", "not inside"]),
    ("fractional tile window", lambda d: BASE + "window_px = [0.5, 0, 256, 256]\n", ["[render] window_px", "whole pixels"]),
    ("terrain without an orbit", lambda d: _edit(BASE, 'kind = "orbit"', 'kind = "inertial"'), ["[platform] kind", "orbit"]),
    ("terrain with the analytic renderer", lambda d: _edit(BASE, 'renderer = "mitsuba"', 'renderer = "analytic"'),
     ["[render] renderer", "mitsuba"]),
    ("sun below the horizon", lambda d: _edit(BASE, 'epoch_utc = "2026-06-21T10:00:00"', 'epoch_utc = "2026-12-21T10:00:00"'),
     ["[terrain] sun_elevation_deg", "horizon"]),
    ("missing DEM file", lambda d: _edit(BASE, "[terrain]\n", '[terrain]\ndem = "nowhere.tif"\n'),
     ["[terrain] dem", "does not exist"]),
    # one schema per scene kind: stellar-only tables and keys are refused, never silently ignored
    ("stellar table on a terrain scene", lambda d: BASE.replace("[terrain]\n", "[sky]\nmagnitude_limit = 6.0\n\n[terrain]\n", 1),
     ["[sky]", "terrain scene has no [sky] table"]),
    ("stellar attitude key on a terrain scene", lambda d: _edit(BASE, "[attitude]\n", "[attitude]\nra_deg = 10.0\n"),
     ["[attitude] ra_deg", "terrain scene", "stellar"]),
]


def _holey():
    a = np.full((141, 121), 500.0)
    a[70, 33] = np.nan
    return a


@pytest.mark.parametrize("name,make,words", BAD, ids=[b[0] for b in BAD])
def test_bad_terrain_input_is_refused(tmp_path, capsys, name, make, words):
    scene = tmp_path / "scene.toml"
    scene.write_text(make(tmp_path))
    before = sorted(p.name for p in tmp_path.iterdir())
    out = tmp_path / "out"
    code = main(["render", str(scene), "--out", str(out), "--workers", "0"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1
    for w in words:
        assert w in err, (w, err)
    assert str(scene) in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before, "something was written"


def test_run_refuses_a_terrain_scene(tmp_path, capsys):
    assert main(["run", str(SCENE), "--out", str(tmp_path / "o")]) == 2
    assert "stellarframe render" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_render_refuses_bad_tile_arguments(tmp_path, capsys):
    assert main(["render", str(SCENE), "--out", str(tmp_path / "o"), "--workers", "-1"]) == 2
    assert "--workers" in capsys.readouterr().err
    assert main(["render", str(SCENES / "qian-stellar.toml"), "--out", str(tmp_path / "o"), "--workers", "3"]) == 2
    assert "terrain" in capsys.readouterr().err
    assert main(["render", str(SCENE), "--out", str(tmp_path / "o"), "--scheduler", "nohost"]) == 2
    assert "--scheduler" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.mitsuba
def test_geotiff_dem_and_digital_back(tmp_path):
    """A GeoTIFF DEM (EPSG:4326 tie point + pixel scale) is read with its georeference, and a
    digital back gives ADU through the detector model."""
    import tifffile

    lat_n, lon_w, step = 43.0, 46.0, 0.02
    dem = 400.0 + 50.0 * np.sin(np.arange(351)[:, None] / 9.0) * np.cos(np.arange(301)[None, :] / 7.0)
    # PixelIsArea: the tie point is the north-west corner of pixel (0, 0)
    tifffile.imwrite(tmp_path / "dem.tif", dem.astype(np.float32), extratags=[
        (33550, "d", 3, (step, step, 0.0)), (33922, "d", 6, (0.0, 0.0, 0.0, lon_w - step / 2, lat_n + step / 2, 0.0))])
    scene = tmp_path / "s.toml"
    scene.write_text(_edit(BASE, "[terrain]\n", '[terrain]\ndem = "dem.tif"\n'))
    out = tmp_path / "o"
    assert main(["render", str(scene), "--out", str(out), "--workers", "0", "--set", "render.window_px=[2000, 1000, 64, 64]",
                 "--set", 'film.medium="digital"', "--set", "render.spp=1"]) == 0
    img = _frame(out)
    assert img.dtype == np.uint16 and img.shape == (64, 64)
    from stellarframe.scenes.loader import load_scene
    from stellarframe.scenes.terrain_frame import terrain_frame

    fr = terrain_frame(load_scene(scene))
    d = fr.source.dem
    assert d.lat_north_deg == pytest.approx(lat_n) and d.lon_west_deg == pytest.approx(lon_w)
    assert np.array_equal(d.crop(10, 12, 20, 23), dem[10:12, 20:23].astype(np.float32).astype(float))
    truth = read_csv(out / "truth.csv")
    h = [float(x) for x, k in zip(truth["h_m"], truth["kind"]) if k == "landmark"]
    assert 350.0 < min(h) and max(h) < 460.0  # on this DEM (plus the 1 m lift), not the fractal one


def test_a_render_that_did_not_finish_says_so_in_one_line(tmp_path, capsys, monkeypatch):
    """Tiles that never finish (here: a tile renderer that writes nothing): one line naming the output and the
    partial folder, exit 3, the finished work kept for the rerun."""
    import stellarframe.pipeline.terrain as terrain

    monkeypatch.setattr(terrain, "render_tile_into", lambda *a, **k: {"tile": "skipped"})
    out = tmp_path / "frame"
    assert main(["render", str(SCENE), "--out", str(out), "--workers", "0", *WINDOW]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "4 of 4 tiles did not finish" in err[0] and "rerun" in err[0]
    assert not out.exists() and any(p.name.startswith(".frame.partial-") for p in tmp_path.iterdir())


def test_measure_refuses_set_without_a_scene(tmp_path, capsys):
    assert main(["measure", "image.fits", "--out", str(tmp_path / "m"), "--set", "optics.psf_sigma_um=5"]) == 2
    assert "--scene" in capsys.readouterr().err
