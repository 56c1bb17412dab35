"""Bad input: each case exits with code 2, names the file / table / key, and writes nothing."""


import numpy as np
import pytest

from stellarframe.pipeline.cli import main

from ..conftest import SCENES

BASE = (SCENES / "qian-stellar.toml").read_text()


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


# (name, scene text transform or None, extra CLI args, words the message must contain)
SCENE_CASES = [
    ("misspelled key", lambda t: _edit(t, "focal_length_mm = 125.63", "focal_lenght_mm = 125.63"), [],
     ["[camera] focal_lenght_mm", "did you mean 'focal_length_mm'"]),
    ("wrong unit in key", lambda t: _edit(t, "focal_length_mm = 125.63", "focal_length_m = 0.12563"), [],
     ["[camera] focal_length_m", "focal_length_mm"]),
    ("missing key", lambda t: _edit(t, "pixel_pitch_um = 10.25\n", ""), [], ["[camera] pixel_pitch_um", "missing"]),
    ("string for a number", lambda t: _edit(t, "width_px = 4096", 'width_px = "4096"'), [],
     ["[camera] width_px", "integer"]),
    ("float for an integer", lambda t: _edit(t, "width_px = 4096", "width_px = 4096.5"), [],
     ["[camera] width_px", "integer"]),
    ("focal length <= 0", lambda t: _edit(t, "focal_length_mm = 125.63", "focal_length_mm = 0.0"), [],
     ["[camera] focal_length_mm", "> 0"]),
    ("|dec| > 90", lambda t: _edit(t, "dec_deg = 25.0", "dec_deg = 95.0"), [], ["[attitude] dec_deg", "<= 90"]),
    ("pixel pitch <= 0", lambda t: _edit(t, "pixel_pitch_um = 10.25", "pixel_pitch_um = -10.25"), [],
     ["[camera] pixel_pitch_um", "> 0"]),
    ("negative noise", lambda t: _edit(t, "read_noise_e = 8.0", "read_noise_e = -1.0"), [],
     ["[detector] read_noise_e", ">= 0"]),
    ("width 0", lambda t: _edit(t, "width_px = 4096", "width_px = 0"), [], ["[camera] width_px", ">= 1"]),
    ("PSF in one pixel", lambda t: _edit(t, "psf_sigma_um = 10.25", "psf_sigma_um = 1e-6"), [],
     ["[optics] psf_sigma_um", "cannot be centroided"]),
    ("bits > 32", lambda t: _edit(t, "bits = 16", "bits = 40"), [], ["[detector] bits", "<= 32"]),
    ("epoch unparsable", lambda t: _edit(t, 'epoch_utc = "2026-06-01T00:00:00"', 'epoch_utc = "June 1st"'), [],
     ["[scene] epoch_utc", "ISO-8601"]),
    ("unknown table", lambda t: _edit(t, "[optics]", "[optic]"), [], ["[optic]", "did you mean 'optics'"]),
    ("misspelled choice", lambda t: _edit(t, 'psf = "gaussian"', 'psf = "gausian"'), [],
     ["[optics] psf", "did you mean 'gaussian'"]),
    ("number for a boolean", lambda t: _edit(t, "aberration = true", "aberration = 1"), [],
     ["[effects] aberration", "true or false"]),
    ("NaN", lambda t: _edit(t, "exposure_s = 0.2", "exposure_s = nan"), [], ["[optics] exposure_s", "finite"]),
    ("not TOML", lambda t: t + "\n[[[broken\n", [], ["not valid TOML"]),
    ("refraction in orbit", lambda t: _edit(t, "refraction = false", "refraction = true"), [],
     ["[effects] refraction", "ground"]),
    ("ground site without latitude", lambda t: _edit(t, 'kind = "inertial"', 'kind = "ground"\nlongitude_deg = 10.0'), [],
     ["[platform] latitude_deg", "ground"]),
    ("list of the wrong length", lambda t: _edit(t, "principal_point_mm = [0.0, 0.0]", "principal_point_mm = [0.0]"), [],
     ["[camera] principal_point_mm", "2 numbers"]),
    ("stellar scene relabelled terrain", lambda t: _edit(t, 'kind = "stellar"', 'kind = "terrain"'), [],
     ["[attitude] ra_deg", "terrain scene has no key"]),
    ("Airy PSF without an aperture", lambda t: _edit(t, "aperture_mm = 40.0", "aperture_mm = 0.0"), [],
     ["[optics] aperture_mm", "> 0"]),
    ("unknown vignetting", lambda t: _edit(t, 'psf = "gaussian"', 'psf = "gaussian"\nvignetting = "cos3"'), [],
     ["[optics] vignetting", "cos4"]),
    ("override unknown key", None, ["--set", "camera.focal_lenght_mm=100"],
     ["--set", "[camera] focal_lenght_mm", "did you mean"]),
    ("override unknown table", None, ["--set", "camra.focal_length_mm=100"], ["--set", "[camra]", "did you mean 'camera'"]),
    ("override not key=value", None, ["--set", "camera.focal_length_mm"], ["--set", "table.key=value"]),
    ("override bad TOML value", None, ["--set", "camera.principal_point_mm=[0.0,"], ["--set", "TOML value"]),
    ("override out of range", None, ["--set", "attitude.dec_deg=-91"], ["--set", "[attitude] dec_deg", ">= -90"]),
    ("override wrong type", None, ["--set", "camera.focal_length_mm=long"], ["--set", "[camera] focal_length_mm", "a number"]),
    ("override out of range in a sub-table", None, ["--set", "camera.distortion.k1=99"],
     ["--set", "[camera.distortion] k1", "<= 10"]),
    ("negative seed", None, ["--seed", "-3"], ["--seed", ">= 0"]),
    # one schema per scene kind: the other kind's keys are refused, never silently ignored
    ("terrain attitude key on a stellar scene", None, ["--set", "attitude.omega_deg=10"],
     ["--set", "[attitude] omega_deg", "stellar scene", "terrain"]),
    ("terrain table on a stellar scene", lambda t: t + "\n[film]\nshrinkage_ppm = 100.0\n", [],
     ["[film]", "stellar scene has no [film] table"]),
    ("terrain render key on a stellar scene", None, ["--set", "render.window_px=[0, 0, 16, 16]"],
     ["--set", "[render] window_px", "stellar scene"]),
    ("negative prior sigma", None, ["--set", "attitude.prior_sigma_deg=[0.02, -0.02, 0.1]"],
     ["[attitude] prior_sigma_deg", "[0, 10]"]),
    ("prior sigma of the wrong length", None, ["--set", "attitude.prior_sigma_deg=[0.02, 0.02]"],
     ["--set", "[attitude] prior_sigma_deg", "3 numbers"]),
    ("oracle not a boolean", None, ["--set", "measure.oracle=1"], ["--set", "[measure] oracle", "true or false"]),
    ("defocus on a Gaussian PSF", None, ["--set", "optics.defocus_waves=1.0"], ["[optics] defocus_waves", 'optics.psf = "airy"']),
    ("obscuration out of range", None, ["--set", 'optics.psf="airy"', "--set", "optics.obscuration=0.95"],
     ["--set", "[optics] obscuration"]),
    ("fill factor out of range", None, ["--set", "detector.pixel_fill_factor=0.1"], ["--set", "[detector] pixel_fill_factor"]),
    ("angular rate too high", None, ["--set", "attitude.rate_deg_s=[0.0, 20.0, 0.0]"], ["[attitude] rate_deg_s", "10 deg/s"]),
    ("weather error without refraction", None, ["--set", "calibration.sigma_pressure_hpa=2.0"],
     ["[calibration] sigma_pressure_hpa", "effects.refraction"]),
    ("negative pointing sigma", None, ["--set", "attitude.pointing_sigma_deg=[0.05, -0.05, 0.2]"],
     ["[attitude] pointing_sigma_deg", "[0, 10]"]),
    ("unknown centroid method", None, ["--set", 'measure.centroid="psf"'], ["--set", "[measure] centroid", "epsf-fit"]),
    ("terrain-only key in a stellar file", lambda t: _edit(t, "dec_deg = 25.0", "dec_deg = 25.0\nkappa_deg = 3.0"), [],
     ["[attitude] kappa_deg", "stellar scene", "terrain"]),
]


@pytest.mark.parametrize("name,transform,extra,words", SCENE_CASES, ids=[c[0] for c in SCENE_CASES])
@pytest.mark.parametrize("command", ["run", "render"])
def test_bad_scene_is_refused_and_nothing_is_written(tmp_path, capsys, name, transform, extra, words, command):
    scene = tmp_path / "scene.toml"
    scene.write_text(transform(BASE) if transform else BASE)
    out = tmp_path / "out"
    code = main([command, str(scene), "--out", str(out), *extra])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1, "one line on stderr"
    for w in words:
        assert w in err, (w, err)
    if "--set" not in extra and "--seed" not in extra:
        assert str(scene) in err  # the message names the file
    else:  # a value given on the command line is blamed on the option that gave it, not on the file
        assert "--set" in err or "--seed" in err, err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.toml"], "staging left behind"


def test_missing_scene_file(tmp_path, capsys):
    code = main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "nope.toml" in err and "not found" in err
    assert not (tmp_path / "o").exists()


def test_existing_output_folder_is_left_untouched_on_error(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    scene = tmp_path / "s.toml"
    scene.write_text(_edit(BASE, "bits = 16", "bits = 0"))
    assert main(["run", str(scene), "--out", str(out)]) == 2
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["run", str(SCENES / "qian-stellar.toml"), "--out", str(f)]) == 2
    assert "not a folder" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["zeros", "nan", "garbage", "missing", "rgb-fits"])
def test_bad_images_are_refused(tmp_path, capsys, kind):
    from astropy.io import fits

    p = tmp_path / "img.fits"
    if kind == "zeros":
        fits.PrimaryHDU(np.zeros((64, 64), np.float32)).writeto(p)
    elif kind == "nan":
        fits.PrimaryHDU(np.full((64, 64), np.nan, np.float32)).writeto(p)
    elif kind == "garbage":
        p.write_bytes(b"SIMPLE  = nonsense" * 50)
    elif kind == "rgb-fits":
        fits.PrimaryHDU(np.ones((3, 64, 64), np.float32)).writeto(p)
    out = tmp_path / "out"
    code = main(["measure", str(p), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "img.fits" in err, err
    assert not out.exists()


@pytest.mark.parametrize("card,value,words", [("GAIN", 0.0, "GAIN"), ("GAIN", -2.0, "GAIN"), ("GAIN", "nan", "GAIN"),
                                              ("SATURATE", 0.0, "SATURATE"), ("PSFSIGMA", "abc", "PSFSIGMA")])
def test_bad_fits_cards_are_refused(tmp_path, capsys, card, value, words):
    """A FITS card the measurement uses must be a finite number (> 0 for a gain, a saturation level, a PSF sigma):
    GAIN = 0 divided by zero, PSFSIGMA = 'abc' raised a traceback."""
    from astropy.io import fits

    p = tmp_path / "img.fits"
    hdu = fits.PrimaryHDU(np.random.default_rng(1).normal(100, 5, (64, 64)).astype(np.float32))
    hdu.header[card] = value  # "nan" as a string: astropy writes no NaN, other writers do
    hdu.writeto(p)
    code = main(["measure", str(p), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and words in err[0] and "img.fits" in err[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("rows,words", [("1,1\n1,1\n1,1\n1,1\n", "does not determine"),
                                        ("1,nan\n1,1\n2,1\n4,1\n", "finite")])
def test_precision_refuses_a_degenerate_or_nan_layout(tmp_path, capsys, rows, words):
    """All stars at one point read as 2.3e8" before; a NaN coordinate printed nan."""
    p = tmp_path / "layout.csv"
    p.write_text("x_mm,y_mm\n" + rows)
    assert main(["precision", "--stars", "4", "--layout", str(p), "--focal-length-mm", "100", "--half-field-mm", "10",
                 "--dec-deg", "25", "--m0-um", "5"]) == 2
    assert words in capsys.readouterr().err


def test_precision_bad_layout(capsys):
    code = main(["precision", "--stars", "6", "--layout", "grid", "--focal-length-mm", "100", "--half-field-mm", "10",
                 "--dec-deg", "10", "--m0-um", "5"])
    assert code == 2 and "square number" in capsys.readouterr().err


@pytest.mark.parametrize("content,words", [
    ("u_px,v_px\n1,2\n", "missing column"),
    ("u_px,v_px,sigma_u_px,sigma_v_px,id\n1,2,0.1,0.1,HIP 1\n3,4\n", "line 3"),
    ("u_px,v_px,sigma_u_px,sigma_v_px,id\n1,2,0.1,0.1,star one\n5,6,0.1,0.1,HIP 2\n", "HIP <number>"),
    ("u_px,v_px,sigma_u_px,sigma_v_px,id\nx,2,0.1,0.1,HIP 1\n", "not a number"),
    ("", "empty file"),
    # a star listed twice (the claimed sigma would shrink by sqrt 2), a zero or negative sigma, a position of 1e300
    ("u_px,v_px,sigma_u_px,sigma_v_px,id\n1,2,0.1,0.1,HIP 1\n1,2,0.1,0.1,HIP 1\n", "listed twice"),
    ("u_px,v_px,sigma_u_px,sigma_v_px,id\n1,2,0,0.1,HIP 1\n5,6,0.1,0.1,HIP 2\n", "must be > 0"),
    ("u_px,v_px,sigma_u_px,sigma_v_px,id\n1,2,-0.1,0.1,HIP 1\n5,6,0.1,0.1,HIP 2\n", "must be > 0"),
    ("u_px,v_px,sigma_u_px,sigma_v_px,cov_uv_px2,id\n1,2,0.1,0.1,0.5,HIP 1\n5,6,0.1,0.1,0,HIP 2\n", "positive definite"),
    ("u_px,v_px,sigma_u_px,sigma_v_px,id\n1e300,2,0.1,0.1,HIP 1\n5,6,0.1,0.1,HIP 2\n", "within"),
])
def test_adjust_refuses_bad_star_tables(tmp_path, capsys, content, words):
    d = tmp_path / "m"
    d.mkdir()
    (d / "stars.csv").write_text(content)
    code = main(["adjust", str(d), "--scene", str(SCENES / "qian-stellar.toml")])
    err = capsys.readouterr().err
    assert code == 2 and words in err and "stars.csv" in err, err
    assert sorted(p.name for p in d.iterdir()) == ["stars.csv"]


def test_adjust_needs_a_folder(tmp_path, capsys):
    assert main(["adjust", str(tmp_path / "nope"), "--scene", str(SCENES / "qian-stellar.toml")]) == 2
    assert "not a folder" in capsys.readouterr().err


@pytest.mark.parametrize("args,words", [
    (["centroid-test", "--sigma-px", "0.5,x", "--out", "O"], "--sigma-px"),
    (["centroid-test", "--snr", "0", "--out", "O"], "--snr"),
    (["centroid-test", "--estimators", "gaussian-fit,psf-magic", "--out", "O"], "psf-magic"),
    (["centroid-test", "--stars", "3", "--out", "O"], "--stars"),
    (["solve", "MISSING.jpg", "--fov-deg", "10"], "MISSING.jpg"),
    (["solve", "MISSING.jpg", "--fov-deg", "10", "--epoch-utc", "soon"], "--epoch-utc"),
    (["measure", "MISSING.fits", "--out", "O", "--psf-sigma-px", "-1"], "--psf-sigma-px"),
    (["run", str(SCENES / "qian-stellar.toml"), "--out", ""], "empty path"),
    (["measure", "MISSING.fits", "--out", "O", "--psf-sigma-px", "1e6"], "--psf-sigma-px"),
    (["solve", "MISSING.jpg", "--fov-deg", "10", "--psf-sigma-px", "1e6"], "--psf-sigma-px"),
])
def test_other_commands_refuse_bad_arguments(tmp_path, capsys, args, words):
    args = [str(tmp_path / a) if a in ("O", "MISSING.jpg", "MISSING.fits") else a for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert words in err, err
    assert not (tmp_path / "O").exists()


@pytest.mark.parametrize("args", [
    ["measure", "MISSING.fits", "--out", "O", "--psf-sigma-px", "inf"],
    ["solve", "MISSING.jpg", "--fov-deg", "nan"],
    ["budget", "S.toml", "--out", "O", "--calibration-sigma-um", "inf"],
    ["centroid-test", "--background-e", "inf", "--out", "O"],
    ["precision", "--stars", "9", "--layout", "grid", "--focal-length-mm", "inf", "--half-field-mm", "20",
     "--dec-deg", "25", "--m0-um", "5"],
])
def test_float_options_refuse_inf_and_nan_when_parsed(capsys, args):
    """inf and nan pass a "> 0" check: every float option refuses them at parsing, in one line, exit 2."""
    with pytest.raises(SystemExit) as e:
        main(args)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "finite number" in err[0], err
