"""The analytic star-field renderer: pixel-integrated PSF splats + the detector model.

This is the truth and the fast path (issue 3 adds Mitsuba as the renderer of record): every star
of the catalogue whose image falls on or near the format is splatted at its forward-model position
with its expected electrons, the sky is added, and :mod:`.detector` draws the noise.
Deterministic: the noise comes from ``numpy.random.default_rng(scene.seed)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..scenes.catalog import Catalog
from ..scenes.errors import SceneError
from ..scenes.forward import FieldStars, ForwardModel
from ..scenes.model import Scene
from ..scenes.photometry import expected_electrons
from .detector import apply_detector
from .psf import splat_gaussian
from .truth import star_truth

__all__ = ["StarRender", "render_star_field"]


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
    """

    adu: np.ndarray
    truth: dict
    field: FieldStars
    forward: ForwardModel
    notes: list


def render_star_field(scene: Scene, catalog: Catalog, *, noise: bool = True) -> StarRender:
    """Render a stellar scene with the analytic renderer."""
    if scene.scene.kind != "stellar":
        raise SceneError('terrain scenes need the terrain renderer (issue 7), not built yet',
                         file=scene.source, table="scene", key="kind")
    if scene.render.renderer != "analytic":
        raise SceneError('the Mitsuba renderer arrives with issue 3 and is not built yet; '
                         'use renderer = "analytic"', file=scene.source, table="render", key="renderer")
    if scene.optics.psf != "gaussian":
        raise SceneError('the Airy PSF arrives with the Mitsuba renderer (issue 3) and is not built yet; '
                         'use psf = "gaussian"', file=scene.source, table="optics", key="psf")
    fm = ForwardModel(scene)
    cam = fm.intrinsics
    sigma_px = scene.optics.psf_sigma_um * 1e-3 / cam.pixel_pitch_mm
    margin = scene.render.stamp_radius_sigma * sigma_px
    wide = fm.field_stars(catalog, margin_px=margin)
    o, d = scene.optics, scene.detector
    flux = expected_electrons(wide.stars.mag, aperture_mm=o.aperture_mm, exposure_s=o.exposure_s,
                              quantum_efficiency=d.quantum_efficiency, transmission=o.transmission,
                              zero_point_photons_per_m2_s=o.zero_point_photons_per_m2_s)
    shape = (cam.height_px, cam.width_px)
    expected = np.full(shape, float(d.sky_e_per_px))
    splat_gaussian(shape, wide.u_px, wide.v_px, flux, sigma_px, scene.render.stamp_radius_sigma, out=expected)
    rng = np.random.default_rng(scene.scene.seed) if noise else None
    det = apply_detector(expected, d, rng, noise=noise)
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
    return StarRender(det.adu, star_truth(field, flux[idx], sat), field, fm, notes)
