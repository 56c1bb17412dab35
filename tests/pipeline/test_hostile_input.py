"""Hostile input, as a careless or hostile user gives it: every case exits with code 2, prints one line naming
the source (file, table and key, ``--set``, ``--sweep``, ``--out``), writes nothing and leaves nothing beside
the output. Outputs are all-or-nothing (pipeline/outputs.py); SIGTERM removes the staging folder."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from stellarframe.pipeline.cli import main

from ..conftest import SCENES

#: the default scene at 512 x 512 px, 82 um pixels and PSF: the same field, renders in a second
SMALL = ["--set", "camera.width_px=512", "--set", "camera.height_px=512", "--set", "camera.pixel_pitch_um=82.0",
         "--set", "optics.psf_sigma_um=82.0"]
SCENE = str(SCENES / "qian-stellar.toml")


def _refused(capsys, args, words, *, code=2):
    """Run ``args``; exit ``code``, exactly one line on stderr holding every one of ``words``."""
    assert main(args) == code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], (w, err)
    return lines[0]


def _nothing_beside(folder, allowed):
    left = sorted(p.name for p in folder.iterdir() if p.name not in allowed)
    assert left == [], left


# --- output paths: checked before any work ------------------------------------------------------------------

def _out_cases(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    return {"under a file": (str(blocker / "out"), ["a-file is a file, not a folder"]),
            "under a file, deeper": (str(blocker / "x" / "y"), ["a-file is a file, not a folder"]),
            "under /dev/full": ("/dev/full/out", ["/dev/full is a file, not a folder"]),
            "under /proc": ("/proc/stellarframe-out", ["cannot write in /proc"]),
            "is /dev/null": ("/dev/null", ["exists and is not a folder"])}


@pytest.mark.parametrize("case", ["under a file", "under a file, deeper", "under /dev/full", "under /proc",
                                  "is /dev/null"])
@pytest.mark.parametrize("command", [["render", SCENE, *SMALL], ["run", SCENE, *SMALL],
                                     ["centroid-test", "--sigma-px", "1.0", "--snr", "50", "--stars", "20"],
                                     ["measure", "IMAGE"]], ids=["render", "run", "centroid-test", "measure"])
def test_an_output_that_cannot_be_written_is_refused_before_any_work(tmp_path, capsys, case, command):
    from stellarframe.render.fits_io import write_fits

    image = tmp_path / "img.fits"
    rng = np.random.default_rng(1)
    write_fits(image, (100 + rng.normal(0, 3, (64, 64))).astype(np.float32))
    out, words = _out_cases(tmp_path)[case]
    args = [str(image) if a == "IMAGE" else a for a in command]
    t0 = time.perf_counter()
    _refused(capsys, [*args, "--out", out], ["--out", *words])
    assert time.perf_counter() - t0 < 20  # refused, not computed and then failed
    _nothing_beside(tmp_path, {"a-file", "img.fits"})


# --- values given on the command line, blamed on the option that gave them ---------------------------------

@pytest.mark.parametrize("sets,words", [
    (["camera.width_px=1"], ["--set", "[camera] width_px", ">= 16"]),
    (["camera.height_px=8"], ["--set", "[camera] height_px", ">= 16"]),
    (["detector.bits=1"], ["--set", "[detector] bits", ">= 8"]),
    (["detector.bits=7"], ["--set", "[detector] bits", ">= 8"]),
    (["camera.principal_point_mm=[1e300, 0.0]"], ["--set", "[camera] principal_point_mm", "outside"]),
    (["camera.principal_point_mm=[0.0, 30.0]"], ["--set", "[camera] principal_point_mm", "outside"]),
    (["sky.magnitude_limit=-2"], ["--set", "[sky] magnitude_limit", ">= -1.5"]),
    (["camera.principal_point_mm=" + "[" * 5000 + "]" * 5000], ["--set", "nested deeper than"]),
    (["camera.principal_point_mm=" + "[" * 40 + "]" * 40], ["--set", "nested deeper than"]),
    (["optics.psf_sigma_um=1e4"], ["--set", "[optics] psf_sigma_um", "at most 50 px"]),
    (["camera.pixel_pitch_um=1e-3"], ["--set", "[optics] psf_sigma_um", "at most 50 px"]),
    (["camera.distortion.k1=inf"], ["--set", "[camera.distortion] k1", "finite"]),
    (["attitude.ra_deg=1e309"], ["--set", "[attitude] ra_deg", "finite"]),
    (["render.spp=100000000"], ["--set", "[render] spp", "<= 1000000"]),
    (["render.stamp_radius_sigma=1e9"], ["--set", "[render] stamp_radius_sigma", "<= 50"]),
    (["optics.aperture_mm=1e300"], ["--set", "[optics] aperture_mm"]),
    (['scene.seed="abc"'], ["--set", "[scene] seed", "integer"]),
    # a check across keys: the file's focal length against the format --set made 4.9 m wide
    (["camera.width_px=60000", "camera.height_px=60000"], ["[camera] focal_length_mm", "with --set", "20 focal lengths"]),
    (["camera.width_px=100000", "camera.height_px=100000", "camera.pixel_pitch_um=1.0", "optics.psf_sigma_um=1.0"],
     ["GiB", "available", "px stellar frame"]),
])
@pytest.mark.parametrize("command", ["run", "render"])
def test_command_line_values_are_refused_and_named(tmp_path, capsys, sets, words, command):
    args = [command, SCENE, *SMALL]
    for s in sets:
        args += ["--set", s]
    _refused(capsys, [*args, "--out", str(tmp_path / "o")], words)
    _nothing_beside(tmp_path, set())


def test_a_scene_nested_5000_deep_is_refused(tmp_path, capsys):
    scene = tmp_path / "deep.toml"
    scene.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n" + (SCENES / "qian-stellar.toml").read_text())
    _refused(capsys, ["run", str(scene), "--out", str(tmp_path / "o")], [str(scene), "nested deeper than"])
    _nothing_beside(tmp_path, {"deep.toml"})


def test_a_byte_order_mark_is_not_part_of_the_scene(tmp_path, capsys):
    """Editors on some systems write a UTF-8 byte-order mark: it is not a TOML error."""
    scene = tmp_path / "bom.toml"
    scene.write_bytes(b"\xef\xbb\xbf" + (SCENES / "qian-stellar.toml").read_bytes())
    assert main(["render", str(scene), *SMALL, "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "image.fits").is_file()


@pytest.mark.parametrize("sweep,words", [
    ("sky.magnitude_limit=-2,7", ["--sweep", "[sky] magnitude_limit", ">= -1.5"]),
    ("sky.magnitude_limt=6,7", ["--sweep", "[sky] magnitude_limt", "did you mean"]),
    ("camera.width_px=512,8", ["--sweep", "[camera] width_px", ">= 16"]),
    ("detector.bits=16,4", ["--sweep", "[detector] bits"]),
    ("optics.psf_sigma_um=82,1e5", ["--sweep", "[optics] psf_sigma_um"]),
])
def test_a_bad_sweep_value_is_refused_before_the_campaign_starts(tmp_path, capsys, sweep, words):
    out = tmp_path / "c"
    _refused(capsys, ["campaign", SCENE, *SMALL, "--trials", "2", "--workers", "1", "--out", str(out), "--sweep", sweep],
             words)
    assert not out.exists()  # no manifest, no batches/
    _nothing_beside(tmp_path, set())


# --- images and tables --------------------------------------------------------------------------------------

def _fits(path, data):
    from stellarframe.render.fits_io import write_fits

    write_fits(path, np.asarray(data, np.float32))
    return path


@pytest.mark.parametrize("kind,words", [
    ("half NaN", ["50.0 % of the pixels are NaN"]),
    ("2 % NaN", ["% of the pixels are NaN", "at most 1 %"]),
    ("1e30 pixels", ["pixel values up to", "detector counts"]),
    ("a folder", ["a folder, not an image file"]),
    ("a folder named .fits", ["a folder, not an image file"]),
])
def test_images_that_cannot_be_measured_honestly_are_refused(tmp_path, capsys, kind, words):
    rng = np.random.default_rng(3)
    img = 100 + rng.normal(0, 3, (128, 128))
    if kind == "half NaN":
        img[:, :64] = np.nan
        path = _fits(tmp_path / "img.fits", img)
    elif kind == "2 % NaN":
        img.ravel()[rng.choice(img.size, int(0.02 * img.size), replace=False)] = np.nan
        path = _fits(tmp_path / "img.fits", img)
    elif kind == "1e30 pixels":
        img[10, 10] = 1e30
        path = _fits(tmp_path / "img.fits", img)
    else:
        path = tmp_path / ("img" if kind == "a folder" else "img.fits")
        path.mkdir()
    _refused(capsys, ["measure", str(path), "--out", str(tmp_path / "o")], [str(path), *words])
    assert not (tmp_path / "o").exists()


def test_a_few_nan_pixels_are_filled_and_measured(tmp_path, capsys):
    """Up to 1 % of NaN (a bad column) is filled with the sky level: the stars are measured, no false ones."""
    from stellarframe.pipeline.outputs import read_csv

    yy, xx = np.mgrid[0:128, 0:128]
    rng = np.random.default_rng(4)
    img = 100 + rng.normal(0, 3, (128, 128))
    for u, v in ((30.3, 40.7), (90.6, 80.2), (60.1, 20.9)):
        img += 3000 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 1.5**2))
    img[:, 100] = np.nan  # 0.8 %
    path = _fits(tmp_path / "img.fits", img)
    assert main(["measure", str(path), "--out", str(tmp_path / "o"), "--psf-sigma-px", "1.5"]) == 0
    assert len(read_csv(tmp_path / "o" / "stars.csv")["u_px"]) == 3


def test_a_byte_order_mark_in_a_star_table_is_not_part_of_its_header(tmp_path, capsys):
    d = tmp_path / "m"
    d.mkdir()
    (d / "stars.csv").write_bytes(b"\xef\xbb\xbfu_px,v_px,sigma_u_px,sigma_v_px,id\n1,2,0.1,0.1,HIP 1\n")
    # read past the header: the refusal is the adjustment's (too few stars), not a missing column
    line = _refused(capsys, ["adjust", str(d), "--scene", SCENE], ["stars.csv"])
    assert "missing column" not in line


def test_a_refusal_prints_one_line_even_when_a_library_warned(tmp_path, capsys):
    """A FITS file with non-standard cards (astropy warns about them) and an invalid GAIN: one line."""
    from astropy.io import fits

    import warnings

    hdu = fits.PrimaryHDU(np.random.default_rng(5).normal(100, 3, (64, 64)).astype(np.float32))
    hdu.header["GAIN"] = 0.0
    path = tmp_path / "img.fits"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # astropy warns while the card is made, as it will when it is read
        hdu.header.append(fits.Card.fromstring("ESO-LOG 00:00:00> DATE = '1992-10-26'"))
        hdu.writeto(path, output_verify="silentfix")
    _refused(capsys, ["measure", str(path), "--out", str(tmp_path / "o")], ["GAIN"])


# --- all-or-nothing outputs ---------------------------------------------------------------------------------

def test_a_rerun_replaces_the_folder_as_a_whole(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["render", SCENE, *SMALL, "--out", str(out)]) == 0
    (out / "old-note.txt").write_text("from before")
    assert main(["render", SCENE, *SMALL, "--out", str(out), "--seed", "2"]) == 0
    assert not (out / "old-note.txt").exists() and (out / "image.fits").is_file()
    _nothing_beside(tmp_path, {"o"})


def test_a_folder_that_cannot_be_replaced_keeps_its_old_results(tmp_path, capsys, monkeypatch):
    """The swap's second rename fails (a folder in use on another file system, say): the old folder is put
    back, whole, and the command says why."""
    import stellarframe.pipeline.outputs as outputs

    out = tmp_path / "o"
    assert main(["render", SCENE, *SMALL, "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real_rename = os.rename

    def rename(src, dst):
        if ".staging-" in str(src):
            raise OSError(16, "Device or resource busy")
        return real_rename(src, dst)

    monkeypatch.setattr(outputs.os, "rename", rename)
    _refused(capsys, ["render", SCENE, *SMALL, "--out", str(out), "--seed", "2"],
             ["--out", "cannot be replaced", "old results are intact"])
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    _nothing_beside(tmp_path, {"o"})


def test_a_merge_that_fails_half_way_puts_every_file_back(tmp_path, monkeypatch):
    """``adjust`` / ``calibrate`` add files to a measurement folder: if one cannot be moved in, the ones
    already moved are taken out and the replaced ones restored."""
    import stellarframe.pipeline.outputs as outputs
    from stellarframe.scenes.errors import StellarframeInputError

    d = tmp_path / "m"
    d.mkdir()
    (d / "a.json").write_text("old a")
    (d / "stars.csv").write_text("keep")
    real_replace = os.replace

    def replace(src, dst):
        if str(dst).endswith("b.json"):
            raise OSError(13, "Permission denied", str(dst))
        return real_replace(src, dst)

    monkeypatch.setattr(outputs.os, "replace", replace)
    with pytest.raises(StellarframeInputError, match="cannot be replaced"):
        with outputs.OutputDir(d, merge=True) as stage:
            (stage / "a.json").write_text("new a")
            (stage / "b.json").write_text("new b")
    assert sorted(p.name for p in d.iterdir()) == ["a.json", "stars.csv"]
    assert (d / "a.json").read_text() == "old a"
    _nothing_beside(tmp_path, {"m"})


def test_sigterm_leaves_no_staging_folder(tmp_path):
    """A run killed with SIGTERM (a scheduler's cancel) unwinds: no ``.out.staging-*`` beside the output."""
    out = tmp_path / "o"
    p = subprocess.Popen([sys.executable, "-m", "stellarframe", "run", SCENE, "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not any(".staging-" in q.name for q in tmp_path.iterdir()):
        time.sleep(0.05)
    assert any(".staging-" in q.name for q in tmp_path.iterdir()), "the run never started staging"
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode != 0 and "interrupted" in err
    assert list(tmp_path.iterdir()) == []


def test_a_terrain_render_against_no_scheduler_leaves_nothing(tmp_path, capsys):
    """A scheduler that is not there: one line, exit 2, and no ``.out.partial-*`` (nothing was rendered)."""
    out = tmp_path / "t"
    _refused(capsys, ["render", str(SCENES / "gopss-terrain.toml"), "--out", str(out), "--scheduler",
                      "tcp://127.0.0.1:1"], ["--scheduler", "cannot reach"])
    _nothing_beside(tmp_path, set())


@pytest.mark.parametrize("override,words", [
    ('render.sampler="ldsampler"', ["[render] sampler", "pixel by pixel", '"independent" or "stratified"']),
    ('render.sampler="stratified"', ["[render] spp", "square sample count"]),  # the scene's spp is 4: set 5
])
def test_a_terrain_sampler_it_cannot_use_is_refused_before_any_work(tmp_path, capsys, override, words):
    """A terrain frame is sampled pixel by pixel (render/mitsuba_frame.py): Mitsuba's other samplers, and a
    stratified sampler's non-square sample count, are refused at load, with nothing written."""
    out = tmp_path / "t"
    sets = ["--set", override] + (["--set", "render.spp=5"] if "stratified" in override else [])
    _refused(capsys, ["render", str(SCENES / "gopss-terrain.toml"), "--out", str(out), *sets], words)
    _nothing_beside(tmp_path, set())


@pytest.mark.parametrize("command", ["measure", "solve", "reseau"])
def test_an_input_inside_the_folder_that_would_be_replaced_is_refused(tmp_path, capsys, command):
    """``measure DIR/image.fits --out DIR``: replacing DIR as a whole would delete the image it measured."""
    d = tmp_path / "d"
    d.mkdir()
    rng = np.random.default_rng(6)
    image = _fits(d / "image.fits", 100 + rng.normal(0, 3, (64, 64)))
    (d / "truth.csv").write_text("id\n")
    extra = {"measure": [], "solve": ["--fov-deg", "10"], "reseau": ["--rows", "3", "--cols", "3", "--pitch-px", "20"]}
    _refused(capsys, [command, str(image), *extra[command], "--out", str(d)], ["--out", "holds the input"])
    assert sorted(p.name for p in d.iterdir()) == ["image.fits", "truth.csv"]


# --- mission --from-products ---------------------------------------------------------------------------------

def test_mission_from_products_refuses_what_cannot_go_with_it(tmp_path, capsys):
    mission = str(SCENES / "gopss-mission.toml")
    (tmp_path / "empty").mkdir()
    (tmp_path / "a-file").write_text("x")
    out = tmp_path / "out"
    _refused(capsys, ["mission", mission, "--from-products", str(tmp_path / "empty"), "--out", str(out)],
             ["--from-products", "a scene file cannot go with it"])
    _refused(capsys, ["mission", "--from-products", str(tmp_path / "empty"), "--out", str(out), "--trials", "5"],
             ["--trials cannot go with it"])
    _refused(capsys, ["mission", "--from-products", str(tmp_path / "a-file"), "--out", str(out)],
             ["a-file: not a folder"])
    _refused(capsys, ["mission", "--from-products", str(tmp_path / "empty"), "--out", str(out)],
             ["empty: not a mission products folder"])
    _refused(capsys, ["mission", "--out", str(out)], ["give a scene file, or --from-products DIR"])
    assert not out.exists()
    _nothing_beside(tmp_path, {"empty", "a-file"})
