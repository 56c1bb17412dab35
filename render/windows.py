"""A star tracker's windowed read-out: the field's isolated stars, and a mosaic of one window per star.

Each window holds the pixels a full frame has around its star: the same pixel-integrated PSF, sky and
detector model, each star at its own sub-pixel phase, and windows spaced in the mosaic by the PSF's
splat radius so that no star's wings fall into another's window. The stars kept are those a full frame
would measure cleanly: no other field star within two window half-widths, inside the format, below
0.8 of the full well.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from stellarframe.scenes.catalog import Catalog, StarSet
from stellarframe.scenes.forward import ForwardModel
from stellarframe.scenes.model import Scene
from stellarframe.scenes.photometry import expected_electrons

from .detector import apply_detector
from .psf import splat_gaussian

__all__ = ["WindowField", "window_field", "WindowMosaic", "render_window_mosaic"]


@dataclass(frozen=True, eq=False)
class WindowField:
    """The stars a windowed read-out follows: forward model, stars and their catalogue pixels (N,), expected
    electrons, the PSF width (px) and the window half-width (px)."""

    forward: ForwardModel
    stars: StarSet
    u_px: np.ndarray
    v_px: np.ndarray
    flux_e: np.ndarray
    sigma_px: float
    half_px: int


def window_field(scene: Scene, catalog: Catalog) -> WindowField:
    """The scene's windowed stars (the same for every trial of a scene)."""
    fm = ForwardModel(scene)
    cam = fm.intrinsics
    o, d = scene.optics, scene.detector
    sigma = o.psf_sigma_um * 1e-3 / cam.pixel_pitch_mm
    half = max(3, int(np.ceil(3.0 * sigma)))
    fs = fm.field_stars(catalog)
    flux = expected_electrons(fs.stars.mag, aperture_mm=o.aperture_mm, exposure_s=o.exposure_s,
                              quantum_efficiency=d.quantum_efficiency, transmission=o.transmission,
                              zero_point_photons_per_m2_s=o.zero_point_photons_per_m2_s)
    xy = np.c_[fs.u_px, fs.v_px]
    nn = cKDTree(xy).query(xy, k=2)[0][:, 1] if len(xy) > 1 else np.full(len(xy), np.inf)
    peak = flux / (2 * np.pi * sigma**2) + d.sky_e_per_px
    ok = (nn > 2 * half + 2) & cam.inside(fs.u_px, fs.v_px, half + 1) & (peak < 0.8 * d.full_well_e)
    idx = np.nonzero(ok)[0]
    return WindowField(fm, fs.stars.take(idx), fs.u_px[idx], fs.v_px[idx], flux[idx], sigma, half)


@dataclass(frozen=True, eq=False)
class WindowMosaic:
    """The read-out: ``adu`` (mosaic image), each window's centre in it (``centre_u_px``, ``centre_v_px``)
    and the frame pixel that centre stands for (``frame_u0``, ``frame_v0``, integers)."""

    adu: np.ndarray
    centre_u_px: np.ndarray
    centre_v_px: np.ndarray
    frame_u0: np.ndarray
    frame_v0: np.ndarray


def render_window_mosaic(scene: Scene, field: WindowField, u_true_px, v_true_px) -> WindowMosaic:
    """Render the windows of ``field`` with its stars at their true pixels (N,), the scene seed's noise."""
    d = scene.detector
    u, v = np.asarray(u_true_px, float), np.asarray(v_true_px, float)
    n = len(u)
    half, sigma = field.half_px, field.sigma_px
    radius = scene.render.stamp_radius_sigma
    step = 2 * half + 1 + int(np.ceil(radius * sigma))
    k = int(np.ceil(np.sqrt(n)))
    u0, v0 = np.rint(u).astype(int), np.rint(v).astype(int)
    col, row = np.arange(n) % k, np.arange(n) // k
    cu, cv = col * step + half, row * step + half
    shape = (k * step, k * step)
    expected = splat_gaussian(shape, cu + (u - u0), cv + (v - v0), field.flux_e, sigma, radius,
                              out=np.full(shape, float(d.sky_e_per_px)))
    adu = apply_detector(expected, d, np.random.default_rng(scene.scene.seed)).adu.astype(np.float64)
    return WindowMosaic(adu, cu, cv, u0, v0)
