"""8-bit PNG and JPEG copies of a rendered frame, as a user saves a star field: about as many detections as
the detector's own frame holds stars, and every detection flagged good a real star.

The quantised sky broke the noise estimate (a background median of whole counts, off by up to half a count
and multiplied by the mode estimate's 2.5: measure/background.py), and a JPEG's blocks keep the low
frequencies the matched filter passes while its smoothing lowers the pixels' rms (measure/noise_excess.py's
``filtered_noise_excess``): an 8-bit PNG with a sky of one count rms gave 1,138 detections of which 940
flagged good were not stars, the JPEG 194,195, against 122 stars."""

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from stellarframe.pipeline.cli import main

from ..conftest import SCENES

#: the issue's acceptance: detections within 10 % of the stars above the detection limit
COUNT_TOLERANCE = 0.10
#: a detection within 2 px of a rendered star is that star (the PSF sigma is 1 px)
MATCH_PX = 2.0
#: the measured excess against its closed form: the MAD of 1,024 samples per box is good to ~3 %, the
#: background mesh's rms to ~2 %
EXCESS_TOL = 0.2


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    from astropy.io import fits

    from stellarframe.pipeline.outputs import read_csv

    d = tmp_path_factory.mktemp("quantised")
    assert main(["render", str(SCENES / "qian-stellar.toml"), "--out", str(d / "r")]) == 0
    img = fits.getdata(d / "r" / "image.fits").astype(float)
    t = read_csv(d / "r" / "truth.csv")
    truth = np.c_[np.array(t["u_px"], float), np.array(t["v_px"], float)]
    assert main(["measure", str(d / "r" / "image.fits"), "--out", str(d / "m"), "--psf-sigma-px", "1.0"]) == 0
    n_ref = len(read_csv(d / "m" / "stars.csv")["u_px"])
    return d, img, truth, n_ref


@pytest.mark.parametrize("sky_rms_counts", [1.0, 3.0, 10.0])
@pytest.mark.parametrize("fmt", ["png", "jpg"])
def test_an_8_bit_copy_detects_the_stars_and_no_false_ones(frame, sky_rms_counts, fmt):
    from stellarframe.pipeline.outputs import read_csv

    d, img, truth, n_ref = frame
    sky = float(np.median(img))
    rms = 1.4826 * float(np.median(np.abs(img - sky)))
    lo = float(np.percentile(img, 0.5))
    # a linear stretch from the darkest sky: one count is rms / sky_rms_counts ADU; the bright stars clip at 255
    counts = np.clip(np.round((img - lo) * sky_rms_counts / rms), 0, 255).astype(np.uint8)
    path = d / f"sky{sky_rms_counts:g}.{fmt}"
    cv2.imwrite(str(path), counts, [cv2.IMWRITE_JPEG_QUALITY, 90] if fmt == "jpg" else [])
    out = d / f"m-{path.name}"
    assert main(["measure", str(path), "--out", str(out), "--psf-sigma-px", "1.0"]) == 0
    s = read_csv(out / "stars.csv")
    uv = np.c_[np.array(s["u_px"], float), np.array(s["v_px"], float)]
    flags = np.array(s["flags"], int)
    assert abs(len(uv) - n_ref) <= COUNT_TOLERANCE * n_ref, (len(uv), n_ref)
    dist, _ = cKDTree(truth).query(uv)
    assert np.all(dist[flags == 0] < MATCH_PX), np.sort(dist[flags == 0])[-5:]
    # and the stars are found, not only the false ones missing
    found, _ = cKDTree(uv).query(truth)
    assert np.mean(found < MATCH_PX) >= 1.0 - COUNT_TOLERANCE


def test_the_threshold_rises_only_where_the_noise_is_correlated():
    """White noise on the left, smoothed (correlated) noise on the right: the filtered image's excess over
    white noise is 1 on the left and about the correlation's gain on the right, box by box."""
    from stellarframe.measure.background import background_maps
    from stellarframe.measure.noise_excess import filtered_noise_excess

    rng = np.random.default_rng(21)
    img = rng.normal(100, 2, (512, 512)).astype(np.float32)
    smooth = cv2.GaussianBlur(rng.normal(0, 6, (512, 512)).astype(np.float32), (0, 0), 1.0)
    img[:, 256:] = 100 + smooth[:, 256:]
    bkg, rms = background_maps(img)
    s = 1.0
    k1 = cv2.getGaussianKernel(7, s).ravel()
    filt = cv2.GaussianBlur(img - bkg, (7, 7), s, borderType=cv2.BORDER_REFLECT)
    excess = filtered_noise_excess(filt, rms, float(np.sum(k1**2)))
    assert excess is not None
    m = excess.full_map()
    assert np.all(m[:, :192] == 1.0)
    # closed form: noise pre-smoothed by a sigma-1 Gaussian has pixel variance s0^2 / (4 pi); through the
    # sigma-1 filter s0^2 / (8 pi), where white noise of that pixel rms would give s0^2 / (16 pi^2): sqrt(2 pi)
    assert float(np.median(m[:, 320:])) == pytest.approx(np.sqrt(2 * np.pi), abs=EXCESS_TOL)
