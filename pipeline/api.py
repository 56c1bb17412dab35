"""The Python API: stellarframe's stages as functions at the package root (``stellarframe.load_scene``, ...).

(``render_frame`` and ``measure_frame``, not ``render`` and ``measure``: those names are the subpackages'.)
Each returns the stage's frozen record (docs/architecture.md "Records"); none reads the truth of a frame except
:func:`simulate`, :func:`run` and the campaigns, which render it and score against it. The names here are the
stable interface; the module paths behind them may move. docs/tutorial.py uses them end to end.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["load_scene", "render_frame", "measure_frame", "solve_frame", "simulate", "run", "campaign", "solve", "solve_many",
           "mission", "precision"]


def load_scene(path, overrides: list[str] | None = None, seed: int | None = None):
    """A scene from its TOML file, validated (a bad key or value raises ``StellarframeInputError`` naming it).

    Parameters
    ----------
    path : str or Path
        The scene file (``scenes/`` holds the bundled ones).
    overrides : list of str, optional
        ``"table.key=value"`` (TOML values), as the command line's ``--set``.
    seed : int, optional
        Replaces ``scene.seed``.

    Returns
    -------
    Scene
    """
    from stellarframe.scenes.loader import load_scene as _load

    return _load(path, overrides or [], seed)


def render_frame(scene, catalog=None, *, noise: bool = True):
    """Render a stellar scene in memory (analytic or Mitsuba, per ``render.renderer``).

    Returns
    -------
    StarRender
        ``adu`` (H, W) the image in ADU, ``expected_e`` the noise-free electrons, ``truth`` the rendered true
        positions (for scoring), ``forward`` the scene's forward model. A terrain scene is rendered to disk by
        tiles: :func:`stellarframe.pipeline.terrain.render_terrain` (``stellarframe render``).
    """
    from stellarframe.render.stars import render_star_field
    from stellarframe.scenes.catalog import load_hipparcos

    return render_star_field(scene, catalog or load_hipparcos(), noise=noise)


def _image(image, scene):
    from stellarframe.measure.image_io import MeasuredImage, check_image, read_image

    if isinstance(image, MeasuredImage):
        return image
    if isinstance(image, (str, Path)):
        return read_image(image)
    if scene is not None:
        from stellarframe.render.detector import saturation_adu

        d = scene.detector
        return MeasuredImage(check_image(np.asarray(image), "image"), d.gain_e_per_adu, saturation_adu(d), {})
    return MeasuredImage(check_image(np.asarray(image), "image"), None, None, {})


def measure_frame(image, scene=None, *, method: str | None = None, psf_sigma_px: float | None = None):
    """Detect and centroid the stars of an image as the scene's team would.

    Parameters
    ----------
    image : path, ndarray (H, W) or MeasuredImage
        ADU; a path is read as FITS, TIFF, PNG or JPEG.
    scene : Scene, optional
        The design PSF, detector and measure settings; without it, ``psf_sigma_px`` (default 1.0).
    method : {"gaussian-fit", "epsf-fit", "windowed", "moments"}, optional

    Returns
    -------
    (Detections, Centroids, psf)
        Centroids ``u_px``, ``v_px`` (OpenCV pixels) with ``cov_px2`` (N, 2, 2); ``psf`` the estimated width or
        effective PSF (or None).
    """
    from . import stellar

    return stellar.measure_frame(_image(image, scene), scene, method=method, psf_sigma_px=psf_sigma_px)


def solve_frame(image, scene, catalog=None):
    """Measure, identify and adjust one stellar image knowing what the team knows: the scene's a-priori attitude
    (``attitude.prior_sigma_deg``) and its calibrated camera; no truth.

    Returns
    -------
    StellarMeasurement
        ``solution`` (AttitudeSolution: attitude and covariance), ``record`` (solution.json), the centroids,
        the star table and the stars used.
    """
    from stellarframe.scenes.catalog import load_hipparcos

    from .stellar import measure_stellar, team_scene

    return measure_stellar(_image(image, scene), team_scene(scene), catalog or load_hipparcos(), settings=scene)


def simulate(scene, catalog=None):
    """Render, measure, identify and adjust one stellar frame in memory, scored against its truth.

    Returns
    -------
    StellarRun
        ``record["truth"]`` holds the attitude's errors and the centroids' normalised errors.
    """
    from .stellar import simulate_stellar

    return simulate_stellar(scene, catalog)


def run(scene, out):
    """``stellarframe run``: render, measure, adjust and report into the folder ``out`` (written atomically).

    Returns
    -------
    dict
        The solution record (solution.json).
    """
    from .outputs import OutputDir
    from .stellar import run_stellar

    with OutputDir(out) as stage:
        return run_stellar(scene, stage)


def campaign(scene, out, trials: int, *, sweeps: list[str] | None = None, mode: str = "frames",
             workers: int | None = None, scheduler: str | None = None, batch_size: int = 20) -> dict:
    """``stellarframe campaign``: a resumable Monte Carlo campaign on Dask into ``out``.

    Parameters
    ----------
    sweeps : list of str, optional
        ``"table.key=v1,v2,..."`` (TOML values): one point per combination.
    mode : {"frames", "windows"}

    Returns
    -------
    dict
        campaign.json: per point and angle the empirical / predicted sigma with its band and the bias z.
    """
    from .campaign import parse_sweeps, run_campaign

    return run_campaign(scene, Path(out), trials, parse_sweeps(sweeps or []), scheduler=scheduler,
                        batch_size=batch_size, mode=mode, workers=workers)


def solve(image, fov_deg: float, **kwargs) -> dict:
    """``stellarframe solve``: a real image with no scene (lost-in-space, then least squares).

    Parameters
    ----------
    image : path
    fov_deg : float
        The horizontal field of view (deg).
    **kwargs
        ``epoch_utc``, ``psf_sigma_px``, ``threshold_sigma``, ``mag_limit``, ``fit_k1``, ``db``.

    Returns
    -------
    dict
        The solution record (ra_deg, dec_deg, roll_deg, sigma_arcsec, covariance, plate_model, ...).
    """
    from .solve import solve_image

    return solve_image(image, fov_deg, **kwargs)[0]


def solve_many(images: list[str], fov_deg: float, *, epoch_utc: str = "2020-01-01T00:00:00",
               psf_sigma_px: float = 1.5, fit_k1: bool = True, workers: int = 2,
               scheduler: str | None = None) -> list[dict]:
    """Many images (paths, folders, glob patterns) solved on Dask: one row per image, in order (pipeline/
    batch_solve.py ``COLUMNS``; ``ok`` False and ``reason`` where an image did not solve)."""
    from .batch_solve import SolveOptions, expand_images, solve_batch

    return solve_batch(expand_images(list(images)), SolveOptions(fov_deg, epoch_utc, psf_sigma_px, fit_k1),
                       workers=workers, scheduler=scheduler)


def mission(scene, catalog=None):
    """One flight of the GOPSS system from pixels (``stellarframe mission``; docs/mission.md).

    Returns
    -------
    MissionRun
        ``landmarks`` (columns: ECEF places, sigmas and errors along / across / up), ``solution``, ``record``.
    """
    from .mission import fly

    return fly(scene, catalog=catalog)


def precision(xy_mm, f_mm: float, m0_um: float, ra_deg: float, dec_deg: float, swing_deg: float) -> dict:
    """Qian eq. (4): the predicted precision of the attitude from star film coordinates ``xy_mm`` (n, 2).

    Returns
    -------
    dict
        ``ra_arcsec`` (M_alpha0, not times cos delta0), ``dec_arcsec``, ``swing_arcsec``.
    """
    from stellarframe.adjust.precision import classical

    return classical(np.asarray(xy_mm, float), f_mm, m0_um * 1e-3, *np.radians([ra_deg, dec_deg, swing_deg])).arcsec()
