"""FITS images with a WCS and provenance (DS9 and astropy read them)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["write_fits"]


#: the pixel convention, as a FITS COMMENT card (also in the catalogues of pipeline/catalogues.py)
FITS_PIXEL_NOTE = "stellarframe pixel (u, v) = FITS pixel (u + 1, v + 1); centres at integers"


def write_fits(path: str | os.PathLike, adu: np.ndarray, *, wcs=None, cards: dict | None = None) -> None:
    """Write ``adu`` (H, W) as a FITS primary HDU, atomically (temporary file + rename).

    Row 0 of the array is FITS row 1: pixel (u, v) of stellarframe is FITS pixel (u + 1, v + 1), and
    the WCS uses the same pixels. (DS9 draws FITS row 1 at the bottom, so it shows the image flipped
    top-to-bottom unless told otherwise; the WCS is right either way.)
    """
    from astropy.io import fits

    header = wcs.to_header(relax=True) if wcs is not None else fits.Header()
    hdu = fits.PrimaryHDU(data=adu, header=header)
    for k, v in (cards or {}).items():
        hdu.header[k] = v  # a value or a (value, comment) pair
    hdu.header["COMMENT"] = FITS_PIXEL_NOTE
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        hdu.writeto(tmp, overwrite=True, checksum=False)
        os.chmod(tmp, 0o644)  # mkstemp makes files private; products are ordinary files
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
