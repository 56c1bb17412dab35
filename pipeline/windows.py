"""Windowed campaign trials: a star tracker's windowed read-out (render/windows.py), measured with the
Gaussian fit from the known window and adjusted (tracking mode: the identification is the window's).
A trial costs milliseconds instead of seconds; detection and identification are what it does not exercise
(the full-frame mode does). It measures with the known background, noise rms and PSF width
(docs/architecture.md "Knowledge boundary").
"""

from __future__ import annotations

import numpy as np

from stellarframe.adjust.attitude import attitude_from_pixels
from stellarframe.measure.centroid import measure_centroids
from stellarframe.render.windows import render_window_mosaic, window_field
from stellarframe.scenes.catalog import Catalog
from stellarframe.scenes.errors import SceneError, StellarframeInputError
from stellarframe.scenes.model import Scene

from .stellar import centroid_scores, solution_record

__all__ = ["simulate_windows"]


def simulate_windows(scene: Scene, catalog: Catalog, memo: dict | None = None) -> dict:
    """One trial in windowed mode; returns the solution record (with truth and errors).

    ``memo``: a dict the caller keeps across trials of one scene (the window field is computed once).
    """
    import dataclasses

    from stellarframe.scenes.loader import scene_hash

    if scene.optics.psf != "gaussian" or scene.render.renderer != "analytic":
        raise SceneError('windowed campaigns use the analytic renderer with a Gaussian PSF',
                         file=scene.source, table="render", key="renderer")
    memo = {} if memo is None else memo
    key = scene_hash(dataclasses.replace(scene, scene=dataclasses.replace(scene.scene, seed=0)))
    if key not in memo:
        memo[key] = window_field(scene, catalog)
    field = memo[key]
    fm, stars, u, v = field.forward, field.stars, field.u_px, field.v_px
    n = len(u)
    if n < 2:
        raise StellarframeInputError(f"{scene.source}: {n} isolated star(s) in the field; a windowed trial needs 2")
    d = scene.detector
    if scene.sky.catalog_errors:  # the true sky, as the full-frame renderer draws it
        srng = np.random.default_rng(np.random.SeedSequence([int(scene.scene.seed), 1]))
        u, v, _ = fm.project(fm.apparent(stars.perturbed(srng)))
    mosaic = render_window_mosaic(scene, field, u, v)
    shape = mosaic.adu.shape
    bkg = np.full(shape, d.sky_e_per_px / d.gain_e_per_adu + d.bias_adu)
    # sky photon noise, read noise and the ADC's quantisation (1/12 ADU^2): what a measured rms holds
    rms = np.full(shape, np.sqrt((d.sky_e_per_px + d.read_noise_e**2) / d.gain_e_per_adu**2 + 1.0 / 12.0))
    c = measure_centroids(mosaic.adu, mosaic.centre_u_px, mosaic.centre_v_px, rms=rms, background=bkg,
                          method="gaussian-fit", psf_sigma_px=field.sigma_px, gain_e_per_adu=d.gain_e_per_adu,
                          fit_sigma=False)
    ok = c.ok
    mu_fit = c.u_px - mosaic.centre_u_px + mosaic.frame_u0
    mv_fit = c.v_px - mosaic.centre_v_px + mosaic.frame_v0
    sol = attitude_from_pixels(fm, mu_fit[ok], mv_fit[ok], c.cov_px2[ok], stars.take(np.nonzero(ok)[0]))
    ids = np.array([f"HIP {h}" for h in stars.hip[ok]], dtype=object)
    rec = solution_record(sol, ids, scene)
    rec["truth"]["centroids"] = centroid_scores(mu_fit[ok], mv_fit[ok], c.sigma_u_px[ok], c.sigma_v_px[ok], u[ok], v[ok])
    return rec
