"""Scoring only: the parts of a flight's photogrammetric error that the simulation draws exactly as the adjustment
books them (docs/mission.md "The photogrammetric share without its drawn parts").

GOPSS's photogrammetric group (pipeline/single_model.py) holds the measured photo coordinates and the camera
constants' prior. Two of its errors are one draw a trial of a stated Gaussian, whatever the pixels do:

- ``reseau``: the register glass's calibration. A film-corrected photo coordinate carries its cell's crosses'
  calibration errors at its bilinear weights (adjust/shared_errors.py); the glass is calibrated once, so over a
  trial these are one draw of ``film.reseau_calibration_um`` per cross and axis. Their part of the landmarks' and
  the orientation's error is that draw through the adjustment's linear map (``shared_errors.source_part``).
- ``camera``: the camera constants' prior (x0, y0, f), one draw of the calibration's covariance, through
  ``N^-1 P`` (``P`` the prior's weight).

On the strip the two are ~85 % of the photogrammetric share's variance (the reseau ~80 %), so they set most of the
trial-to-trial noise of that share's ratio. A campaign takes them out (pipeline/mission_campaign.py
``_drawn_parts_summary``) and tests the rest, what the pixels measured (the crosses, the targets, the film
correction's remainder), against the rest of the booked variance.
"""

from __future__ import annotations

import re

import numpy as np

from stellarframe.adjust.frame_adjustment import FrameDesign, Observations, photo_gains
from stellarframe.adjust.gauss_helmert import Solution
from stellarframe.adjust.shared_errors import source_part

from .single_model import GroupShare
from .triangulate import landmark_axes

__all__ = ["drawn_parts", "RESEAU_SOURCE", "DRAWN_PARTS"]

#: the name pipeline/mission.py gives a cross's calibration as a shared source (its row and column)
RESEAU_SOURCE = re.compile(r"reseau r(\d+)c(\d+)$")
#: the parts :func:`drawn_parts` returns, in order
DRAWN_PARTS = ("reseau", "camera")


def _shares(design: FrameDesign, solution: Solution, dx: np.ndarray, cov: np.ndarray) -> tuple[GroupShare, GroupShare]:
    """A move of the solution (n,) and its covariance (n, n) (globals first, then each point's 3) as the error and
    sigma per point (along, across, up, m) and per frame (omega, phi, kappa, rad)."""
    n1 = solution.x_global.size
    an = design.layout()[2]
    npts = solution.points.shape[0]
    ax = landmark_axes(design, solution.points)
    blocks = np.array([cov[n1 + 3 * p:n1 + 3 * p + 3, n1 + 3 * p:n1 + 3 * p + 3] for p in range(npts)]).reshape(npts, 3, 3)
    acu = np.einsum("pij,pjk,plk->pil", ax, blocks, ax)
    return (GroupShare(np.einsum("pij,pj->pi", ax, dx[n1:].reshape(npts, 3)), dx[an].reshape(-1, 3)),
            GroupShare(np.sqrt(np.maximum(np.einsum("pii->pi", acu), 0.0)),
                       np.sqrt(np.maximum(np.diag(cov)[an], 0.0)).reshape(-1, 3)))


def drawn_parts(design: FrameDesign, obs: Observations, solution: Solution,
                calibration_error_mm: dict[tuple[int, int], np.ndarray]) -> dict[str, tuple[GroupShare, GroupShare]]:
    """The drawn parts of the flight's photogrammetric error (the module docstring) with their booked sigmas.

    Parameters
    ----------
    design : the flight's adjustment problem with its truth (``pp_mm``, ``f_mm`` the true camera constants).
    obs, solution : its observations and solution; ``obs.shared`` names the crosses' calibrations
        (``"reseau rRRcCC"``).
    calibration_error_mm : {(row, col): ndarray (2,)}
        Each cross's calibration error (calibrated minus as made, plate x and y, mm): the truth.

    Returns
    -------
    {part: (error, sigma)} for the parts of :data:`DRAWN_PARTS` the adjustment holds (``reseau`` only where the
    observations share the glass's calibration).
    """
    Ninv, _, T = photo_gains(design, obs, solution)
    out = {}
    picked = [] if obs.shared is None else [
        (s, m) for s, name in enumerate(obs.shared.names) if (m := RESEAU_SOURCE.match(name))]
    if picked and obs.shared is not None:
        draws = np.array([calibration_error_mm[(int(m.group(1)), int(m.group(2)))] for _, m in picked])
        out["reseau"] = _shares(design, solution, *source_part(Ninv, T, obs.shared, [s for s, _ in picked], draws))
    # the prior's draw moves the solution by N^-1 P e (adjust/gauss_helmert.py: a prior is an observation of its
    # parameters with weight P); its covariance is N^-1 P N^-1
    ii = design.layout()[0]
    G = Ninv[:, ii] @ np.linalg.inv(design.interior_covariance())
    e_int = np.asarray(obs.interior_prior, float) - np.array([design.pp_mm[0], design.pp_mm[1], design.f_mm])
    out["camera"] = _shares(design, solution, G @ e_int, G @ design.interior_covariance() @ G.T)
    return out
