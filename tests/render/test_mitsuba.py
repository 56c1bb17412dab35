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
#: photons that may land on the other side of a pixel's (or its sensitive square's) edge when two routes
#: compute the same place with different float32 round-off (each moves 1 / paths of a star's flux)
FLIPPED_PHOTONS = 10
#: float32 accumulation: two orders of adding the ~1e4 photons of a bright pixel differ by a random walk
#: of ~sqrt(1e4) x 2^-24 ~ 6e-6 of its value; 1e-4 is a few times the largest seen, far below one photon
SUM_ORDER_REL = 1e-4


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


def _star_render(sc, **kw):
    """The noise-free star electrons of ``sc`` (every star 2e5 e-) and the stars' (unsmeared) pixel places."""
    from stellarframe.render.mitsuba_stars import render_expected_mitsuba
    from stellarframe.scenes.catalog import load_hipparcos
    from stellarframe.scenes.forward import ForwardModel

    fm = ForwardModel(sc)
    wide = fm.field_stars(load_hipparcos(), margin_px=12)
    img, _ = render_expected_mitsuba(sc, fm, wide, np.full(len(wide.stars), 2e5), **kw)
    return img, wide.u_px, wide.v_px


def test_linearised_star_places_match_the_forward_model_of_every_path():
    """The integrator maps each star's emitter centre through the float64 forward model and moves each path's
    point by the map's gradient; its reference maps every path (``Sensor.sample_direction``). With strong
    distortion, aberration, vignetting, a field-varying obscured Airy table, fill factor 0.8 and smear, both
    routes give every star the same centroid (within the float32 film coordinates' spacing) and flux."""
    _mitsuba_or_skip()
    sc = _scene("camera.distortion.k1=-0.25", "camera.distortion.k2=0.12", "camera.distortion.p1=3e-4",
                "camera.distortion.p2=3e-4", 'optics.vignetting="cos4"', 'optics.psf="airy"', "optics.aperture_mm=1.6",
                "optics.obscuration=0.3", "optics.field_defocus_waves=0.4", "detector.pixel_fill_factor=0.8",
                "optics.exposure_s=4.0", "attitude.rate_deg_s=[0.001, 0.002, 0.01]")
    fast, u, v = _star_render(sc)
    ref, _, _ = _star_render(sc, per_path_mapping=True)
    far = np.array([np.sum(np.hypot(u - a, v - b) < 24) == 1 for a, b in zip(u, v)])  # no neighbour in the box
    keep = (u > 12) & (u < 1011) & (v > 12) & (v < 1011) & far
    assert keep.sum() >= 20
    a, b = _moments(fast, u[keep], v[keep], R=10), _moments(ref, u[keep], v[keep], R=10)
    assert np.max(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])) <= MAPPING_TOL_PX
    # the same photons with the same weights; but a photon whose two float32 places straddle the edge of the
    # pixel's sensitive square (fill factor) counts in one route only: a few photons of a star's paths
    paths_per_star = 1024 * 1024 * sc.render.spp // len(u)
    assert np.max(np.abs(a[:, 2] / b[:, 2] - 1)) <= FLIPPED_PHOTONS / paths_per_star


def test_the_integrators_image_equals_mitsubas_film_route():
    """``StellarLight.render`` adds its paths into a one-channel image with ``dr.scatter_reduce``; Mitsuba's
    own route hands the same paths to ``sample``, which puts them into the film's ImageBlock (box filter),
    then develops the film. The two images agree to float32 round-off of the accumulated values."""
    _mitsuba_or_skip()
    import mitsuba as mi

    from stellarframe.render.mitsuba_plugins import PluginRegistry
    from stellarframe.render.mitsuba_stars import star_scene
    from stellarframe.render.variant import use_vector_variant
    from stellarframe.scenes.catalog import load_hipparcos
    from stellarframe.scenes.forward import ForwardModel

    sc = _scene("camera.distortion.k1=-0.25")
    use_vector_variant(sc, "")
    fm = ForwardModel(sc)
    wide = fm.field_stars(load_hipparcos(), margin_px=8)
    assert len(wide.stars) >= 20
    W = H = 1024
    spp, seed = 4, 7
    with PluginRegistry() as plugins:
        s = star_scene(sc, fm, wide, np.full(len(wide.stars), 1e5), plugins, spp=spp, crop=(0, 0, W, H))
        ours = mi.render(s, spp=spp, seed=seed).numpy()[..., 0]
        sensor = s.sensors()[0]
        film = sensor.film()
        film.prepare([])
        block = film.create_block(mi.ScalarVector2u(0), True, False)
        block.set_offset(film.crop_offset())
        sampler = sensor.sampler().clone()
        sampler.set_sample_count(spp)
        sampler.set_samples_per_wavefront(spp)
        sampler.seed(seed, W * H * spp)
        s.integrator().sample(s, sensor, sampler, block, 1.0)
        film.put_block(block)
        theirs = film.develop().numpy()[..., 0]
    assert np.max(np.abs(ours - theirs)) <= SUM_ORDER_REL * ours.max()
    assert ours.sum() == pytest.approx(theirs.sum(), rel=1e-6)
