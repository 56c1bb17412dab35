"""Isophotal segmentation and barycentres, as SExtractor measures X_IMAGE, Y_IMAGE.

The detection image is the background-subtracted image convolved with a normalised kernel (the
``FILTER_NAME`` mask); an object is a connected (8-neighbour) region of pixels whose filtered
value is at least ``threshold_sigma`` times the background rms (SExtractor compares the filtered
image with the *unfiltered* rms), with at least ``min_area_px`` pixels. Its barycentre is the first
moment of the *filtered* values over the region: that is what SExtractor's X_IMAGE, Y_IMAGE hold
when FILTER = Y (checked on the SEP/NTT frame: median difference 4e-5 px with SExtractor's own
background maps, against 0.055 px with the unfiltered values). No deblending (DEBLEND_MINCONT = 1).
Flags follow SExtractor: 8 = the region touches the image border.

The second moments X2_IMAGE, Y2_IMAGE, XY_IMAGE are the filtered values' too (they reproduce the
SEP/NTT catalogue's to 1e-7 relative); the shape (A, B, THETA and the ellipse CXX, CYY, CXY) follows
SExtractor's definitions, with its 1/12 px^2 added to both variances of a profile too thin to have a
defined ellipse (x2 y2 - xy^2 < 0.00694 px^4). ERRX2_IMAGE is ``sum(var_i (x_i - x)^2) / flux^2`` over
the region with ``var_i`` the background variance plus the unfiltered signal over the gain.

Written here rather than taken from SEP because SEP is not one of the project's packages and the
segmentation must share the pipeline's own background maps (measure/background.py). The labelling is
OpenCV's connected components; the barycentres are skimage.measure.regionprops' weighted centroids of
the filtered image (tests/measure/test_library_agreement.py), computed here as one pass of bincounts over
all the labels with the second moments and errors beside them.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .background import background_maps

__all__ = ["IsophotalObjects", "isophotal_objects", "ellipse_from_moments", "SEXTRACTOR_DEFAULT_CONV"]

#: SExtractor's default.conv: 3x3 "all-ground" mask, FWHM = 2 px
SEXTRACTOR_DEFAULT_CONV = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], float)


#: SExtractor's floor on the moment determinant (px^4) below which 1/12 px^2 is added to the variances
SINGULAR_DET_PX4 = 0.00694
PIXEL_VARIANCE_PX2 = 1.0 / 12.0


@dataclass(frozen=True)
class IsophotalObjects:
    """Isophotal objects (arrays of length N; OpenCV pixels, 0-based).

    ``u_px, v_px``: barycentre (X_IMAGE - 1, Y_IMAGE - 1); ``x2_px2, y2_px2, xy_px2``: second moments;
    ``a_px, b_px, theta_rad``: the 1-sigma ellipse; ``cxx, cyy, cxy`` (px^-2): its quadratic form
    ``cxx x^2 + cyy y^2 + cxy x y = 1``; ``err_cov_px2`` (N, 2, 2): the barycentre's covariance
    (ERRX2, ERRY2, ERRXY); ``area_px``: pixels in the region; ``flux``: its filtered sum (ADU);
    ``flags``: 8 where the region touches the border; ``labels`` (H, W): the segmentation map (0 = sky,
    object k has label ``ids[k]``).
    """

    u_px: np.ndarray
    v_px: np.ndarray
    x2_px2: np.ndarray
    y2_px2: np.ndarray
    xy_px2: np.ndarray
    a_px: np.ndarray
    b_px: np.ndarray
    theta_rad: np.ndarray
    cxx: np.ndarray
    cyy: np.ndarray
    cxy: np.ndarray
    err_cov_px2: np.ndarray
    area_px: np.ndarray
    flux: np.ndarray
    flags: np.ndarray
    labels: np.ndarray
    ids: np.ndarray


def isophotal_objects(image, *, threshold_sigma: float = 1.5, min_area_px: int = 5,
                      kernel=SEXTRACTOR_DEFAULT_CONV, background=None, box_px: int = 64,
                      gain_e_per_adu: float | None = None) -> IsophotalObjects:
    """Segment ``image`` (H, W; ADU) and return each object's isophotal barycentre, moments and shape.

    Parameters
    ----------
    threshold_sigma : float
        DETECT_THRESH: the isophote in units of the background rms (per pixel, on the filtered image).
    min_area_px : int
        DETECT_MINAREA.
    kernel : (k, k) array
        The detection filter (FILTER_NAME), normalised here.
    background : (bkg, rms), optional
        (H, W) maps in ADU; default measure/background.py's SExtractor-style mesh (``box_px``).
    gain_e_per_adu : float, optional
        For the signal's Poisson term in the barycentre's covariance (none when absent, as SExtractor's
        GAIN = 0).
    """
    img = np.asarray(image, np.float64)
    H, W = img.shape
    bkg, rms = background if background is not None else background_maps(img, box_px, truncation_correction=False)
    sub = img - bkg
    k = np.asarray(kernel, float)
    k = k / k.sum()
    filt = cv2.filter2D(sub, cv2.CV_64F, k, borderType=cv2.BORDER_CONSTANT)
    mask = (filt >= threshold_sigma * rms).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    lab = labels.ravel()
    keep = lab > 0
    idx = lab[keep]
    vals = filt.ravel()[keep]
    vv, uu = np.divmod(np.nonzero(keep)[0], W)
    S = np.bincount(idx, weights=vals, minlength=n)
    Su = np.bincount(idx, weights=vals * uu, minlength=n)
    Sv = np.bincount(idx, weights=vals * vv, minlength=n)
    area = stats[:, cv2.CC_STAT_AREA]
    ids = np.nonzero((np.arange(n) > 0) & (area >= min_area_px) & (S > 0))[0]
    x0, y0 = stats[ids, cv2.CC_STAT_LEFT], stats[ids, cv2.CC_STAT_TOP]
    x1 = x0 + stats[ids, cv2.CC_STAT_WIDTH] - 1
    y1 = y0 + stats[ids, cv2.CC_STAT_HEIGHT] - 1
    flags = np.where((x0 == 0) | (y0 == 0) | (x1 == W - 1) | (y1 == H - 1), 8, 0)
    Sg = np.where(S > 0, S, np.nan)
    mu, mv = Su / Sg, Sv / Sg
    # moments about the barycentre (centred first: the raw sums lose digits at large pixel indices)
    du, dv = uu - mu[idx], vv - mv[idx]
    x2 = np.bincount(idx, weights=vals * du * du, minlength=n) / Sg
    y2 = np.bincount(idx, weights=vals * dv * dv, minlength=n) / Sg
    xy = np.bincount(idx, weights=vals * du * dv, minlength=n) / Sg
    var = rms.ravel()[keep] ** 2 + (np.maximum(sub.ravel()[keep], 0.0) / gain_e_per_adu if gain_e_per_adu else 0.0)
    err = np.zeros((n, 2, 2))
    err[:, 0, 0] = np.bincount(idx, weights=var * du * du, minlength=n) / Sg**2
    err[:, 1, 1] = np.bincount(idx, weights=var * dv * dv, minlength=n) / Sg**2
    err[:, 0, 1] = err[:, 1, 0] = np.bincount(idx, weights=var * du * dv, minlength=n) / Sg**2
    x2, y2, xy, mu, mv, err = x2[ids], y2[ids], xy[ids], mu[ids], mv[ids], err[ids]
    a, b, theta, cxx, cyy, cxy = ellipse_from_moments(x2, y2, xy)
    return IsophotalObjects(mu, mv, x2, y2, xy, a, b, theta, cxx, cyy, cxy, err, area[ids], S[ids], flags,
                            labels, ids)


def ellipse_from_moments(x2, y2, xy):
    """SExtractor's ellipse from second moments (px^2): ``(a, b, theta, cxx, cyy, cxy)``.

    ``a, b`` (px) the semi-axes, ``theta`` (rad) the major axis from +u towards +v, ``cxx, cyy, cxy``
    (px^-2) the form equal to 1 on the ellipse. A determinant below :data:`SINGULAR_DET_PX4` gets
    1/12 px^2 on both variances first, as SExtractor does for a one-pixel-wide profile."""
    x2, y2, xy = (np.asarray(q, float).copy() for q in (x2, y2, xy))
    thin = x2 * y2 - xy * xy < SINGULAR_DET_PX4
    x2[thin] += PIXEL_VARIANCE_PX2
    y2[thin] += PIXEL_VARIANCE_PX2
    det = x2 * y2 - xy * xy
    half_diff = 0.5 * (x2 - y2)
    root = np.sqrt(half_diff**2 + xy * xy)
    mean = 0.5 * (x2 + y2)
    theta = np.where(np.abs(half_diff) > 0, 0.5 * np.arctan2(2 * xy, x2 - y2), np.pi / 4)
    return (np.sqrt(mean + root), np.sqrt(np.maximum(mean - root, 0.0)), theta, y2 / det, x2 / det,
            -2 * xy / det)
