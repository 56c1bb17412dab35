"""Scoring only: the reseau calibration's part of a flight's photogrammetric error (docs/mission.md "The
photogrammetric share without the reseau's calibration").

A film-corrected photo coordinate carries its cell's crosses' calibration errors at its bilinear weights
(adjust/shared_errors.py). The register glass is calibrated once, so over a trial these errors are one draw of
``film.reseau_calibration_um`` per cross and axis, exactly as the adjustment books them; their part of the
landmarks' and the orientation's error is that draw through the adjustment's linear map
(``shared_errors.source_part``). On the strip it is ~80 % of the photogrammetric share's variance, so it sets most
of the trial-to-trial noise of that share's ratio. A campaign takes it out (pipeline/mission_campaign.py
``_reseau_part_summary``) and tests the rest, what the pixels measured (the crosses, the targets, the film
correction's remainder) and the camera constants' prior, against the rest of the booked variance.
"""

from __future__ import annotations

import re

import numpy as np

from stellarframe.adjust.frame_adjustment import FrameDesign, Observations, photo_gains
from stellarframe.adjust.gauss_helmert import Solution
from stellarframe.adjust.shared_errors import source_part

from .single_model import GroupShare
from .triangulate import landmark_axes

__all__ = ["reseau_calibration_part", "RESEAU_SOURCE"]

#: the name pipeline/mission.py gives a cross's calibration as a shared source (its row and column)
RESEAU_SOURCE = re.compile(r"reseau r(\d+)c(\d+)$")


def reseau_calibration_part(design: FrameDesign, obs: Observations, solution: Solution,
                            calibration_error_mm: dict[tuple[int, int], np.ndarray]
                            ) -> tuple[GroupShare, GroupShare] | None:
    """The reseau calibration's part of the flight's error and its booked sigma, per point (along, across, up, m)
    and per frame (omega, phi, kappa, rad).

    Parameters
    ----------
    design, obs, solution : the flight's adjustment; ``obs.shared`` names the crosses' calibrations
        (``"reseau rRRcCC"``).
    calibration_error_mm : {(row, col): ndarray (2,)}
        Each cross's calibration error (calibrated minus as made, plate x and y, mm): the truth.

    Returns
    -------
    (error, sigma), or None when the observations share no reseau calibration.
    """
    if obs.shared is None:
        return None
    picked = [(s, m) for s, name in enumerate(obs.shared.names) if (m := RESEAU_SOURCE.match(name))]
    if not picked:
        return None
    draws = np.array([calibration_error_mm[(int(m.group(1)), int(m.group(2)))] for _, m in picked])
    Ninv, _, T = photo_gains(design, obs, solution)
    dx, cov = source_part(Ninv, T, obs.shared, [s for s, _ in picked], draws)
    n1 = solution.x_global.size
    an = design.layout()[2]
    npts = solution.points.shape[0]
    ax = landmark_axes(design, solution.points)
    pts = dx[n1:].reshape(npts, 3)
    blocks = np.array([cov[n1 + 3 * p:n1 + 3 * p + 3, n1 + 3 * p:n1 + 3 * p + 3] for p in range(npts)]).reshape(npts, 3, 3)
    acu = np.einsum("pij,pjk,plk->pil", ax, blocks, ax)
    error = GroupShare(np.einsum("pij,pj->pi", ax, pts), dx[an].reshape(-1, 3))
    sigma = GroupShare(np.sqrt(np.maximum(np.einsum("pii->pi", acu), 0.0)),
                       np.sqrt(np.maximum(np.diag(cov)[an], 0.0)).reshape(-1, 3))
    return error, sigma
