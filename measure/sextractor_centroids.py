"""The pipeline's detections and centroids as SExtractor measures them: X_IMAGE or XWIN_IMAGE.

``measure --centroid isophotal`` and ``--centroid xwin`` extract the frame as SExtractor does with its
default configuration (the background mesh of measure/background.py without the clipping correction,
the 3 x 3 default.conv filter, an isophote at DETECT_THRESH = 1.5 rms per pixel, DETECT_MINAREA = 5,
no deblending) and report either the isophotal barycentre with ERRX2_IMAGE (measure/isophotal.py) or the
windowed position with ERRX2WIN_IMAGE (measure/winpos.py). The flux is FLUX_AUTO with FLUXERR_AUTO,
``sigma_psf_px`` the window's width ``2 r_h / 2.35``. Flags in the pipeline's bits: the region touches the
border (edge), a pixel of it at or above the saturation level (saturated); an object whose window held
no flux is not ``ok``. Pixels: OpenCV's (0-based; SExtractor's minus 1).
"""

from __future__ import annotations

import numpy as np

from .background import background_maps
from .centroid import Centroids
from .detect import FLAG_EDGE, FLAG_SATURATED, Detections
from .image_io import MeasuredImage
from .isophotal import isophotal_objects
from .winpos import HL_TO_SIGMA, xwin_positions

__all__ = ["SEXTRACTOR_METHODS", "DETECT_THRESH_SIGMA", "DETECT_MINAREA_PX", "sextractor_centroids"]

#: the centroid methods this module answers
SEXTRACTOR_METHODS = ("isophotal", "xwin")
#: SExtractor's default isophote (rms per pixel) and minimum area
DETECT_THRESH_SIGMA = 1.5
DETECT_MINAREA_PX = 5
#: isophotal.py's border flag (SExtractor's FLAGS bit 8)
_SEX_FLAG_BORDER = 8


def sextractor_centroids(image: MeasuredImage, method: str, *, threshold_sigma: float = DETECT_THRESH_SIGMA,
                         min_area_px: int = DETECT_MINAREA_PX) -> tuple[Detections, Centroids]:
    """Detect and centroid ``image`` as SExtractor does (module docstring): ``(detections, centroids)``.

    Parameters
    ----------
    method : {"isophotal", "xwin"}
        X_IMAGE / Y_IMAGE or XWIN_IMAGE / YWIN_IMAGE.
    threshold_sigma : float
        DETECT_THRESH, the isophote in background rms per pixel.
    min_area_px : int
        DETECT_MINAREA.

    Returns
    -------
    Detections, Centroids
        N objects, brightest (FLUX_AUTO) first; positions in px, covariances in px^2, flux in ADU.
    """
    if method not in SEXTRACTOR_METHODS:
        raise ValueError(f"unknown SExtractor centroid {method!r} (expected one of {SEXTRACTOR_METHODS})")
    img = np.asarray(image.data, np.float64)
    bkg, rms = background_maps(img, truncation_correction=False)
    bkg = bkg.astype(np.float64)
    rms = rms.astype(np.float64)
    gain = image.gain_e_per_adu
    iso = isophotal_objects(img, threshold_sigma=threshold_sigma, min_area_px=min_area_px, background=(bkg, rms),
                            gain_e_per_adu=gain)
    sub = img - bkg
    win = xwin_positions(sub, iso, var=rms**2, gain_e_per_adu=gain)
    if method == "xwin":
        u, v, cov, ok = win.u_px, win.v_px, win.cov_px2, win.ok
    else:
        u, v, cov, ok = iso.u_px, iso.v_px, iso.err_cov_px2, np.isfinite(iso.u_px)
    flags = np.where(iso.flags & _SEX_FLAG_BORDER, FLAG_EDGE, 0)
    if image.saturation_adu is not None and iso.ids.size:
        lab = iso.labels
        hot = np.bincount(lab.ravel(), weights=(img >= image.saturation_adu).ravel(), minlength=int(lab.max()) + 1)
        flags = flags | np.where(hot[iso.ids] > 0, FLAG_SATURATED, 0)
    flux = win.flux_auto
    snr = np.divide(flux, win.fluxerr_auto, out=np.zeros_like(flux), where=win.fluxerr_auto > 0)
    order = np.argsort(-flux, kind="stable")
    H, W = img.shape
    iu = np.clip(np.rint(u), 0, W - 1).astype(int)
    iv = np.clip(np.rint(v), 0, H - 1).astype(int)
    det = Detections(iu[order], iv[order], snr[order], flags[order].astype(int), bkg, rms)
    ok = ok & np.isfinite(u) & np.isfinite(v) & np.all(np.isfinite(cov), axis=(1, 2)) & (flux > 0)
    cen = Centroids(u[order], v[order], cov[order], flux[order], snr[order], bkg[iv, iu][order],
                    (win.hl_radius_px * HL_TO_SIGMA)[order], ok[order])
    return det, cen
