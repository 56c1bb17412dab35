"""The real ESO NTT/EMMI CCD frame and SExtractor's maps of it (tests/data/real/sep-ntt)."""

import warnings

import numpy as np

from ..conftest import real_data


def ntt_images() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(image, background, rms)``: the frame and SExtractor's BACKGROUND, BACKGROUND_RMS check-images
    (256 x 256, ADU, float64)."""
    from astropy.io import fits

    d = real_data("sep-ntt")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the ESO-LOG header cards are non-standard
        return tuple(fits.getdata(d / name).astype(float) for name in ("image.fits", "back.fits", "rms.fits"))
