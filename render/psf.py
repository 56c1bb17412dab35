"""Point-spread functions integrated over the pixels, vectorised over stars: the exact Gaussian and
the tables of :mod:`stellarframe.scenes.psf_profile` (diffraction, defocus, jitter, intra-pixel response).

The Gaussian PSF integrated over a square pixel factorises into two 1-D integrals:
``P(i, j) = Ex(i) Ey(j)``, ``Ex(i) = [erf((i + 1/2 - u) / (sqrt2 s)) - erf((i - 1/2 - u) / (sqrt2 s))] / 2``
with the pixel ``i`` spanning [i - 1/2, i + 1/2] in OpenCV pixel coordinates.
"""

from __future__ import annotations

import numpy as np

from stellarframe.scenes.gaussian_psf import pixel_integrated_gaussian
from stellarframe.scenes.psf_profile import table_stamps

__all__ = ["gaussian_pixel_weights", "splat_gaussian", "splat_table", "add_to_pixels", "TABLE_BATCH"]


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
    """Add pixel-integrated Gaussian stars to an image (same units as ``flux``; float64 unless ``out`` is given).

    Parameters
    ----------
    shape : (H, W)
    u_px, v_px, flux : ndarray (N,)
    sigma_px : float
    radius_sigma : float
        Stamp half-width in sigmas (6 sigma leaves < 2e-9 of the flux outside).
    out : ndarray (H, W), float32 or float64, optional
        Image to add into (each pixel's stamps are summed in float64 and added once).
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
    add_to_pixels(img, rows[ok] * W + cols[ok], stamps[ok])
    return img


def _add_stamps(img, stamps, u0, v0):
    H, W = img.shape
    size = stamps.shape[1]
    cols = np.broadcast_to(u0[:, None, None] + np.arange(size)[None, None, :], stamps.shape)
    rows = np.broadcast_to(v0[:, None, None] + np.arange(size)[None, :, None], stamps.shape)
    ok = (cols >= 0) & (cols < W) & (rows >= 0) & (rows < H)
    add_to_pixels(img, rows[ok] * W + cols[ok], stamps[ok])


def add_to_pixels(img: np.ndarray, flat_px: np.ndarray, values: np.ndarray) -> None:
    """``img`` (H, W) += ``values`` (K,) at the row-major pixel indices ``flat_px`` (K,), repeated indices summed.

    The sums are ``np.bincount``'s over the touched pixels only (``np.unique``'s inverse, in the input's order, so
    each pixel's sum is bitwise a frame-sized bincount's): a frame-sized bincount would be a float64 temporary of
    the whole frame (134 MB at 4096^2, the peak of a campaign trial's render) for every batch of stamps."""
    if flat_px.size == 0:
        return
    pix, inv = np.unique(flat_px, return_inverse=True)
    sums = np.bincount(inv, weights=values, minlength=pix.size)
    rows, cols = np.divmod(pix, img.shape[1])
    img[rows, cols] += sums


#: stars per batch of table stamps (keeps the N x S x n cell-fraction arrays to tens of MB)
TABLE_BATCH = 64


def splat_table(shape: tuple[int, int], u_px, v_px, flux, psf, zone, out: np.ndarray | None = None) -> np.ndarray:
    """Add stars drawn from a :class:`~stellarframe.scenes.psf_profile.PsfModel` to an image.

    Parameters
    ----------
    shape : (H, W)
    u_px, v_px, flux : ndarray (N,)
    psf : PsfModel
    zone : ndarray[int] (N,)
        Each star's field ring (:meth:`~stellarframe.scenes.psf_profile.PsfModel.zone`).
    out : ndarray (H, W), optional
    """
    img = np.zeros(shape, np.float64) if out is None else out
    u = np.asarray(u_px, float); v = np.asarray(v_px, float); f = np.asarray(flux, float)
    zone = np.asarray(zone, np.int64)
    for z, table in enumerate(psf.tables):
        idx = np.nonzero(zone == z)[0]
        for s in range(0, idx.size, TABLE_BATCH):
            k = idx[s:s + TABLE_BATCH]
            stamps, u0, v0 = table_stamps(table, u[k], v[k], psf.fill_factor)
            _add_stamps(img, stamps * f[k][:, None, None], u0, v0)
    return img
