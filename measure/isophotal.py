"""Isophotal segmentation and barycentres, as SExtractor measures X_IMAGE, Y_IMAGE.

The detection image is the background-subtracted image convolved with a normalised kernel (the
``FILTER_NAME`` mask); an object is a connected (8-neighbour) region of pixels whose filtered
value is at least ``threshold_sigma`` times the background rms (SExtractor compares the filtered
image with the *unfiltered* rms), with at least ``min_area_px`` pixels. Its barycentre is the first
moment of the *filtered* values over the region: that is what SExtractor's X_IMAGE, Y_IMAGE hold
when FILTER = Y (checked on the SEP/NTT frame: median difference 4e-5 px with SExtractor's own
background maps, against 0.055 px with the unfiltered values). No deblending (DEBLEND_MINCONT = 1).
Flags follow SExtractor: 8 = the region touches the image border.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .background import background_maps

__all__ = ["IsophotalObjects", "isophotal_objects", "SEXTRACTOR_DEFAULT_CONV"]

#: SExtractor's default.conv: 3x3 "all-ground" mask, FWHM = 2 px
SEXTRACTOR_DEFAULT_CONV = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], float)


@dataclass(frozen=True)
class IsophotalObjects:
    u_px: np.ndarray
    v_px: np.ndarray
    area_px: np.ndarray
    flux: np.ndarray
    flags: np.ndarray
    labels: np.ndarray


def isophotal_objects(image, *, threshold_sigma: float = 1.5, min_area_px: int = 5,
                      kernel=SEXTRACTOR_DEFAULT_CONV, background=None, box_px: int = 64) -> IsophotalObjects:
    """Segment ``image`` and return each object's isophotal barycentre (OpenCV pixels)."""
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
    return IsophotalObjects(Su[ids] / S[ids], Sv[ids] / S[ids], area[ids], S[ids], flags, labels)
