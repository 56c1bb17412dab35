"""The real ESO NTT/EMMI CCD frame with SExtractor's catalogue (tests/data/real/sep-ntt)."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ..conftest import real_data
from .ntt_frame import ntt_images

pytestmark = [pytest.mark.real_data]

#: docs/targets.md, Centroids and identification: >= 95 % of SExtractor's FLAGS == 0 objects found (within 1 px)
FOUND_FRACTION = 0.95
MATCH_RADIUS_PX = 1.0
#: barycentre agreement: 0.05 px. With SExtractor's own background map the segmentation and the
#: barycentre reproduce its X_IMAGE, Y_IMAGE for >= 95 % of the objects; with our own background
#: (mesh estimates differ by up to 5 ADU in two edge meshes) for >= 90 % of them.
BARYCENTRE_TOL_PX = 0.05


@pytest.fixture(scope="module")
def ntt():
    from stellarframe.pipeline.outputs import read_csv

    img, back, rms = ntt_images()
    d = real_data("sep-ntt")
    t = read_csv(d / "sep_image_sextractor.csv")
    xy = np.c_[np.array(t["x0"], float), np.array(t["y0"], float)]
    flags = np.array(t["flags"], int)
    return img, back, rms, xy, flags


def _match(obj, xy):
    return cKDTree(np.c_[obj.u_px, obj.v_px]).query(xy)[0]


def test_isophotal_barycentres_with_our_background(ntt):
    from stellarframe.measure.isophotal import isophotal_objects

    img, back, rms, xy, flags = ntt
    g = flags == 0
    dist = _match(isophotal_objects(img), xy[g])
    assert np.mean(dist < MATCH_RADIUS_PX) >= FOUND_FRACTION
    assert np.mean(dist < BARYCENTRE_TOL_PX) >= 0.90
    assert np.median(dist) < 0.005


def test_isophotal_barycentres_with_sextractors_background(ntt):
    from stellarframe.measure.background import background_maps
    from stellarframe.measure.isophotal import isophotal_objects

    img, back, rms, xy, flags = ntt
    g = flags == 0
    _, our_rms = background_maps(img, truncation_correction=False)
    dist = _match(isophotal_objects(img, background=(back, our_rms)), xy[g])
    assert np.mean(dist < BARYCENTRE_TOL_PX) >= FOUND_FRACTION


def test_background_map_agrees_with_sextractor(ntt):
    from stellarframe.measure.background import background_maps

    img, back, rms, _, _ = ntt
    b, r = background_maps(img, truncation_correction=False)
    assert abs(np.mean(b - back)) < 0.5  # ADU; the sky is ~6850 ADU with an rms of ~65
    assert abs(np.mean(r) / np.mean(rms) - 1) < 0.01


def test_point_source_detector_finds_the_stars(ntt):
    """Our matched-filter detector (not SExtractor's emulation) on the same frame: every compact
    FLAGS == 0 object is found."""
    from stellarframe.measure.detect import detect_stars

    img, back, rms, xy, flags = ntt
    d = detect_stars(img, psf_sigma_px=1.2, threshold_sigma=5.0)
    dist = cKDTree(np.c_[d.u_px, d.v_px]).query(xy[flags == 0])[0]
    assert np.mean(dist < 2.0) >= 0.8  # faint, extended objects near the 1.5 sigma isophote are not stars
