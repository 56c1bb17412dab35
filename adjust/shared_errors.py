"""Errors that several photo observations share, and what they add to an adjustment's covariance
(docs/mission.md "Errors the observations share").

A film-corrected photo coordinate is interpolated in its reseau cell from the cell's crosses (GOPSS 3.2.1.3):
its error holds ``sum_m w_m (c_m - r_m)``, the crosses' calibration errors ``c_m`` (one reseau plate, the same in
every exposure) and their measurement errors ``r_m`` (one scan of one exposure), with the point's bilinear
weights ``w_m``. Two points of one cell corner share ``r_m``; two points near one corner in any two exposures
share ``c_m``. A block-diagonal adjustment (one covariance per observation, adjust/gauss_helmert.py) books each
point's own part ``sum_m w_m^2 sigma_m^2`` and leaves out the cross terms. Over a strip those add up: the
reseau's calibration error is one pattern in every frame, which the common rotation of the strip reads as a
signal (9 frames of 60 % overlap: 1.2-1.5x the booked sigma of phi from the photo coordinates alone).

The estimate stays the block-diagonal one; its covariance becomes the sandwich of the shared errors: the
solution moves by ``dx = -N^-1 sum_k T_k dl_k`` for an error ``dl_k`` of observation k (``T_k = B_k' W_k``,
adjust/gauss_helmert.py ``group_covariances``), so errors ``dl_k = sum_s w_ks e_s`` with independent sources
``e_s ~ N(0, sigma_s^2 I_2)`` give ``N^-1 (sum_s sigma_s^2 M_s M_s' ) N^-1`` with ``M_s = sum_k w_ks T_k``, of
which ``N^-1 (sum_k sum_s sigma_s^2 w_ks^2 T_k T_k') N^-1`` is already in ``N^-1``. The difference is added.
Written here because no least-squares library takes a covariance that couples the eliminated points' blocks.

The same map gives one set of sources' part of an error (:func:`source_part`): the solution's move
``-N^-1 sum_s M_s e_s`` for those sources' draws ``e_s`` and its booked covariance
``N^-1 (sum_s sigma_s^2 M_s M_s') N^-1``. A campaign's scoring uses it for the reseau's calibration, a part drawn
exactly as booked (docs/mission.md "The photogrammetric share without the reseau's
calibration").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SharedErrors", "shared_covariance", "source_part"]


@dataclass(frozen=True)
class SharedErrors:
    """Error sources that photo observations share.

    Attributes
    ----------
    names : tuple of str (n_sources,)
        What each source is (e.g. ``"reseau r03c41"``, ``"cross r03c41 frame 2"``).
    sigma_mm : ndarray (n_sources,)
        Each source's standard deviation per plate axis (mm), independent between axes and sources.
    loadings : tuple (n_obs,) of tuples of (source index, weight)
        Per photo observation, the sources in its error and their weights: the observation's error is
        ``sum weight * e_source`` in both axes.
    """

    names: tuple
    sigma_mm: np.ndarray
    loadings: tuple


def shared_covariance(Ninv: np.ndarray, T: np.ndarray, shared: SharedErrors) -> np.ndarray:
    """The covariance (n, n) the shared errors add to ``Ninv`` beyond each observation's own share (the module
    docstring).

    Parameters
    ----------
    Ninv : ndarray (n, n)
        The adjustment's full inverse normal matrix, a-priori units (globals first, then the points').
    T : ndarray (n_obs, n, 2)
        Per photo observation, ``B' W``: how its misclosure enters the normal equations' right-hand side.
    shared : SharedErrors
        ``len(shared.loadings) == n_obs``.
    """
    n_src = len(shared.names)
    n = Ninv.shape[0]
    M = np.zeros((n_src, n, 2))
    own = np.zeros((n, n))
    s2 = np.asarray(shared.sigma_mm, float) ** 2
    for k, load in enumerate(shared.loadings):
        for s, w in load:
            M[s] += w * T[k]
            own += (s2[s] * w * w) * (T[k] @ T[k].T)
    every = np.einsum("s,sia,sja->ij", s2, M, M)
    return Ninv @ (every - own) @ Ninv


def source_part(Ninv: np.ndarray, T: np.ndarray, shared: SharedErrors, sources, draws_mm: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """What some of the shared sources' draws do to the solution, linearised (the module docstring), and the
    covariance the adjustment books for that part.

    Parameters
    ----------
    Ninv, T, shared : as :func:`shared_covariance`.
    sources : sequence of int (m,)
        The sources (indices into ``shared.names``) whose part is wanted.
    draws_mm : ndarray (m, 2)
        Their errors per plate axis (mm).

    Returns
    -------
    dx : ndarray (n,)
        The solution's move ``-N^-1 sum_s M_s e_s`` (a-priori units, globals first, then each point's 3).
    cov : ndarray (n, n)
        Its booked covariance ``N^-1 (sum_s sigma_s^2 M_s M_s') N^-1`` (the axes independent).
    """
    idx = {int(s): i for i, s in enumerate(sources)}
    e = np.asarray(draws_mm, float).reshape(len(idx), 2)
    n = Ninv.shape[0]
    M = np.zeros((len(idx), n, 2))
    for k, load in enumerate(shared.loadings):
        for s, w in load:
            i = idx.get(int(s))
            if i is not None:
                M[i] += w * T[k]
    sig = np.asarray(shared.sigma_mm, float)[list(idx)]
    dx = -Ninv @ np.einsum("ina,ia->n", M, e)
    G = np.einsum("ij,mja->mia", Ninv, M)  # (m, n, 2): each source's gain per axis
    cov = np.einsum("m,mia,mja->ij", sig**2, G, G)
    return dx, cov
