"""The Mitsuba renderer: the sensor's Dr.Jit mapping against the NumPy forward model, the pixel-centre
convention, photometry, fidelity against the analytic renderer, determinism and refusals."""

import dataclasses

import numpy as np
import pytest

from stellarframe.scenes.loader import load_scene

from ..conftest import SCENES

#: docs/targets.md, Mitsuba star fields: the sensor's float32 mapping within 1e-4 px of the float64 model. Compared in normalised
#: coordinates times f: the final pixel coordinate is a float32 too, whose own spacing (1.2e-4 px
#: above 1024, 4.9e-4 px above 4096) is a property of Mitsuba's film coordinates, not of the
#: mapping; the fidelity test below covers the whole chain.
MAPPING_TOL_PX = 1e-4
#: fidelity targets (docs/targets.md, Mitsuba star fields) (noise-free Mitsuba image vs the analytic truth)
FIDELITY_RMS_PX = 1e-3
FIDELITY_MAX_PX = 3e-3
FLUX_RMS = 5e-3


pytestmark = pytest.mark.mitsuba


def _mitsuba_or_skip():
    """The variant the tests run (the ``mitsuba`` marker has skipped them where none can)."""
    from stellarframe.render.variant import choose_variant

    return choose_variant("auto")


def _scene(*extra):
    base = ["render.renderer=\"mitsuba\"", "camera.width_px=1024", "camera.height_px=1024", "camera.pixel_pitch_um=41.0",
            "optics.psf_sigma_um=41.0", "sky.magnitude_limit=8.0", "render.spp=4"]
    return load_scene(SCENES / "qian-stellar.toml", base + list(extra))


def _moments(img, u, v, R=6):
    vv, uu = np.mgrid[-R:R + 1, -R:R + 1]
    out = []
    for ui, vi in zip(u, v):
        i0, j0 = int(round(vi)), int(round(ui))
        s = img[i0 - R:i0 + R + 1, j0 - R:j0 + R + 1]
        out.append(((s * (uu + j0)).sum() / s.sum(), (s * (vv + i0)).sum() / s.sum(), s.sum()))
    return np.array(out)


def test_sensor_mapping_matches_the_numpy_forward_model():
    _mitsuba_or_skip()
    import mitsuba as mi

    from stellarframe.render.mitsuba_plugins import PluginRegistry
    from stellarframe.render.mitsuba_sensor import sensor_class
    from stellarframe.render.mitsuba_stars import sensor_config
    from stellarframe.render.variant import use_variant
    from stellarframe.scenes.forward import ForwardModel, natural_directions
    from stellarframe.scenes.catalog import StarSet

    use_variant()
    sc = _scene("camera.distortion.k1=-0.25", "camera.distortion.k2=0.12", "camera.distortion.p1=3e-4",
                "camera.distortion.p2=3e-4", "camera.distortion.tau_x=0.01")
    fm = ForwardModel(sc)
    plugins = PluginRegistry()
    scene = mi.load_dict({"type": "scene", "sensor": {"type": plugins.add("sensor", sensor_class, sensor_config(sc, fm)),
                                                      "film": {"type": "hdrfilm", "width": 1024, "height": 1024}}})
    plugins.close()  # the sensor holds its configuration; the registry's copy is freed
    sensor = scene.sensors()[0]
    rng = np.random.default_rng(0)
    uu, vv = rng.uniform(0, 1023, 2000), rng.uniform(0, 1023, 2000)
    d = fm.pixel_to_direction(uu, vv)  # apparent directions of these pixels
    # the sensor starts from natural directions: undo aberration to first order via the truth model
    from stellarframe.scenes.rotations import unit_to_radec
    ra, dec = unit_to_radec(d)
    z = np.zeros(ra.size)
    stars = StarSet(np.zeros(ra.size, np.int64), ra, dec, z, z, z, z, z)
    u_np, v_np, _ = fm.project(fm.apparent(stars))
    nat = natural_directions(stars, fm.observer, sc) @ fm.R_cam_from_icrs.T
    # as the renderer places them: on the plane Z = D (float32 positions)
    pos = (nat / nat[:, 2:3] * 1000.0).astype(np.float32)
    xd, yd = sensor.normalised_of_position(pos[:, 0], pos[:, 1], pos[:, 2])
    cam = fm.intrinsics
    u_dr = np.array(xd, float) * cam.f_px + cam.cx
    v_dr = np.array(yd, float) * cam.f_px + cam.cy
    assert np.max(np.hypot(u_dr - u_np, v_dr - v_np)) <= MAPPING_TOL_PX


def test_a_single_star_lands_on_its_pixel():
    """Pins Mitsuba's i + 0.5 pixel centres: a star at OpenCV (u, v) has its centroid at (u, v)."""
    _mitsuba_or_skip()
    from stellarframe.render.stars import render_star_field
    from stellarframe.scenes.catalog import load_hipparcos

    sc = _scene("sky.magnitude_limit=3.0", "effects.distortion=false")
    r = render_star_field(sc, load_hipparcos(), noise=False)
    assert 1 <= len(r.truth["u_px"]) <= 20
    img = r.expected_e - sc.detector.sky_e_per_px
    got = _moments(img, r.truth["u_px"], r.truth["v_px"])
    inside = (r.truth["u_px"] > 8) & (r.truth["u_px"] < 1015) & (r.truth["v_px"] > 8) & (r.truth["v_px"] < 1015)
    assert inside.any()
    err = np.hypot(got[inside, 0] - r.truth["u_px"][inside], got[inside, 1] - r.truth["v_px"][inside])
    assert err.max() < 0.01  # a 0.5 px convention slip would show as 0.7 px


def test_fidelity_against_the_analytic_renderer():
    """Strong distortion, aberration on, >= 300 stars: centroids, fluxes and the magnitude slope."""
    _mitsuba_or_skip()
    from stellarframe.render.stars import render_star_field
    from stellarframe.scenes.catalog import load_hipparcos

    sc = _scene("camera.distortion.k1=-0.25", "camera.distortion.k2=0.12", "camera.distortion.p1=3e-4",
                "camera.distortion.p2=3e-4", "sky.magnitude_limit=8.6", "camera.width_px=2048",
                "camera.height_px=2048", "camera.pixel_pitch_um=20.5", "optics.psf_sigma_um=20.5")
    cat = load_hipparcos()
    rm = render_star_field(sc, cat, noise=False)
    ra = render_star_field(dataclasses.replace(sc, render=dataclasses.replace(sc.render, renderer="analytic")), cat,
                           noise=False)
    t = ra.truth
    from scipy.spatial import cKDTree

    nn = cKDTree(np.c_[t["u_px"], t["v_px"]]).query(np.c_[t["u_px"], t["v_px"]], k=2)[0][:, 1]
    ok = (nn > 14) & (t["u_px"] > 8) & (t["u_px"] < 2039) & (t["v_px"] > 8) & (t["v_px"] < 2039)
    assert ok.sum() >= 300
    sky = sc.detector.sky_e_per_px
    m = _moments(rm.expected_e - sky, t["u_px"][ok], t["v_px"][ok])
    a = _moments(ra.expected_e - sky, t["u_px"][ok], t["v_px"][ok])
    d = np.hypot(m[:, 0] - a[:, 0], m[:, 1] - a[:, 1])
    assert np.sqrt(np.mean(d**2)) <= FIDELITY_RMS_PX and d.max() <= FIDELITY_MAX_PX
    flux_ratio = m[:, 2] / a[:, 2]
    assert np.std(flux_ratio) <= FLUX_RMS and abs(np.mean(flux_ratio) - 1) <= FLUX_RMS
    slope = np.polyfit(t["mag"][ok], np.log10(m[:, 2]), 1)[0]
    assert slope == pytest.approx(-0.4, abs=0.002)


def test_same_seed_one_thread_is_bit_identical(tmp_path):
    _mitsuba_or_skip()
    from stellarframe.pipeline.cli import main

    outs = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        assert main(["render", str(SCENES / "qian-stellar.toml"), "--out", str(out), "--set", "render.renderer=\"mitsuba\"",
                     "--set", "render.threads=1", "--set", "camera.width_px=512", "--set", "camera.height_px=512",
                     "--set", "camera.pixel_pitch_um=82.0", "--set", "optics.psf_sigma_um=82.0"]) == 0
        outs.append((out / "image.fits").read_bytes())
    assert outs[0] == outs[1]
    from astropy.io import fits

    h = fits.getheader(tmp_path / "r0" / "image.fits")
    assert h["VARIANT"].endswith("_mono") and h["RENDERER"] == "mitsuba"


def test_no_star_in_the_field_renders_sky_only(capsys, tmp_path):
    _mitsuba_or_skip()
    from stellarframe.pipeline.cli import main

    out = tmp_path / "o"
    assert main(["render", str(SCENES / "qian-stellar.toml"), "--out", str(out), "--set", "render.renderer=\"mitsuba\"",
                 "--set", "sky.magnitude_limit=-1.5"]) == 0
    assert "no catalogue star" in capsys.readouterr().err


def test_unknown_variant_is_a_scene_error(tmp_path, capsys):
    _mitsuba_or_skip()
    from stellarframe.pipeline.cli import main

    code = main(["render", str(SCENES / "qian-stellar.toml"), "--out", str(tmp_path / "o"),
                 "--set", "render.renderer=\"mitsuba\"", "--set", "render.variant=\"llvm_ad_xyz\""])
    assert code == 2 and "[render] variant" in capsys.readouterr().err


def test_multithreaded_renders_differ_only_at_float_round_off():
    """Several Dr.Jit threads accumulate splats in a nondeterministic order: the difference between
    two renders must stay at float32 round-off of the accumulated values."""
    _mitsuba_or_skip()
    from stellarframe.render.stars import render_star_field
    from stellarframe.scenes.catalog import load_hipparcos

    sc = _scene("render.threads=0")
    cat = load_hipparcos()
    a = render_star_field(sc, cat, noise=False).expected_e
    b = render_star_field(sc, cat, noise=False).expected_e
    peak = a.max()
    assert np.max(np.abs(a - b)) <= 1e-5 * peak  # float32 accumulation: ~1e-7 of the peak per add
    # photometry: the image holds every star's electrons (plus the sky)
    r = render_star_field(sc, cat, noise=False)
    inside = r.expected_e.sum() - sc.detector.sky_e_per_px * r.expected_e.size
    wide_flux = r.truth["flux_e"].sum()
    assert inside == pytest.approx(wide_flux, rel=0.02)  # stars just outside the edge spill in/out
