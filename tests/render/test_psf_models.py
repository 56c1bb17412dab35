"""The PSFs stellar cameras have (scenes/psf_profile.py, scenes/smear.py, render/psf.py), against
closed forms: the annular Airy pattern (scipy's Bessel J1), the geometric blur of a large defocus,
jitter's added variance, a uniform trail's L^2/12, the exact pixel-integrated Gaussian; and Mitsuba
against the analytic renderer with all of them on."""

import math

import numpy as np
import pytest
from scipy.special import j1

from stellarframe.scenes.loader import load_scene

from ..conftest import SCENES

#: the table's cells are 1/8 px: a cell straddling a pixel edge splits its mass evenly where the density has
#: a slope, so a sigma = 1 px Gaussian's pixel values differ from the exact integral by O(c^2 / sigma^2) of the
#: peak (3.3e-3 seen at the worst of five phases)
GAUSS_TABLE_TOL = 5e-3
#: GalSim's Fourier drawing against the closed form, cell by cell, relative to the peak cell
AIRY_TOL = 2e-3
#: a defocus of 4 rms waves: the half-energy radius is the geometric disk's within this fraction
#: (diffraction broadens it by ~lambda/D, 4 % of the blur radius here)
DEFOCUS_R50_TOL = 0.08
#: the trail's added variance, within 2 % (the moments are taken in a finite box)
VARIANCE_TOL = 0.02
#: the jittered table against a filtered still one, relative to the peak: the still table was cut and
#: renormalised at a smaller radius (~0.5 % of the energy beyond it)
JITTER_TOL = 1e-2
#: Mitsuba vs analytic, noise-free, spp 256 on 512 x 512: the Monte Carlo error of a moment centroid is the
#: PSF's rms width (~3 px with the trail) over sqrt(paths per star) (~6e5): ~4 mpx; 10 mpx is 2.5 of it
MITSUBA_CENTROID_TOL_PX = 1e-2
MITSUBA_FLUX_TOL = 3e-3


def _scene(*extra):
    base = ["camera.width_px=512", "camera.height_px=512", "camera.pixel_pitch_um=41.0", "optics.psf_sigma_um=41.0",
            "sky.magnitude_limit=8.0"]
    return load_scene(SCENES / "qian-stellar.toml", base + list(extra))


def _annular_airy(x, eps):
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(x > 0, 2 * j1(x) / x, 1.0)
        b = np.where(x > 0, 2 * j1(eps * x) / (eps * x), 1.0) if eps > 0 else 0.0
    return (a - eps**2 * b) ** 2


def test_airy_table_is_the_annular_airy_pattern():
    from stellarframe.scenes.psf_profile import lambda_over_d_px, psf_model

    sc = _scene('optics.psf="airy"', "optics.aperture_mm=1.0", "optics.obscuration=0.35")
    t = psf_model(sc).tables[0]
    lod = lambda_over_d_px(sc)
    # the closed form, integrated over each cell on a 6 x 6 sub-grid
    e = t.cell_edges_px()
    sub = (np.arange(6) + 0.5) / 6
    c = (e[:-1, None] + sub[None, :] * t.cell_px).ravel()
    I = _annular_airy(np.pi * np.hypot(c[None, :], c[:, None]) / lod, 0.35)
    n = t.mass.shape[0]
    cells = I.reshape(n, 6, n, 6).mean(axis=(1, 3))
    cells /= cells.sum()
    assert np.abs(cells - t.mass).max() / t.mass.max() < AIRY_TOL
    # the obstruction moves energy out of the core: the peak cell falls by (1 - eps^2) against the clear pupil
    t0 = psf_model(_scene('optics.psf="airy"', "optics.aperture_mm=1.0")).tables[0]
    assert t.mass.max() / t0.mass.max() == pytest.approx(1 - 0.35**2, rel=0.03)


def test_large_defocus_approaches_the_geometric_disk():
    from stellarframe.scenes.psf_profile import lambda_over_d_px, psf_model

    a = 4.0
    sc = _scene('optics.psf="airy"', "optics.aperture_mm=1.0", f"optics.defocus_waves={a}")
    t = psf_model(sc).tables[0]
    rho = 8 * math.sqrt(3) * a * lambda_over_d_px(sc)  # the geometric blur radius
    e = t.cell_edges_px()
    c = 0.5 * (e[:-1] + e[1:])
    r = np.hypot(c[None, :], c[:, None]).ravel()
    order = np.argsort(r)
    ee = np.cumsum(t.mass.ravel()[order])
    r50 = r[order][np.searchsorted(ee, 0.5)]
    assert r50 == pytest.approx(rho / math.sqrt(2), rel=DEFOCUS_R50_TOL)


def test_jitter_is_a_gaussian_convolution():
    """GalSim's jittered table against scipy's Gaussian filter of the still table (padded to the same cut)."""
    from scipy.ndimage import gaussian_filter

    from stellarframe.scenes.psf_profile import PSF_OVERSAMPLE, psf_model

    base = ['optics.psf="airy"', "optics.aperture_mm=0.5", "optics.defocus_waves=1.0"]
    t0 = psf_model(_scene(*base)).tables[0]
    t1 = psf_model(_scene(*base, "optics.jitter_um=41.0")).tables[0]
    pad = (t1.mass.shape[0] - t0.mass.shape[0]) // 2
    ref = gaussian_filter(np.pad(t0.mass, pad), sigma=1.0 * PSF_OVERSAMPLE, mode="constant", truncate=6.0)
    ref /= ref.sum()
    assert np.abs(ref - t1.mass).max() / t1.mass.max() < JITTER_TOL


def test_gaussian_table_matches_the_exact_pixel_integral():
    from stellarframe.render.psf import splat_gaussian, splat_table
    from stellarframe.scenes.psf_profile import PsfModel, gaussian_table

    psf = PsfModel((gaussian_table(1.0),), 1.0, 1.0, "Gaussian sigma 1 px")
    rng = np.random.default_rng(1)
    u, v = 20 + rng.random(5), 20 + rng.random(5)
    for k in range(5):
        a = splat_table((40, 40), u[k:k + 1], v[k:k + 1], [1.0], psf, [0])
        b = splat_gaussian((40, 40), u[k:k + 1], v[k:k + 1], [1.0], 1.0)
        assert np.abs(a - b).max() / b.max() < GAUSS_TABLE_TOL


def test_fill_factor_makes_the_signal_depend_on_the_phase():
    """A pixel with a dead border reads a small star at its centre as 1/f^2 brighter than the PSF's mean,
    and one on a pixel corner much fainter; a uniform field (the sum over phases) reads the same."""
    from stellarframe.render.psf import splat_table
    from stellarframe.scenes.psf_profile import psf_model

    f = 0.5
    psf = psf_model(_scene('optics.psf="gaussian"', "optics.psf_sigma_um=8.2", f"detector.pixel_fill_factor={f}"))
    centre = splat_table((21, 21), [10.0], [10.0], [1.0], psf, [0])
    corner = splat_table((21, 21), [10.5], [10.5], [1.0], psf, [0])
    assert centre[10, 10] > 2.0 and corner.sum() < 0.5
    phases = np.linspace(-0.5, 0.5, 16, endpoint=False) + 1 / 32
    uu, vv = np.meshgrid(10 + phases, 10 + phases)
    mean = splat_table((21, 21), uu.ravel(), vv.ravel(), np.full(uu.size, 1 / uu.size), psf, np.zeros(uu.size, int))
    assert mean.sum() == pytest.approx(1.0, rel=1e-3)


def test_smear_adds_a_uniform_trail():
    """A rate about the camera's y axis trails every star along u by omega T f (px); its variance grows by L^2/12."""
    from stellarframe.render.stars import render_star_field
    from stellarframe.scenes.catalog import load_hipparcos

    rate_deg_s = 0.1
    base = ['optics.psf="gaussian"', "sky.catalog_errors=false"]
    cat = load_hipparcos()
    sharp = render_star_field(_scene(*base), cat, noise=False)
    trail = render_star_field(_scene(*base, f"attitude.rate_deg_s=[0.0, {rate_deg_s}, 0.0]"), cat, noise=False)
    sc = _scene(*base)
    f_px = sc.camera.focal_length_mm / (sc.camera.pixel_pitch_um * 1e-3)
    L = math.radians(rate_deg_s) * sc.optics.exposure_s * f_px
    sky = sharp.expected_e.min()
    u, v = sharp.field.u_px, sharp.field.v_px
    R = 12
    k = next(i for i in np.argsort(-sharp.truth["flux_e"]) if R < u[i] < 512 - R and R < v[i] < 512 - R)
    i0, j0 = int(round(v[k])), int(round(u[k]))
    cols = np.arange(j0 - R, j0 + R + 1)

    def var_u(img):
        s = (img[i0 - R:i0 + R + 1, j0 - R:j0 + R + 1] - sky).sum(axis=0)
        m = (s * cols).sum() / s.sum()
        return (s * (cols - m) ** 2).sum() / s.sum(), m

    (v0, m0), (v1, m1) = var_u(sharp.expected_e), var_u(trail.expected_e)
    assert v1 - v0 == pytest.approx(L**2 / 12, rel=VARIANCE_TOL)
    assert abs(m1 - m0) < 0.01  # the truth is the mid-exposure place


def test_bad_psf_keys_are_refused():
    from stellarframe.scenes.errors import SceneError

    with pytest.raises(SceneError, match="optics.psf"):
        _scene("optics.defocus_waves=1.0")
    with pytest.raises(SceneError, match="rate_deg_s"):
        from stellarframe.scenes.smear import smear_rotations

        smear_rotations(_scene("attitude.rate_deg_s=[0.0, 5.0, 0.0]", "optics.exposure_s=1.0"))


@pytest.mark.mitsuba
def test_mitsuba_draws_the_same_tables():
    from stellarframe.render.stars import render_star_field
    from stellarframe.scenes.catalog import load_hipparcos

    extra = ['optics.psf="airy"', "optics.aperture_mm=1.6", "optics.obscuration=0.3", "optics.defocus_waves=0.5",
             "optics.field_defocus_waves=0.4", "optics.jitter_um=8", "detector.pixel_fill_factor=0.8",
             "optics.exposure_s=4.0", "attitude.rate_deg_s=[0.001, 0.002, 0.01]"]
    cat = load_hipparcos()
    a = render_star_field(_scene(*extra), cat, noise=False)
    m = render_star_field(_scene(*extra, 'render.renderer="mitsuba"', "render.spp=256"), cat, noise=False)
    sky = a.expected_e.min()
    R = 10
    checked = 0
    u_all, v_all = a.field.u_px, a.field.v_px
    for u, v in zip(u_all, v_all):
        i0, j0 = int(round(v)), int(round(u))
        if not (R <= i0 < 512 - R and R <= j0 < 512 - R):
            continue
        if np.sum(np.hypot(u_all - u, v_all - v) < 2 * R) > 1:  # a neighbour's wings in the box
            continue
        vv, uu = np.mgrid[-R:R + 1, -R:R + 1]
        out = []
        for img in (a.expected_e, m.expected_e):
            s = img[i0 - R:i0 + R + 1, j0 - R:j0 + R + 1] - sky
            out.append(((s * uu).sum() / s.sum(), (s * vv).sum() / s.sum(), s.sum()))
        (ua, va, fa), (um, vm, fm) = out
        if fa < 200:  # faint stars' moments are dominated by their neighbours' wings
            continue
        assert abs(ua - um) < MITSUBA_CENTROID_TOL_PX and abs(va - vm) < MITSUBA_CENTROID_TOL_PX
        assert abs(fa - fm) / fa < MITSUBA_FLUX_TOL
        checked += 1
    assert checked >= 5
