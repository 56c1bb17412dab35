"""The star table in the formats of the astronomers' tools: DS9 region files and a SExtractor-style FITS table.

Pixels: stellarframe's (u, v) has pixel centres at integers from 0 (OpenCV); FITS, DS9's ``image`` system and
SExtractor's X_IMAGE, Y_IMAGE count from 1 at the first pixel's centre: x = u + 1, y = v + 1
(docs/conventions.md "Pixels"). Written by hand because they are a few lines of text each; the FITS table by
astropy.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stellarframe.render.fits_io import FITS_PIXEL_NOTE

__all__ = ["write_ds9_regions", "write_sextractor_fits", "FITS_PIXEL_NOTE"]



def write_ds9_regions(path: Path, u_px, v_px, *, labels=None, color: str = "green", radius_px: float = 5.0) -> None:
    """A DS9 region file (``image`` coordinates, 1-based): one circle per star, labelled where ``labels`` (N,)
    holds a non-empty name."""
    u, v = np.asarray(u_px, float), np.asarray(v_px, float)
    names = [""] * u.size if labels is None else [str(x) for x in labels]
    lines = ["# Region file format: DS9 version 4.1", f"# {FITS_PIXEL_NOTE}",
             f'global color={color} dashlist=8 3 width=1 font="helvetica 10 normal roman" select=1',
             "image"]
    for a, b, n in zip(u, v, names):
        if not (np.isfinite(a) and np.isfinite(b)):
            continue
        text = " # text={" + n.replace("}", ")") + "}" if n else ""
        lines.append(f"circle({a + 1:.4f},{b + 1:.4f},{radius_px:g}){text}")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_sextractor_fits(path: Path, table, *, gain_e_per_adu: float | None) -> None:
    """The star table as a FITS binary table with SExtractor's column names and units: NUMBER, X_IMAGE,
    Y_IMAGE (1-based), ERRX2_IMAGE, ERRY2_IMAGE, ERRXY_IMAGE (pixel^2: the centroid covariance), FLUX (counts:
    ADU, or e- without a gain), SNR, FWHM_IMAGE (2.3548 sigma of the PSF fit), FLAGS (stellarframe's,
    measure/detect.py) and ID (the identification, "" if none)."""
    from astropy.io import fits
    from astropy.table import Table

    flux = np.asarray(table.flux_e, float) / (gain_e_per_adu or 1.0)
    t = Table({"NUMBER": np.arange(1, len(table) + 1, dtype=np.int32),
               "X_IMAGE": np.asarray(table.u_px, float) + 1.0, "Y_IMAGE": np.asarray(table.v_px, float) + 1.0,
               "ERRX2_IMAGE": np.asarray(table.sigma_u_px, float) ** 2,
               "ERRY2_IMAGE": np.asarray(table.sigma_v_px, float) ** 2,
               "ERRXY_IMAGE": np.asarray(table.cov_uv_px2, float), "FLUX": flux, "SNR": np.asarray(table.snr, float),
               "FWHM_IMAGE": 2.0 * np.sqrt(2.0 * np.log(2.0)) * np.asarray(table.sigma_psf_px, float),
               "FLAGS": np.asarray(table.flags, np.int32), "ID": np.asarray([str(x) for x in table.id])})
    for name, unit in (("X_IMAGE", "pixel"), ("Y_IMAGE", "pixel"), ("ERRX2_IMAGE", "pixel2"), ("ERRY2_IMAGE", "pixel2"),
                       ("ERRXY_IMAGE", "pixel2"), ("FWHM_IMAGE", "pixel"), ("FLUX", "adu" if gain_e_per_adu else "electron")):
        t[name].unit = unit
    hdu = fits.BinTableHDU(t, name="LDAC_OBJECTS")
    hdu.header["COMMENT"] = FITS_PIXEL_NOTE
    hdu.writeto(path, overwrite=True)
