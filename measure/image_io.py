"""Reading images for measurement: FITS, TIFF (8/16 bit), PNG and JPEG.

Colour images (3 or 4 channels) are converted to luminance with OpenCV's BT.601 weights.
An unreadable, empty, all-constant or NaN-filled image is refused with :class:`DataError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stellarframe.scenes.raster import read_raster
from stellarframe.scenes.errors import DataError

__all__ = ["MeasuredImage", "read_image", "check_image"]


@dataclass(frozen=True)
class MeasuredImage:
    """An image ready for measurement.

    Attributes
    ----------
    data : ndarray (H, W) float64, or a simulated 8- or 16-bit ADC's own uint8 / uint16 counts
        Pixel values (ADU for FITS; 0-255 or 0-65535 for 8/16-bit files).
    gain_e_per_adu : float or None
        From the FITS ``GAIN`` card when present (then photon noise enters the weights).
    saturation_adu : float or None
        Level at or above which a pixel is saturated (FITS ``SATURATE``; the dtype's maximum else).
    header : dict
        Selected FITS cards (``PSFSIGMA``, ``RDNOISE``...).
    """

    data: np.ndarray
    gain_e_per_adu: float | None = None
    saturation_adu: float | None = None
    header: dict = field(default_factory=dict)


#: NaN or infinite pixels filled with the sky's median: beyond 1 % the flat patch breaks the background
#: mesh's noise estimate (half an image of NaN gave 140 false detections at its edge)
MAX_NONFINITE_FRACTION = 0.01
#: the largest pixel value taken as a count: a 32-bit detector's 4.3e9 with a wide margin; 1e300 overflowed
#: the moments to inf
MAX_PIXEL_ADU = 1e15


def check_image(data: np.ndarray, name: str, *, keep_integer: bool = False) -> np.ndarray:
    """Refuse images that cannot be measured; return a float64 (H, W) array (``keep_integer``: an 8- or 16-bit
    unsigned image as it is)."""
    a = np.asarray(data)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        raise DataError(f"{name}: a {a.shape[2]}-channel array; give a single-channel image "
                        "(files in colour are converted to luminance when read)")
    if a.ndim != 2:
        raise DataError(f"{name}: expected a 2-D image, got an array of shape {a.shape}")
    if a.shape[0] < 8 or a.shape[1] < 8:
        raise DataError(f"{name}: image of {a.shape[1]} x {a.shape[0]} px is too small to measure (>= 8 x 8)")
    if np.issubdtype(a.dtype, np.integer):
        # whole counts (an 8- or 16-bit file) are finite and small: only the flat image is refused, and the one
        # conversion is the only pass over the pixels
        lo, hi = a.min(), a.max()
        if lo == hi:
            raise DataError(f"{name}: every pixel has the same value ({lo:g}); there is nothing to measure")
        if max(abs(int(lo)), abs(int(hi))) > MAX_PIXEL_ADU:
            raise DataError(f"{name}: pixel values up to {max(abs(int(lo)), abs(int(hi))):.3g}; expected detector "
                            f"counts (|value| <= {MAX_PIXEL_ADU:g})")
        return a if keep_integer and a.dtype in (np.uint8, np.uint16) else a.astype(np.float64)
    a = a.astype(np.float64)
    finite = np.isfinite(a)
    if not finite.any():
        raise DataError(f"{name}: every pixel is NaN or infinite")
    if finite.mean() < 1.0 - MAX_NONFINITE_FRACTION:
        raise DataError(f"{name}: {100 * (1 - finite.mean()):.1f} % of the pixels are NaN or infinite (at most "
                        f"{100 * MAX_NONFINITE_FRACTION:g} % can be filled with the sky level; mask a larger area by "
                        "cropping the image)")
    vals = a[finite]
    if np.max(np.abs(vals)) > MAX_PIXEL_ADU:
        raise DataError(f"{name}: pixel values up to {np.max(np.abs(vals)):.3g}; expected detector counts "
                        f"(|value| <= {MAX_PIXEL_ADU:g})")
    if vals.min() == vals.max():
        raise DataError(f"{name}: every pixel has the same value ({vals.min():g}); there is nothing to measure")
    if not finite.all():
        a = np.where(finite, a, np.median(vals))
    return a


def _card(hdr, key: str, path: Path, *, positive: bool) -> float | None:
    """A numeric FITS card: a finite number (> 0 where ``positive``), or DataError naming the file and card."""
    if key not in hdr:
        return None
    v = hdr[key]
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise DataError(f"{path}: FITS card {key} = {v!r} is not a number") from None
    if not np.isfinite(f) or (positive and not f > 0):
        raise DataError(f"{path}: FITS card {key} = {v!r}: expected a finite number{' > 0' if positive else ''}")
    return f


def read_image(path: str | Path, *, keep_integer: bool = False) -> MeasuredImage:
    """Read an image (FITS, TIFF, PNG, JPEG, or a Zarr array such as frame.zarr) as a :class:`MeasuredImage`.

    ``keep_integer``: an 8- or 16-bit unsigned file's counts stay uint8 / uint16 (for a caller whose measurement
    takes them, as the star detection and centroids do: a float64 copy of a JPEG's frame is 8x its size and
    slows every pass over it); else float64."""
    p = Path(path)
    if p.is_dir() and (p.suffix.lower() == ".zarr" or (p / "zarr.json").exists()):
        # a terrain frame (frame.zarr, one 2-D array)
        try:
            import zarr

            data = zarr.open_array(str(p), mode="r")[:]
        except Exception as exc:  # zarr raises several types on a corrupt store
            raise DataError(f"{p}: not a readable Zarr array ({exc.__class__.__name__}: {exc})") from None
        return MeasuredImage(check_image(np.asarray(data), str(p), keep_integer=keep_integer), None, None, {})
    if p.is_dir():
        raise DataError(f"{p}: a folder, not an image file (expected FITS, TIFF, PNG or JPEG, or a Zarr array)")
    if not p.is_file():
        raise DataError(f"{p}: image file not found")
    suffix = p.suffix.lower()
    if suffix in (".fits", ".fit", ".fts"):
        import warnings

        from astropy.io import fits
        from astropy.utils.exceptions import AstropyUserWarning

        try:
            # a non-standard card (an observatory's log lines) is read as it is: the cards this reads are
            # checked one by one (_card), so astropy's verification warnings would only be noise on stderr
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", AstropyUserWarning)  # VerifyWarning and the card parser's
                with fits.open(p, memmap=False) as hdul:
                    hdu = next((h for h in hdul if getattr(h, "data", None) is not None), None)
                    if hdu is None:
                        raise DataError(f"{p}: the FITS file holds no image data")
                    data = np.array(hdu.data)
                    hdr = hdu.header
                    gain = _card(hdr, "GAIN", p, positive=True)
                    sat = _card(hdr, "SATURATE", p, positive=True)
                    keep = {k: _card(hdr, k, p, positive=k in ("PSFSIGMA", "EXPTIME"))
                            for k in ("PSFSIGMA", "RDNOISE", "BIASADU", "SKYE", "EXPTIME") if k in hdr}
        except DataError:
            raise
        except Exception as exc:  # astropy raises OSError, ValueError, TypeError on corrupt files
            raise DataError(f"{p}: not a readable FITS file ({exc.__class__.__name__}: {exc})") from None
        return MeasuredImage(check_image(data, str(p), keep_integer=keep_integer), gain, sat, keep)
    import cv2

    try:
        raw = read_raster(p).data
    except ValueError as exc:
        raise DataError(f"{p}: {exc}") from None
    sat = float(np.iinfo(raw.dtype).max) if np.issubdtype(raw.dtype, np.integer) else None
    if raw.ndim == 3:
        if raw.shape[2] == 4:
            raw = cv2.cvtColor(raw, cv2.COLOR_RGBA2GRAY)
        elif raw.shape[2] == 3:
            raw = cv2.cvtColor(raw, cv2.COLOR_RGB2GRAY)
        else:
            raise DataError(f"{p}: unsupported {raw.shape[2]}-channel image")
    return MeasuredImage(check_image(raw, str(p), keep_integer=keep_integer), None, sat, {})
