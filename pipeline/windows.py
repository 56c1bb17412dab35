"""Windowed frames: a star tracker's windowed read-out, for fast Monte Carlo campaigns.

Only a window around each catalogue star's predicted position is rendered (the same
pixel-integrated PSF, sky and detector model as the full frame, star by star) and measured with
the same Gaussian fit, from the known window (tracking mode: the identification is the window's).
Stars with a neighbour inside their window, saturated or off the edge are left out, as the full
pipeline flags them. A trial costs milliseconds instead of seconds; detection and identification
are what it does not exercise (the full-frame mode does).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from stellarframe.measure.centroid import measure_centroids
from stellarframe.render.detector import apply_detector
from stellarframe.render.psf import splat_gaussian
from stellarframe.scenes.catalog import Catalog
from stellarframe.scenes.errors import SceneError, StellarframeInputError
from stellarframe.scenes.forward import ForwardModel
from stellarframe.scenes.model import Scene
from stellarframe.scenes.photometry import expected_electrons
from stellarframe.adjust.attitude import attitude_from_pixels

from .stellar import centroid_scores, solution_record

__all__ = ["simulate_windows"]


def _geometry(scene: Scene, catalog: Catalog, memo: dict):
    """Forward model, selected stars and their fluxes: the same for every trial of a scene (kept in
    ``memo``, a dict owned by the caller, keyed by the scene without its seed)."""
    from stellarframe.scenes.loader import scene_hash

    import dataclasses

    key = scene_hash(dataclasses.replace(scene, scene=dataclasses.replace(scene.scene, seed=0)))
    if key in memo:
        return memo[key]
    fm = ForwardModel(scene)
    cam = fm.intrinsics
    o, d = scene.optics, scene.detector
    sigma = o.psf_sigma_um * 1e-3 / cam.pixel_pitch_mm
    half = max(3, int(np.ceil(3.0 * sigma)))
    fs = fm.field_stars(catalog)
    flux = expected_electrons(fs.stars.mag, aperture_mm=o.aperture_mm, exposure_s=o.exposure_s,
                              quantum_efficiency=d.quantum_efficiency, transmission=o.transmission,
                              zero_point_photons_per_m2_s=o.zero_point_photons_per_m2_s)
    # isolated (no other star of the field within two window half-widths), inside, not saturated
    xy = np.c_[fs.u_px, fs.v_px]
    nn = cKDTree(xy).query(xy, k=2)[0][:, 1] if len(xy) > 1 else np.full(len(xy), np.inf)
    peak = flux / (2 * np.pi * sigma**2) + d.sky_e_per_px
    ok = (nn > 2 * half + 2) & cam.inside(fs.u_px, fs.v_px, half + 1) & (peak < 0.8 * d.full_well_e)
    idx = np.nonzero(ok)[0]
    out = (fm, fs.stars.take(idx), fs.u_px[idx], fs.v_px[idx], flux[idx], sigma, half)
    memo[key] = out
    return out


def simulate_windows(scene: Scene, catalog: Catalog, memo: dict | None = None) -> dict:
    """One trial in windowed mode; returns the solution record (with truth and errors).

    ``memo``: a dict the caller keeps across trials of one scene (the field's geometry is computed once).
    """
    if scene.optics.psf != "gaussian" or scene.render.renderer != "analytic":
        raise SceneError('windowed campaigns use the analytic renderer with a Gaussian PSF',
                         file=scene.source, table="render", key="renderer")
    fm, stars, u, v, flux, sigma, half = _geometry(scene, catalog, {} if memo is None else memo)
    n = len(u)
    if n < 2:
        raise StellarframeInputError(f"{scene.source}: {n} isolated star(s) in the field; a windowed trial needs 2")
    d = scene.detector
    if scene.sky.catalog_errors:  # the true sky, as the full-frame renderer draws it
        srng = np.random.default_rng(np.random.SeedSequence([int(scene.scene.seed), 1]))
        u, v, _ = fm.project(fm.apparent(stars.perturbed(srng)))
    # a mosaic of the windows, each star at its own sub-pixel phase. The windows are spaced by the PSF's
    # splat radius, so that no star's wings fall into another's window: each window holds the pixels a
    # full frame has around its star (the field's stars are isolated by more than a window, _geometry).
    radius = scene.render.stamp_radius_sigma
    gap = int(np.ceil(radius * sigma))
    step = 2 * half + 1 + gap
    k = int(np.ceil(np.sqrt(n)))
    u0, v0 = np.rint(u).astype(int), np.rint(v).astype(int)
    col, row = np.arange(n) % k, np.arange(n) // k
    cu, cv = col * step + half, row * step + half  # window centres in the mosaic
    mu = cu + (u - u0)
    mv = cv + (v - v0)
    shape = (k * step, k * step)
    expected = splat_gaussian(shape, mu, mv, flux, sigma, radius, out=np.full(shape, float(d.sky_e_per_px)))
    rng = np.random.default_rng(scene.scene.seed)
    adu = apply_detector(expected, d, rng).adu.astype(np.float64)
    bkg = np.full(shape, d.sky_e_per_px / d.gain_e_per_adu + d.bias_adu)
    # sky photon noise, read noise and the ADC's quantisation (1/12 ADU^2): what a measured rms holds
    rms = np.full(shape, np.sqrt((d.sky_e_per_px + d.read_noise_e**2) / d.gain_e_per_adu**2 + 1.0 / 12.0))
    c = measure_centroids(adu, cu, cv, rms=rms, background=bkg, method="gaussian-fit",
                          psf_sigma_px=sigma, gain_e_per_adu=d.gain_e_per_adu, fit_sigma=False)
    ok = c.ok
    mu_fit = c.u_px - cu + u0
    mv_fit = c.v_px - cv + v0
    sol = attitude_from_pixels(fm, mu_fit[ok], mv_fit[ok], c.cov_px2[ok], stars.take(np.nonzero(ok)[0]))
    ids = np.array([f"HIP {h}" for h in stars.hip[ok]], dtype=object)
    rec = solution_record(sol, ids, scene)
    rec["truth"]["centroids"] = centroid_scores(mu_fit[ok], mv_fit[ok], c.sigma_u_px[ok], c.sigma_v_px[ok], u[ok], v[ok])
    return rec
