"""Windowed campaign trials: a star tracker's windowed read-out (render/windows.py), measured with the
Gaussian fit and adjusted (tracking mode: the identification is the window's, as a tracker's windows
follow identified stars). A trial costs milliseconds instead of seconds; detection and identification
are what it does not exercise (the full-frame mode does).

What the measurement knows comes from the windows themselves (docs/architecture.md "Knowledge
boundary"): each window's background starts at the median of its border pixels, its noise is the
detector's calibrated noise model (bias, gain, read noise) at the sky level that the free-width fits
measure under the stars, the PSF width the median free-fit width of the bright stars
(measure/psf_estimate.py), held for every star.
"""

from __future__ import annotations

import numpy as np

from stellarframe.adjust.interior_calibration import attitude_with_calibration, calibrated_scene
from stellarframe.measure.centroid import extract_windows, measure_centroids
from stellarframe.measure.psf_estimate import estimate_psf_width
from stellarframe.render.windows import render_window_mosaic, window_field
from stellarframe.scenes.catalog import Catalog
from stellarframe.scenes.errors import SceneError, StellarframeInputError
from stellarframe.scenes.forward import ForwardModel
from stellarframe.scenes.model import Scene
from stellarframe.scenes.streams import stream

from .stellar import centroid_scores, prior_attitude_scene, solution_record

__all__ = ["simulate_windows", "window_background", "calibrated_rms_adu", "check_windowed"]


def window_background(adu: np.ndarray, centre_u, centre_v, half: int, detector) -> tuple[np.ndarray, np.ndarray]:
    """Background and noise maps (H, W) of a window mosaic: each window's background is the median of its
    border pixels; the noise is the detector's calibrated noise model at the windows' median level (bias, gain
    and read noise are the detector's calibration, as a team has them from dark and flat frames):
    ``rms^2 = (sky_e + read_noise^2) / gain^2 + 1/12`` ADU^2, sky_e = (level - bias) gain. (The borders'
    own scatter, tried instead, is either widened by the stars' wings or, from fewer pixels, noisy enough
    per trial to broaden the global chi-square test.)"""
    win = extract_windows(adu, centre_u, centre_v, half)
    border = np.concatenate([win[:, 0, :], win[:, -1, :], win[:, 1:-1, 0], win[:, 1:-1, -1]], axis=1)
    level = np.median(border, axis=1)
    bkg = np.full(adu.shape, float(np.median(level)))
    size = 2 * half + 1
    for u, v, b in zip(np.asarray(centre_u, int), np.asarray(centre_v, int), level):
        bkg[v - half:v - half + size, u - half:u - half + size] = b
    # the noise at the median window's level: a bright star's wings raise its own border's median
    return bkg, np.full(adu.shape, calibrated_rms_adu(float(np.median(level)), detector))


def calibrated_rms_adu(level_adu: float, detector) -> float:
    """The detector's calibrated noise (ADU) over a sky at ``level_adu`` (ADU, bias included):
    ``rms^2 = (sky_e + read_noise^2) / gain^2 + 1/12``, sky_e = (level - bias) gain."""
    d = detector
    sky_e = max(level_adu - d.bias_adu, 0.0) * d.gain_e_per_adu
    return float(np.sqrt((sky_e + d.read_noise_e**2) / d.gain_e_per_adu**2 + 1.0 / 12.0))


def check_windowed(scene: Scene) -> None:
    """Refuse (SceneError, exit 2) a scene that windowed trials cannot simulate as the full frame would."""
    if scene.optics.psf != "gaussian" or scene.render.renderer != "analytic":
        raise SceneError('windowed campaigns use the analytic renderer with a Gaussian PSF',
                         file=scene.source, table="render", key="renderer")
    if any(scene.attitude.pointing_sigma_deg):
        raise SceneError("windowed campaigns lay their windows out once for the scene's attitude: set "
                         "attitude.pointing_sigma_deg = [0, 0, 0] or use --mode frames", file=scene.source,
                         table="attitude", key="pointing_sigma_deg")


def simulate_windows(scene: Scene, catalog: Catalog, memo: dict | None = None) -> dict:
    """One trial in windowed mode; returns the solution record (with truth and errors).

    ``memo``: a dict the caller keeps across trials of one scene (the window field is computed once).
    """
    import dataclasses

    from stellarframe.scenes.loader import scene_hash

    check_windowed(scene)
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
        srng = stream(scene.scene.seed, "true_sky")
        u, v, _ = fm.project(fm.apparent(stars.perturbed(srng)))
    mosaic = render_window_mosaic(scene, field, u, v)
    bkg, rms = window_background(mosaic.adu, mosaic.centre_u_px, mosaic.centre_v_px, field.half_px, scene.detector)
    cu, cv = mosaic.centre_u_px, mosaic.centre_v_px
    free = measure_centroids(mosaic.adu, cu, cv, rms=rms, background=bkg, method="gaussian-fit",
                             psf_sigma_px=field.sigma_px, gain_e_per_adu=d.gain_e_per_adu, fit_sigma=True)
    psf = estimate_psf_width(free, np.zeros(n, np.int32), field.sigma_px)
    # the noise model at the sky the free fits measured: their background parameter is the level under the
    # stars' modelled wings, where the borders' median (of integer ADU, raised by the wings) sat 1 ADU high
    # on the default scene, which overstated every faint star's sigma by 1 % (normalised std 0.987)
    if free.ok.any():
        rms = np.full(rms.shape, calibrated_rms_adu(float(np.median(free.background[free.ok])), d))
    noise_rms_adu = float(rms.flat[0])
    c = measure_centroids(mosaic.adu, cu, cv, rms=rms, background=bkg, method="gaussian-fit",
                          psf_sigma_px=psf.sigma_px, gain_e_per_adu=d.gain_e_per_adu, fit_sigma=False)
    ok = c.ok
    mu_fit = c.u_px - mosaic.centre_u_px + mosaic.frame_u0
    mv_fit = c.v_px - mosaic.centre_v_px + mosaic.frame_v0
    # the team's calibrated camera (per trial draw), the iteration started from the a-priori attitude; the
    # windows stand where the catalogue predicts the stars, as a tracker's do
    sol = attitude_with_calibration(calibrated_scene(scene), mu_fit[ok], mv_fit[ok], c.cov_px2[ok],
                                    stars.take(np.nonzero(ok)[0]),
                                    R0=ForwardModel(prior_attitude_scene(scene)).R_cam_from_icrs)
    ids = np.array([f"HIP {h}" for h in stars.hip[ok]], dtype=object)
    rec = solution_record(sol, ids, scene)
    rec["psf"] = psf.record()
    rec["noise_rms_adu"] = noise_rms_adu  # the sky noise the fits weighted by (one level for the mosaic)
    rec["truth"]["centroids"] = centroid_scores(mu_fit[ok], mv_fit[ok], c.sigma_u_px[ok], c.sigma_v_px[ok], u[ok], v[ok])
    return rec
