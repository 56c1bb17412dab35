"""Star detection: matched filter on the background-subtracted image, local maxima, minimum area.

The matched filter for a faint point source in white noise is the PSF itself (here a Gaussian of
the expected sigma, ``cv2.GaussianBlur``); its output noise is rms * sqrt(sum k^2). A detection is
a local maximum of the filtered image above ``threshold_sigma`` times that noise with at least
``min_area_px`` above-threshold pixels in its 5 x 5 neighbourhood. Flags (bits): 1 saturated, 2 edge
(the fitting window leaves the image), 4 blended (another peak within 3 sigma + 1 px).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .background import background_mesh
from .kernel_threads import KernelThreads
from .noise_excess import filtered_noise_excess
from .peak_kernel import threshold_peaks

__all__ = ["Detections", "detect_stars", "FLAG_SATURATED", "FLAG_EDGE", "FLAG_BLEND"]

FLAG_SATURATED = 1
FLAG_EDGE = 2
FLAG_BLEND = 4


@dataclass(frozen=True)
class Detections:
    """Peaks found in an image (arrays of length N), brightest first."""

    u_px: np.ndarray      # integer peak column
    v_px: np.ndarray      # integer peak row
    snr_filter: np.ndarray  # matched-filter SNR at the peak
    flags: np.ndarray
    background: np.ndarray  # (H, W) map
    rms: np.ndarray         # (H, W) map


#: frames above this many pixels let their background map go while the filtered image is held, and make it again
#: after (a 4096^2 frame's map is 67 MB; below 4 Mpx holding it is cheaper than the second interpolation)
MAP_REMAKE_MIN_PX = 4_000_000
def detect_stars(image: np.ndarray, *, psf_sigma_px: float = 1.0, threshold_sigma: float = 5.0,
                 min_area_px: int = 3, window_half_px: int | None = None,
                 saturation_adu: float | None = None, background=None,
                 threads: KernelThreads | None = None) -> Detections:
    """Find star-like peaks in ``image`` (H, W).

    Parameters
    ----------
    psf_sigma_px : float
        Expected PSF sigma (sets the matched filter and the blend radius).
    threshold_sigma : float
        Detection threshold in units of the matched filter's noise.
    min_area_px : int
        Minimum number of connected pixels above the threshold (rejects single noise spikes).
    window_half_px : int, optional
        Half-width of the measuring window (for the edge flag); default ceil(3 sigma) + 1.
    saturation_adu : float, optional
        Pixels at or above this level are saturated.
    background : (bkg, rms), optional
        Precomputed maps.
    threads : KernelThreads, optional
        Run the compiled kernels' parts on these threads (measure/kernel_threads.py): the same detections.
    """
    # float32 throughout: the full-frame passes are memory-bound (a 4096^2 frame is 64 MB per copy); an 8- or
    # 16-bit image is read as it is (OpenCV's subtraction converts it), with no float copy of the frame
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        img = img.astype(np.float32)
    H, W = img.shape
    mesh = None
    if background is not None:
        bkg, rms = background
        sub = cv2.subtract(img, np.asarray(bkg, np.float32), dtype=cv2.CV_32F)
    else:
        # one full-resolution map at a time beside the filtered image: the background map is let go once it is
        # subtracted and made again from its mesh when the filtered image is gone (the same array; 67 MB less at
        # a 4096^2 frame's peak, where a campaign worker's memory is set)
        mesh = background_mesh(img, threads=threads)
        bkg, sub = mesh.subtracted(img, threads)
        remake = H * W > MAP_REMAKE_MIN_PX
        if remake:
            del bkg  # before the rms map is made: one full-resolution map at a time
    s = max(float(psf_sigma_px), 0.5)
    k = int(2 * np.ceil(3 * s) + 1)
    # a large frame in place: each full-frame temporary is spared or let go as soon as it is used (a 4096^2 float32
    # frame is 67 MB); OpenCV's separable filters buffer their rows, so the source may be the destination. A small
    # one into a new array: in place cost a 1.2 Mpx frame's blur 3.0-3.2 ms against 2.3. Straight after the
    # subtraction, while its output is still in the cache: with the rms map made between the two, the blur of a
    # 1.2 Mpx frame took 8-9 ms instead of 3.5
    filt = cv2.GaussianBlur(sub, (k, k), s, dst=sub if H * W > MAP_REMAKE_MIN_PX else None,
                            borderType=cv2.BORDER_REFLECT)
    del sub
    rms_lowest = None
    if background is None:
        assert mesh is not None
        rms, rms_lowest = mesh.rms_map_and_lowest(threads)
        if not remake:
            mesh = None  # a small frame keeps its map: making it again costs more than holding it
    k1 = cv2.getGaussianKernel(k, s).ravel()
    # noise of the filtered image: rms * sqrt(sum k2d^2) = rms * sum k1^2 for a separable kernel, for white
    # noise; correlated noise (a JPEG's blocks, an interpolated or quantised sky) leaves more in the filter's
    # pass band than the pixels' rms says, so the filtered image's own robust spread scales it up
    white = float(np.sum(k1**2))
    excess = filtered_noise_excess(filt, rms, white, threads=threads)
    rms32 = np.asarray(rms, np.float32)
    r_max = max(1, int(np.ceil(1.5 * s)))
    # the threshold, the local maxima (the maximum of their (2 r_max + 1)^2 box) and the minimum area (candidates
    # in the peak's 5 x 5 neighbourhood, a local stand-in for the connected region, which would need a full-frame
    # labelling pass) in one compiled pass that makes no frame-sized array (measure/peak_kernel.py)
    uu, vv = threshold_peaks(filt, rms32, excess, threshold_sigma * white, r_max, 2, min_area_px, threads,
                             rms_lowest=rms_lowest)
    # plateaus (saturated cores) give several equal maxima: keep one per r_max cell
    if vv.size:
        # one integer key per cell (np.unique over rows took 0.1 ms of a 1.2 Mpx frame's detection; over a 1-D key
        # it returns the same first occurrences)
        cell = r_max + 1
        _, first = np.unique((vv // cell) * (W // cell + 1) + uu // cell, return_index=True)
        vv, uu = vv[np.sort(first)], uu[np.sort(first)]
    # the threshold at the peaks, as it was computed above (without the frame-sized map)
    noise_pk = rms32[vv, uu] * np.float32(white)
    if excess is not None:
        noise_pk = noise_pk * excess.at(vv, uu)
    snr_pk = filt[vv, uu] / noise_pk
    del filt
    if mesh is not None:
        bkg = mesh.background_map(threads)
    order = np.argsort(-snr_pk, kind="stable")
    vv, uu, snr_pk = vv[order], uu[order], snr_pk[order]
    flags = np.zeros(vv.size, np.int32)
    half = window_half_px if window_half_px is not None else int(np.ceil(3 * s)) + 1
    edge = (uu < half) | (vv < half) | (uu >= W - half) | (vv >= H - half)
    flags[edge] |= FLAG_EDGE
    if saturation_adu is not None and vv.size:
        r = max(1, int(np.ceil(2 * s)))
        # only the neighbourhood of each peak matters: no full-frame pass
        win = np.arange(-r, r + 1)
        rr = np.clip(vv[:, None, None] + win[None, :, None], 0, H - 1)
        cc = np.clip(uu[:, None, None] + win[None, None, :], 0, W - 1)
        flags[(img[rr, cc] >= saturation_adu).any(axis=(1, 2))] |= FLAG_SATURATED
    if vv.size > 1:
        from scipy.spatial import cKDTree

        tree = cKDTree(np.stack([uu, vv], 1).astype(float))
        pairs = tree.query_pairs(3 * s + 1.0, output_type="ndarray")
        if pairs.size:
            flags[np.unique(pairs.ravel())] |= FLAG_BLEND
    return Detections(uu.astype(np.int64), vv.astype(np.int64), snr_pk.astype(np.float64), flags, bkg, rms)
