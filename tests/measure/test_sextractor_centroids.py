"""SExtractor's X_IMAGE and XWIN_IMAGE on the real NTT/EMMI frame (tests/data/real/sep-ntt), against the
catalogue SExtractor wrote for it (image.cat) and against SEP's ``winpos`` (an independent implementation)."""

import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ..conftest import real_data
from .ntt_frame import ntt_images

pytestmark = [pytest.mark.real_data]

#: docs/targets.md, Centroids and identification: >= 95 % of SExtractor's FLAGS == 0 objects found (1 px)
FOUND_FRACTION = 0.95
MATCH_RADIUS_PX = 1.0
#: issue acceptance: isophotal within 0.05 px, windowed within 0.02 px, for >= 90 % of the FLAGS == 0
#: objects with our own background (its mesh levels differ from SExtractor's by up to 8 ADU at two
#: edges); with SExtractor's own background map, for >= 95 % of them
ISOPHOTAL_TOL_PX = 0.05
WINDOWED_TOL_PX = 0.02
OWN_BACKGROUND_FRACTION = 0.90
OWN_MAPS_FRACTION = 0.95
#: image.cat prints FLUX_RADIUS with 3 decimals and KRON_RADIUS with 2: relative agreement expected
#: to the print's precision on radii of 1 - 4 px
FLUX_RADIUS_REL = 2e-3
KRON_RADIUS_REL = 5e-3
#: FLUX_AUTO is printed with 7 significant digits
FLUX_AUTO_REL = 1e-5
#: SEP's winpos and ours are the same iteration: equal to float rounding (a few objects whose 16
#: steps oscillate may stop elsewhere)
SEP_TOL_PX = 1e-6

# image.cat's columns (default.param): 0-based indices
_X, _Y, _XWIN, _YWIN, _ERRX2, _ERRY2, _KRON, _FLUX_AUTO, _FLUX_RADIUS_HALF, _FLAGS = 1, 2, 3, 4, 8, 9, 14, 15, 18, 20


@pytest.fixture(scope="module")
def ntt():
    img, back, _ = ntt_images()
    return img, back, np.loadtxt(real_data("sep-ntt", "image.cat"), comments="#")


def _nearest(u, v, xy):
    return cKDTree(np.c_[u, v]).query(xy)


def _sextractor_maps(img, back):
    from stellarframe.measure.background import background_maps

    _, rms = background_maps(img, truncation_correction=False)
    return back, rms.astype(float)


def test_xwin_reproduces_sextractor_with_its_background_map(ntt):
    """Our segmentation, Kron flux, half-light radius and window on SExtractor's own background map:
    XWIN_IMAGE to float precision (the chain is SExtractor's, rule for rule)."""
    from stellarframe.measure.isophotal import isophotal_objects
    from stellarframe.measure.winpos import xwin_positions

    img, back, cat = ntt
    bkg, rms = _sextractor_maps(img, back)
    iso = isophotal_objects(img, background=(bkg, rms))
    w = xwin_positions(img - bkg, iso)
    good = cat[:, _FLAGS] == 0
    d, i = _nearest(iso.u_px, iso.v_px, cat[good][:, [_X, _Y]] - 1)
    assert np.mean(d < ISOPHOTAL_TOL_PX) >= OWN_MAPS_FRACTION
    err = np.hypot(w.u_px[i] - (cat[good, _XWIN] - 1), w.v_px[i] - (cat[good, _YWIN] - 1))
    assert np.mean(err < WINDOWED_TOL_PX) >= OWN_MAPS_FRACTION
    assert np.median(err) < 1e-3  # px: SExtractor computes in float32

    # the stages it is sized by, where the catalogue prints them (FLUX_AUTO = 0: the Kron sums failed)
    m = (d < ISOPHOTAL_TOL_PX) & (cat[good, _FLUX_AUTO] > 0)
    j, ref = i[m], cat[good][m]
    assert np.median(np.abs(w.hl_radius_px[j] / ref[:, _FLUX_RADIUS_HALF] - 1)) < FLUX_RADIUS_REL
    assert np.median(np.abs(w.kron_factor[j] / ref[:, _KRON] - 1)) < KRON_RADIUS_REL
    assert np.median(np.abs(w.flux_auto[j] / ref[:, _FLUX_AUTO] - 1)) < FLUX_AUTO_REL
    # ERRX2_IMAGE with GAIN = 0 (background variance only), the barycentre's error
    rel = iso.err_cov_px2[i[m], 0, 0] / ref[:, _ERRX2] - 1
    assert np.median(np.abs(rel)) < 0.01


def test_isophotal_and_windowed_with_our_own_background(ntt):
    """The pipeline's own extraction (its own background mesh): the acceptance figures."""
    from stellarframe.measure.image_io import MeasuredImage
    from stellarframe.measure.sextractor_centroids import sextractor_centroids

    img, _, cat = ntt
    good = cat[:, _FLAGS] == 0
    ref = cat[good]
    image = MeasuredImage(img, None, None, {})
    _, iso = sextractor_centroids(image, "isophotal")
    _, win = sextractor_centroids(image, "xwin")
    d, i = _nearest(iso.u_px, iso.v_px, ref[:, [_X, _Y]] - 1)
    assert np.mean(d < MATCH_RADIUS_PX) >= FOUND_FRACTION
    assert np.mean(d < ISOPHOTAL_TOL_PX) >= OWN_BACKGROUND_FRACTION
    dw, iw = _nearest(win.u_px, win.v_px, ref[:, [_XWIN, _YWIN]] - 1)
    assert np.mean(dw < MATCH_RADIUS_PX) >= FOUND_FRACTION
    assert np.mean(dw < WINDOWED_TOL_PX) >= OWN_BACKGROUND_FRACTION
    # brightest first, every stated sigma positive and finite
    assert np.all(np.diff(win.flux[win.ok]) <= 0)
    assert np.all(np.isfinite(win.cov_px2[win.ok])) and np.all(win.cov_px2[win.ok][:, 0, 0] > 0)


def test_windowed_iteration_agrees_with_sep(ntt):
    """The same iteration in SEP (sep.winpos, SExtractor's winpos.c ported to a library), for the same
    starts and windows."""
    sep = pytest.importorskip("sep")
    from stellarframe.measure.winpos import HL_TO_SIGMA, windowed_positions

    img, back, cat = ntt
    sub = np.ascontiguousarray(img - back)
    sig = np.where(cat[:, _FLUX_RADIUS_HALF] > 0, cat[:, _FLUX_RADIUS_HALF], 0.5) * HL_TO_SIGMA
    x0, y0 = cat[:, _X] - 1, cat[:, _Y] - 1
    xs, ys, _ = sep.winpos(sub, x0, y0, sig)
    w = windowed_positions(sub, x0, y0, sig)
    err = np.hypot(w.u_px - xs, w.v_px - ys)
    assert np.mean(err < SEP_TOL_PX) >= OWN_MAPS_FRACTION


def test_windowed_position_of_a_gaussian_is_its_centre():
    """Closed form: a circular Gaussian in a window of its own width is centred exactly (the factor 2
    of the update is exact for it); an offset start converges to the true centre."""
    from stellarframe.measure.winpos import windowed_positions
    from stellarframe.scenes.gaussian_psf import pixel_integrated_gaussian

    sigma_px, u_true, v_true = 1.6, 20.37, 18.81
    edges = np.arange(40.0) - 0.5
    gu = pixel_integrated_gaussian(np.array([[u_true]]), sigma_px, edges[None, :])[0]
    gv = pixel_integrated_gaussian(np.array([[v_true]]), sigma_px, edges[None, :])[0]
    img = 1e4 * np.outer(gv, gu)
    w = windowed_positions(img, np.array([21.0]), np.array([18.0]), np.array([np.hypot(sigma_px, np.sqrt(1 / 12))]))
    assert w.ok[0]
    # px: the pixel-integrated Gaussian is a Gaussian to O(1/sigma^4); the window's sub-pixel edge
    assert abs(w.u_px[0] - u_true) < 2e-3 and abs(w.v_px[0] - v_true) < 2e-3


def test_measure_cli_isophotal_and_xwin(ntt, tmp_path):
    """``stellarframe measure --centroid isophotal|xwin`` on the FITS frame: stars.csv in the SExtractor
    positions (0-based), >= 95 % of the FLAGS == 0 objects found."""
    from stellarframe.pipeline.outputs import read_csv

    _, _, cat = ntt
    ref = cat[cat[:, _FLAGS] == 0]
    for method, cols, tol in (("isophotal", [_X, _Y], ISOPHOTAL_TOL_PX), ("xwin", [_XWIN, _YWIN], WINDOWED_TOL_PX)):
        out = tmp_path / method
        r = subprocess.run([sys.executable, "-m", "stellarframe", "measure", str(real_data("sep-ntt", "image.fits")),
                            "--out", str(out), "--centroid", method], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        t = read_csv(out / "stars.csv")
        d, _ = _nearest(np.array(t["u_px"], float), np.array(t["v_px"], float), ref[:, cols] - 1)
        assert np.mean(d < MATCH_RADIUS_PX) >= FOUND_FRACTION
        assert np.mean(d < tol) >= OWN_BACKGROUND_FRACTION
        assert r.stderr == ""  # the frame's non-standard ESO-LOG cards are read without astropy's warnings
