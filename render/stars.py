"""Star-field rendering: the analytic renderer (truth, fast path) or Mitsuba (renderer of record).

Both select the same catalogue stars, give them the same expected electrons (magnitude, aperture,
exposure, QE, optional cos^4 vignetting) and hand the noise-free image of expected electrons to
the same detector model (:mod:`.detector`); they differ only in how the PSF reaches the pixels:
the analytic renderer splats the exact pixel-integrated Gaussian (or a sub-pixel-integrated Airy
pattern) at the forward-model position; Mitsuba light-traces the stars through the stellarframe
sensor (:mod:`.mitsuba_stars`). Deterministic: the noise comes from
``numpy.random.default_rng(scene.seed)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stellarframe.scenes.catalog import Catalog
from stellarframe.scenes.errors import SceneError
from stellarframe.scenes.forward import FieldStars, ForwardModel
from stellarframe.scenes.model import Scene
from stellarframe.scenes.photometry import expected_electrons
from stellarframe.scenes.psf_profile import PsfModel, gaussian_sigma_px, psf_model
from stellarframe.scenes.smear import smear_length_px, smear_rotations
from stellarframe.scenes.streams import stream
from .detector import apply_detector
from .psf import splat_gaussian, splat_table
from .truth import star_truth

__all__ = ["StarRender", "render_star_field", "render_expected", "sub_exposure_pixels", "psf_scale_px"]


@dataclass(frozen=True)
class StarRender:
    """Result of a star-field render.

    Attributes
    ----------
    adu : ndarray (H, W)
        The image in ADU (unsigned integers).
    truth : dict of column arrays
        One row per star imaged inside the format (:data:`~.truth.TRUTH_COLUMNS`).
    field : FieldStars
        The stars inside the format with their apparent directions.
    forward : ForwardModel
    notes : list of str
        Things the user should know (e.g. "no star above the magnitude limit").
    variant : str or None
        The Mitsuba variant (None for the analytic renderer).
    expected_e : ndarray (H, W) float32
        The noise-free expected electrons (stars + sky) before the detector (float32, 6e-8 relative: the
        detector drew from the float64 image; a frame kept in float64 is 134 MB at 4096^2).
    """

    adu: np.ndarray
    truth: dict
    field: FieldStars
    forward: ForwardModel
    notes: list
    variant: str | None = None
    expected_e: np.ndarray | None = None


def sub_exposure_pixels(fm: ForwardModel, wide: FieldStars, rotations) -> tuple[np.ndarray, np.ndarray]:
    """Each star's place in each sub-exposure of a smeared frame (scenes/smear.py): u, v (N, K) px."""
    if len(rotations) == 1 and np.array_equal(rotations[0], np.eye(3)):
        return wide.u_px[:, None], wide.v_px[:, None]
    X = wide.apparent @ fm.R_cam_from_icrs.T
    Xk = np.einsum("kij,nj->nki", rotations, X).reshape(-1, 3)
    u, v, _ = fm.intrinsics.project(Xk)
    return u.reshape(len(X), -1), v.reshape(len(X), -1)


def psf_scale_px(scene: Scene, psf: PsfModel | None) -> float:
    """The PSF's rms width along an axis (px): the Gaussian's sigma, or the first table's."""
    if psf is None:
        return gaussian_sigma_px(scene)
    return float(np.sqrt(psf.tables[0].second_moment_px2()))


def render_expected(scene: Scene, fm: ForwardModel, wide: FieldStars, flux_e, true_stars=None, *,
                    psf: PsfModel | None | str = "scene") -> tuple[np.ndarray, str | None]:
    """Noise-free expected electrons per pixel (stars + sky), (H, W), and the Mitsuba variant (or None).

    ``wide.u_px, v_px`` are where the analytic renderer puts the stars; ``true_stars`` (default
    ``wide.stars``) are the places Mitsuba light-traces, which must be the same stars. The PSF is the
    exact pixel-integrated Gaussian or a table of scenes/psf_profile.py (``psf``: the scene's, built here
    unless the caller has it); a smeared frame adds its sub-exposures (scenes/smear.py)."""
    if isinstance(psf, str):
        psf = psf_model(scene)
    cam = fm.intrinsics
    d = scene.detector
    shape = (cam.height_px, cam.width_px)
    if scene.render.renderer == "mitsuba":
        from .mitsuba_stars import render_expected_mitsuba

        stars_e, variant = render_expected_mitsuba(scene, fm, wide, flux_e, stars=true_stars, psf=psf)
        return stars_e + float(d.sky_e_per_px), variant
    # float32, as Mitsuba's: the stamps are summed in float64 per pixel and rounded once into the frame
    # (render/psf.py add_to_pixels; 6e-8 of the charge, far below its Poisson noise), and the frame is half
    # the memory of a float64 one (67 MB at 4096^2, a campaign trial's largest array)
    expected = np.full(shape, float(d.sky_e_per_px), np.float32)
    uk, vk = sub_exposure_pixels(fm, wide, smear_rotations(scene))
    k = uk.shape[1]
    fk = np.repeat(np.asarray(flux_e, float) / k, k)
    if psf is None:
        splat_gaussian(shape, uk.ravel(), vk.ravel(), fk, gaussian_sigma_px(scene), scene.render.stamp_radius_sigma,
                       out=expected)
    else:
        zone = np.repeat(psf.zone(wide.u_px, wide.v_px, cam.cx, cam.cy), k)
        splat_table(shape, uk.ravel(), vk.ravel(), fk, psf, zone, out=expected)
    return expected, None


def render_star_field(scene: Scene, catalog: Catalog, *, noise: bool = True, expected: bool = True) -> StarRender:
    """Render a stellar scene (analytic or Mitsuba, per ``scene.render.renderer``) through the detector.

    ``expected`` False leaves ``expected_e`` out (a campaign's trial does not need it: 67 MB at 4096^2)."""
    if scene.scene.kind != "stellar":
        raise SceneError('a terrain scene is rendered by `stellarframe render` (pipeline/terrain.py), not as a star field',
                         file=scene.source, table="scene", key="kind")
    fm = ForwardModel(scene)
    cam = fm.intrinsics
    o, d = scene.optics, scene.detector
    psf = psf_model(scene)
    sigma_px = psf_scale_px(scene, psf)
    reach = scene.render.stamp_radius_sigma * sigma_px if psf is None else psf.radius_px
    margin = reach + smear_length_px(scene)
    wide = fm.field_stars(catalog, margin_px=margin)
    true = wide.stars
    if scene.sky.catalog_errors and len(wide.stars):
        # the true sky: catalogue places moved by their stated errors (its own random stream, so the
        # detector noise of a seed does not change when this is switched)
        srng = stream(scene.scene.seed, "true_sky")
        true = wide.stars.perturbed(srng)
        app = fm.apparent(true)
        tu, tv, _ = fm.project(app)
        tx, ty = cam.pixel_to_film_mm(tu, tv)
        wide = FieldStars(wide.stars, app, tu, tv, tx, ty)
    flux = expected_electrons(wide.stars.mag, aperture_mm=o.aperture_mm, exposure_s=o.exposure_s,
                              quantum_efficiency=d.quantum_efficiency, transmission=o.transmission,
                              zero_point_photons_per_m2_s=o.zero_point_photons_per_m2_s)
    if o.vignetting == "cos4":
        # cos^4 of the angle between the sensor-side ray and the axis (the sensor applies the same)
        rays = cam.rays(wide.u_px, wide.v_px)
        flux = flux * rays[:, 2] ** 4
    expected_e, variant = render_expected(scene, fm, wide, flux, true_stars=true, psf=psf)
    rng = np.random.default_rng(scene.scene.seed) if noise else None
    det = apply_detector(expected_e, d, rng, noise=noise)
    kept = expected_e.astype(np.float32) if expected else None
    del expected_e
    inside = cam.inside(wide.u_px, wide.v_px)
    idx = np.nonzero(inside)[0]
    field = FieldStars(wide.stars.take(idx), wide.apparent[idx], wide.u_px[idx], wide.v_px[idx],
                       wide.x_mm[idx], wide.y_mm[idx])
    # a star is flagged saturated when any pixel within 2 sigma of it hit the well or the ADC top
    r = max(1, int(np.ceil(2 * sigma_px)))
    sat = np.zeros(idx.size, bool)
    for k, (uu, vv) in enumerate(zip(field.u_px, field.v_px)):
        i0, j0 = int(round(vv)), int(round(uu))
        sat[k] = bool(det.saturated[max(i0 - r, 0):i0 + r + 1, max(j0 - r, 0):j0 + r + 1].any())
    notes = []
    if idx.size == 0:
        notes.append(f"no catalogue star brighter than Hp {scene.sky.magnitude_limit} falls in the field: "
                     "the image holds sky and noise only")
    return StarRender(det.adu, star_truth(field, flux[idx], sat), field, fm, notes, variant, kept)
