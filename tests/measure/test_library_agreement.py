"""The hand-written image operations that stay, each against the well-kept library that does the same job
(scikit-image, OpenCV): the library gives the same result, and the docstring of ours says why ours stays
(the explicit influence weights the error propagation needs, or a batch of windows at once)."""

import cv2
import numpy as np
import pytest

#: px: centroids of the same window
SAME_PX = 1e-9
#: mm: skimage's thin-plate spline solves on raw pixel coordinates (r^2 log r of ~2000 px: a system of
#: condition ~1e10), ours on coordinates normalised to the marks' extent: 1.5e-6 mm apart (1.5 nm)
SAME_TPS_MM = 1e-5


def _estimate(cls, src, dst, **kw):
    """scikit-image's estimation: ``from_estimate`` (0.26 and later) or the older ``estimate``."""
    if hasattr(cls, "from_estimate"):
        t = cls.from_estimate(src, dst, **kw)
        assert t, t
        return t
    t = cls()
    assert t.estimate(src, dst, **kw)
    return t


def _marks(rng, distort=True):
    """A 9 x 9 reseau of 10 mm pitch scanned at 20 um, with a smooth film distortion."""
    from stellarframe.measure.film_correction import ReseauMarks

    rows, cols = np.divmod(np.arange(81), 9)
    x = (cols - 4) * 10.0
    y = (rows - 4) * 10.0
    # the scan: 50 px per mm, a small rotation and a smooth deformation of a few um
    u = 2000 + 50 * (x * np.cos(1e-3) - y * np.sin(1e-3))
    v = 2000 + 50 * (x * np.sin(1e-3) + y * np.cos(1e-3))
    if distort:
        u = u + 0.2 * np.sin(x / 17.0) + rng.normal(0, 0.05, 81)
        v = v + 0.2 * np.cos(y / 23.0) + rng.normal(0, 0.05, 81)
    n = len(rows)
    return ReseauMarks(rows, cols, u, v, np.full(n, 0.05), x, y, np.full(n, 1e-3))


def test_thin_plate_spline_equals_scikit_image():
    """Ours is ``plate(p) = H(p) @ plate_marks`` so that the marks' errors propagate through H; the
    corrected coordinates are skimage.transform.ThinPlateSplineTransform's."""
    from skimage.transform import ThinPlateSplineTransform

    from stellarframe.measure.film_correction import correct_points

    rng = np.random.default_rng(11)
    m = _marks(rng)
    pu, pv = rng.uniform(1810, 2190, 200), rng.uniform(1810, 2190, 200)
    ours = correct_points(pu, pv, m, "tps")
    ref = _estimate(ThinPlateSplineTransform, np.c_[m.u_px, m.v_px], np.c_[m.x_mm, m.y_mm])(np.c_[pu, pv])
    assert np.max(np.abs(ours.x_mm - ref[:, 0])) < SAME_TPS_MM
    assert np.max(np.abs(ours.y_mm - ref[:, 1])) < SAME_TPS_MM


def test_projective_equals_scikit_image_and_opencv_on_exact_marks():
    """Through marks that a homography maps exactly, our weighted fit is skimage's ProjectiveTransform and
    OpenCV's findHomography (both unweighted: with exact data every weighting gives the same map)."""
    from skimage.transform import ProjectiveTransform

    from stellarframe.measure.film_correction import ReseauMarks, correct_points

    rng = np.random.default_rng(12)
    m0 = _marks(rng, distort=False)
    H = np.array([[1 / 50, 1e-5, -40.0], [-2e-5, 1 / 50, -40.0], [1e-7, -2e-7, 1.0]])
    q = np.c_[m0.u_px, m0.v_px, np.ones(81)] @ H.T
    m = ReseauMarks(m0.rows, m0.cols, m0.u_px, m0.v_px, m0.sigma_px, q[:, 0] / q[:, 2], q[:, 1] / q[:, 2],
                    m0.sigma_cal_mm)
    pu, pv = rng.uniform(1810, 2190, 100), rng.uniform(1810, 2190, 100)
    ours = correct_points(pu, pv, m, "projective")
    ref = _estimate(ProjectiveTransform, np.c_[m.u_px, m.v_px], np.c_[m.x_mm, m.y_mm])(np.c_[pu, pv])
    assert np.max(np.abs(ours.x_mm - ref[:, 0])) < 1e-7 and np.max(np.abs(ours.y_mm - ref[:, 1])) < 1e-7
    Hcv, _ = cv2.findHomography(np.c_[m.u_px, m.v_px], np.c_[m.x_mm, m.y_mm], 0)
    ref2 = cv2.perspectiveTransform(np.c_[pu, pv][None].astype(np.float64), Hcv)[0]
    assert np.max(np.abs(ours.x_mm - ref2[:, 0])) < 1e-7


def test_polynomial_film_correction_is_scikit_images_polynomial_where_they_share_a_form():
    """poly8 is x' = a0 + a1 u + a2 v + a3 u v (not a full polynomial, which skimage's PolynomialTransform
    fits); with marks that such a map sends exactly both recover it, so ours equals skimage's order-2 fit."""
    from skimage.transform import PolynomialTransform

    from stellarframe.measure.film_correction import ReseauMarks, correct_points

    rng = np.random.default_rng(13)
    m0 = _marks(rng, distort=False)
    uu, vv = (m0.u_px - 2000) / 200, (m0.v_px - 2000) / 200
    x = 1.0 + 4.0 * uu + 0.1 * vv + 0.02 * uu * vv
    y = -2.0 + 0.05 * uu + 4.0 * vv - 0.03 * uu * vv
    m = ReseauMarks(m0.rows, m0.cols, m0.u_px, m0.v_px, m0.sigma_px, x, y, m0.sigma_cal_mm)
    pu, pv = rng.uniform(1810, 2190, 100), rng.uniform(1810, 2190, 100)
    ours = correct_points(pu, pv, m, "poly8")
    ref = _estimate(PolynomialTransform, np.c_[m.u_px, m.v_px], np.c_[m.x_mm, m.y_mm], order=2)(np.c_[pu, pv])
    assert np.max(np.abs(ours.x_mm - ref[:, 0])) < 1e-7 and np.max(np.abs(ours.y_mm - ref[:, 1])) < 1e-7


def test_moment_centroid_equals_opencv_moments():
    """``moment_centre`` does a batch of windows at once; each is cv2.moments' m10 / m00, m01 / m00."""
    from stellarframe.measure.centroid import moment_centre

    rng = np.random.default_rng(14)
    half = 5
    yy, xx = np.mgrid[-half:half + 1, -half:half + 1]
    wins = np.stack([200 * np.exp(-((xx - du) ** 2 + (yy - dv) ** 2) / 2.5) + rng.normal(10, 1, xx.shape)
                     for du, dv in rng.uniform(-1, 1, (20, 2))])
    _, _, du, dv = moment_centre(wins, np.full((20, 1, 1), 10.0), half)
    for k in range(20):
        mo = cv2.moments((wins[k] - 10.0).astype(np.float64), binaryImage=False)
        assert du[k] == pytest.approx(mo["m10"] / mo["m00"] - half, abs=SAME_PX)
        assert dv[k] == pytest.approx(mo["m01"] / mo["m00"] - half, abs=SAME_PX)


def test_the_isophotal_barycentre_equals_scikit_image_regionprops():
    """The isophotal objects' barycentres (OpenCV components, one pass of bincounts over the labels) are
    skimage.measure.regionprops' weighted centroids of the filtered image."""
    from skimage.measure import regionprops

    from stellarframe.measure.isophotal import isophotal_objects

    rng = np.random.default_rng(15)
    yy, xx = np.mgrid[0:128, 0:128]
    img = rng.normal(100, 3, (128, 128))
    for u, v in rng.uniform(10, 118, (12, 2)):
        img += 500 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 1.4**2))
    bkg, rms = np.full_like(img, 100.0), np.full_like(img, 3.0)
    iso = isophotal_objects(img, background=(bkg, rms))
    k = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], float) / 16
    filt = cv2.filter2D(img - bkg, cv2.CV_64F, k, borderType=cv2.BORDER_CONSTANT)
    props = {p.label: p for p in regionprops(iso.labels, intensity_image=filt)}
    for i, lab in enumerate(iso.ids):
        cv, cu = props[int(lab)].centroid_weighted
        assert iso.u_px[i] == pytest.approx(cu, abs=1e-9) and iso.v_px[i] == pytest.approx(cv, abs=1e-9)
