"""Pixel-integrated point-spread functions, vectorised over stars.

The Gaussian PSF integrated over a square pixel factorises into two 1-D integrals:
``P(i, j) = Ex(i) Ey(j)``, ``Ex(i) = [erf((i + 1/2 - u) / (sqrt2 s)) - erf((i - 1/2 - u) / (sqrt2 s))] / 2``
with the pixel ``i`` spanning [i - 1/2, i + 1/2] in OpenCV pixel coordinates.
"""

from __future__ import annotations

import numpy as np

from stellarframe.scenes.gaussian_psf import pixel_integrated_gaussian

__all__ = ["gaussian_pixel_weights", "splat_gaussian", "airy_px_per_x", "splat_airy"]


def gaussian_pixel_weights(centre_px, sigma_px, first_px, size: int) -> np.ndarray:
    """1-D pixel-integrated Gaussian weights.

    Parameters
    ----------
    centre_px : ndarray (N,)
        Star positions along the axis, OpenCV pixels.
    sigma_px : float or ndarray (N,)
    first_px : ndarray[int] (N,)
        Index of the first pixel of each stamp.
    size : int
        Stamp width.

    Returns
    -------
    ndarray (N, size)
        Fraction of the flux in each pixel along the axis.
    """
    edges_lo = first_px[:, None] + np.arange(size)[None, :] - 0.5
    s = np.broadcast_to(np.asarray(sigma_px, float), centre_px.shape)[:, None]
    return pixel_integrated_gaussian(centre_px[:, None], s, edges_lo)


def splat_gaussian(shape: tuple[int, int], u_px, v_px, flux, sigma_px: float, radius_sigma: float = 6.0,
                   out: np.ndarray | None = None) -> np.ndarray:
    """Add pixel-integrated Gaussian stars to an image (float64, same units as ``flux``).

    Parameters
    ----------
    shape : (H, W)
    u_px, v_px, flux : ndarray (N,)
    sigma_px : float
    radius_sigma : float
        Stamp half-width in sigmas (6 sigma leaves < 2e-9 of the flux outside).
    out : ndarray (H, W), optional
        Image to add into.
    """
    H, W = shape
    img = np.zeros(shape, np.float64) if out is None else out
    u = np.asarray(u_px, float)
    v = np.asarray(v_px, float)
    f = np.asarray(flux, float)
    if u.size == 0:
        return img
    r = int(np.ceil(radius_sigma * sigma_px))
    size = 2 * r + 1
    u0 = np.rint(u).astype(np.int64) - r
    v0 = np.rint(v).astype(np.int64) - r
    wx = gaussian_pixel_weights(u, sigma_px, u0, size)
    wy = gaussian_pixel_weights(v, sigma_px, v0, size)
    stamps = f[:, None, None] * wy[:, :, None] * wx[:, None, :]
    cols = u0[:, None, None] + np.arange(size)[None, None, :]
    rows = v0[:, None, None] + np.arange(size)[None, :, None]
    cols, rows = np.broadcast_to(cols, stamps.shape), np.broadcast_to(rows, stamps.shape)
    ok = (cols >= 0) & (cols < W) & (rows >= 0) & (rows < H)
    flat = rows[ok] * W + cols[ok]
    img += np.bincount(flat, weights=stamps[ok], minlength=H * W).reshape(H, W)
    return img


def airy_px_per_x(aperture_mm: float, focal_length_mm: float, wavelength_nm: float, pitch_mm: float) -> float:
    """Film pixels per unit of the Airy argument x = pi D r / (lambda f)."""
    return wavelength_nm * 1e-6 * focal_length_mm / (np.pi * aperture_mm) / pitch_mm


def splat_airy(shape, u_px, v_px, flux, px_per_x: float, x_max: float, out=None, sub: int = 8) -> np.ndarray:
    """Add pixel-integrated Airy stars (``(2 J1(x)/x)^2``, truncated at ``x_max`` and renormalised).

    Each pixel is integrated on a ``sub`` x ``sub`` grid of sub-pixels (midpoint rule).
    """
    from scipy.special import j1

    H, W = shape
    img = np.zeros(shape, np.float64) if out is None else out
    u = np.asarray(u_px, float); v = np.asarray(v_px, float); f = np.asarray(flux, float)
    if u.size == 0:
        return img
    r = int(np.ceil(x_max * px_per_x)) + 1
    size = 2 * r + 1
    u0 = np.rint(u).astype(np.int64) - r
    v0 = np.rint(v).astype(np.int64) - r
    t = (np.arange(sub) + 0.5) / sub - 0.5
    offs = (np.arange(size)[:, None] + t[None, :]).ravel()  # sub-pixel centres along an axis
    stamps = np.empty((u.size, size, size))
    for k in range(u.size):  # one stamp at a time keeps memory at size^2 sub^2 floats
        dx = (u0[k] + offs - u[k]) / px_per_x
        dy = (v0[k] + offs - v[k]) / px_per_x
        x = np.hypot(dx[None, :], dy[:, None])
        with np.errstate(invalid="ignore", divide="ignore"):
            I = np.where(x > 0, (2 * j1(x) / x) ** 2, 1.0)
        I[x > x_max] = 0.0
        pix = I.reshape(size, sub, size, sub).sum(axis=(1, 3))
        stamps[k] = f[k] * pix / pix.sum()
    cols = np.broadcast_to(u0[:, None, None] + np.arange(size)[None, None, :], stamps.shape)
    rows = np.broadcast_to(v0[:, None, None] + np.arange(size)[None, :, None], stamps.shape)
    ok = (cols >= 0) & (cols < W) & (rows >= 0) & (rows < H)
    img += np.bincount(rows[ok] * W + cols[ok], weights=stamps[ok], minlength=H * W).reshape(H, W)
    return img
