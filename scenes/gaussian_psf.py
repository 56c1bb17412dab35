"""The pixel-integrated Gaussian PSF, written once.

A Gaussian star of centre ``c`` and width ``s`` (px) puts the fraction

    E(i) = [erf((e_i + 1 - c) / (sqrt2 s)) - erf((e_i - c) / (sqrt2 s))] / 2

of its flux into the pixel whose lower edge is ``e_i`` (pixel centres at integers, so e_i = i - 1/2,
docs/conventions.md "Frames, units, pixels"); a 2-D star is the product of the two axes. The analytic
renderer's truth (render/psf.py) and the Cramer-Rao bound (measure/crlb.py) evaluate this one function. The
compiled Gaussian centroid fit (measure/gauss_fit_kernel.py) evaluates the same formula per pixel in machine
code, with C's erf for SciPy's: the two agree to rounding (tests/measure/test_gauss_fit_kernel.py fits the same
windows with both).
"""

from __future__ import annotations

import numpy as np
from scipy.special import erf

__all__ = ["pixel_integrated_gaussian"]

_SQRT2 = float(np.sqrt(2.0))
_INV_SQRT2PI = float(1.0 / np.sqrt(2.0 * np.pi))


def pixel_integrated_gaussian(centre_px, sigma_px, edges_lo_px, *, derivatives: bool = False,
                              adjacent: bool = False):
    """Fractions of a 1-D Gaussian's flux in pixels, and optionally their derivatives.

    Parameters
    ----------
    centre_px, sigma_px : ndarray, broadcastable against ``edges_lo_px`` (e.g. (N, 1))
        Centre and width of the Gaussian, pixels.
    edges_lo_px : ndarray, e.g. (N, S)
        Lower edge of each pixel, pixels (pixel i spans [e, e + 1]).
    derivatives : bool
        Also return dE/dcentre and dE/dsigma.
    adjacent : bool
        The pixels along the last axis are adjacent, ``edges_lo_px[..., i + 1] == edges_lo_px[..., i] + 1`` exactly
        (half-integer edges are): each edge's erf and exp is then evaluated once, not once for each of its two
        pixels. The arguments are the same numbers, so the result is the same to the bit, in half the time.

    Returns
    -------
    E : ndarray, the broadcast shape
        Fraction of the flux in each pixel.
    dE_dc, dE_ds : ndarray, the same shape (only with ``derivatives``)
        Per pixel of centre and of width.
    """
    c = np.asarray(centre_px, float)
    s = np.asarray(sigma_px, float)
    e0 = np.asarray(edges_lo_px, float)
    s2 = _SQRT2 * s
    if adjacent:
        e = np.concatenate([e0, e0[..., -1:] + 1.0], axis=-1)  # every edge: the pixels' lower ones and the last upper
        erf_e = erf((e - c) / s2)
        E = 0.5 * erf_e[..., 1:] - 0.5 * erf_e[..., :-1]
        if not derivatives:
            return E
        t = (e - c) / s
        pe = _INV_SQRT2PI * np.exp(-0.5 * t * t)
        t0, t1, p0, p1 = t[..., :-1], t[..., 1:], pe[..., :-1], pe[..., 1:]
        return E, -(p1 - p0) / s, -(t1 * p1 - t0 * p0) / s
    E = 0.5 * erf((e0 + 1.0 - c) / s2) - 0.5 * erf((e0 - c) / s2)
    if not derivatives:
        return E
    t0 = (e0 - c) / s
    t1 = (e0 + 1.0 - c) / s
    p0 = _INV_SQRT2PI * np.exp(-0.5 * t0 * t0)
    p1 = _INV_SQRT2PI * np.exp(-0.5 * t1 * t1)
    return E, -(p1 - p0) / s, -(t1 * p1 - t0 * p0) / s
