"""Film-distortion correction from the reseau (GOPSS 3.2.1.3) against closed-form truths."""

from __future__ import annotations

import numpy as np
import pytest

from stellarframe.measure.film_correction import METHODS, ReseauMarks, correct_points, marks_from_measurement, read_calibration
from stellarframe.scenes.errors import StellarframeInputError
from stellarframe.scenes.loader import load_scene
from stellarframe.scenes.terrain_frame import terrain_frame

from ..conftest import SCENES

#: exactness of a method on the deformation class it reproduces (rounding only), mm
EXACT_MM = 1e-9
#: docs/targets.md, Reseau and error budget: a known smooth distortion field corrected noise-free to better than this, um
KNOWN_FIELD_UM = 0.1


def _lattice(rows=11, cols=21, pitch=10.0):
    rr, cc = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    x = (cc.ravel() - (cols - 1) / 2) * pitch
    y = ((rows - 1) / 2 - rr.ravel()) * pitch
    return rr.ravel(), cc.ravel(), x, y


def _marks(rows, cols, x, y, to_pixel, sigma_px=0.0):
    u, v = to_pixel(x, y)
    n = len(x)
    return ReseauMarks(rows, cols, u, v, np.full(n, sigma_px), x, y, np.zeros(n))


def _points(n=400, seed=2, half=(95.0, 45.0)):
    rng = np.random.default_rng(seed)
    return rng.uniform(-half[0], half[0], n), rng.uniform(-half[1], half[1], n)


def test_local_interpolation_is_exact_for_an_affine_deformation():
    A = np.array([[49.97, 0.31], [-0.28, -50.02]])  # px per mm: scale, rotation, shear, y flip
    t = np.array([2300.0, 1150.0])

    def to_pixel(x, y):
        p = np.c_[x, y] @ A.T + t
        return p[:, 0], p[:, 1]

    marks = _marks(*_lattice(), to_pixel)
    px, py = _points()
    u, v = to_pixel(px, py)
    for method in METHODS:
        c = correct_points(u, v, marks, method)
        assert np.max(np.abs(c.x_mm - px)) < EXACT_MM and np.max(np.abs(c.y_mm - py)) < EXACT_MM, method


@pytest.mark.parametrize("method", ["poly8", "poly10"])
def test_global_polynomial_recovers_a_polynomial_deformation(method):
    rows, cols, x, y = _lattice()
    rng = np.random.default_rng(5)
    # pixel positions of the marks: a lattice with a random smooth bend
    u = 2300 + 50 * x + 0.002 * x * y + rng.normal(0, 0.3, len(x))
    v = 1150 - 50 * y + 0.0015 * x * x
    # the deformation to recover: plate = poly(pixel) with known coefficients (normalised pixel units)
    cu, cv, s = u.mean(), v.mean(), max(np.ptp(u), np.ptp(v)) / 2
    a, b = rng.normal(0, 1, 5), rng.normal(0, 1, 5)
    nu, nv = (u - cu) / s, (v - cv) / s

    def plate(nu, nv):
        X = [np.ones_like(nu), nu, nv, nu * nv]
        ex, ey = (nu * nu, nv * nv) if method == "poly10" else (0 * nu, 0 * nv)
        return sum(ai * Xi for ai, Xi in zip(a, X)) + (a[4] * ex if method == "poly10" else 0), \
            sum(bi * Xi for bi, Xi in zip(b, X)) + (b[4] * ey if method == "poly10" else 0)

    px, py = plate(nu, nv)
    marks = ReseauMarks(rows, cols, u, v, np.zeros(len(u)), px, py, np.zeros(len(u)))
    qu, qv = rng.uniform(u.min(), u.max(), 300), rng.uniform(v.min(), v.max(), 300)
    c = correct_points(qu, qv, marks, method)
    tx, ty = plate((qu - cu) / s, (qv - cv) / s)
    assert np.max(np.abs(c.x_mm - tx)) < EXACT_MM and np.max(np.abs(c.y_mm - ty)) < EXACT_MM


def test_known_smooth_film_field_is_corrected_below_0_1_um():
    """The scene's film and scanner models (shrinkage, anisotropy, thermal, a 2 um random field of
    100 mm correlation, scanner error) with a 1 cm reseau: local interpolation and the spline leave
    < 0.1 um noise-free."""
    scene = load_scene(SCENES / "gopss-terrain.toml", [
        "film.random_distortion_um=2.0", "film.random_correlation_mm=100.0", "film.unflatness_um=0.0",
        "film.shrinkage_anisotropy_ppm=80.0", "film.thermal_delta_f=3.0", "film.scanner_error_um=0.5"])
    cam = terrain_frame(scene).camera
    r = cam.reseau
    u, v = cam.pixel_from_plate(r.true_mm[:, 0], r.true_mm[:, 1])
    marks = ReseauMarks(r.rows, r.cols, u, v, np.zeros(len(u)), r.true_mm[:, 0], r.true_mm[:, 1], np.zeros(len(u)))
    px, py = _points(2000, half=(220.0, 105.0))
    qu, qv = cam.pixel_from_plate(px, py)
    for method in ("bilinear", "local-affine", "tps"):
        c = correct_points(qu, qv, marks, method)
        err_um = np.hypot(c.x_mm - px, c.y_mm - py) * 1e3
        assert np.sqrt(np.mean(err_um**2)) < KNOWN_FIELD_UM, method


@pytest.mark.slow
def test_uncertainty_propagation_matches_monte_carlo():
    """Mark noise of 0.05 px: the propagated sigma of corrected points equals the Monte Carlo spread."""
    A = np.array([[50.0, 0.0], [0.0, -50.0]])

    def to_pixel(x, y):
        p = np.c_[x, y] @ A.T + [2300.0, 1150.0]
        return p[:, 0], p[:, 1]

    rows, cols, x, y = _lattice()
    u0, v0 = to_pixel(x, y)
    px, py = _points(50)
    qu, qv = to_pixel(px, py)
    rng = np.random.default_rng(9)
    for method in ("bilinear", "local-affine", "poly10", "tps", "projective"):
        errs = []
        for _ in range(300):
            m = ReseauMarks(rows, cols, u0 + rng.normal(0, 0.05, len(x)), v0 + rng.normal(0, 0.05, len(x)),
                            np.full(len(x), 0.05), x, y, np.zeros(len(x)))
            errs.append(correct_points(qu, qv, m, method).x_mm - px)
        emp = np.std(errs, axis=0)
        pred = correct_points(qu, qv, ReseauMarks(rows, cols, u0, v0, np.full(len(x), 0.05), x, y, np.zeros(len(x))),
                              method).sigma_x_mm
        assert np.median(emp / pred) == pytest.approx(1.0, abs=0.12), method


def test_calibration_file_with_missing_marks_is_refused(tmp_path):
    p = tmp_path / "cal.csv"
    p.write_text("row,col,x_mm,y_mm,sigma_um\n0,0,-5.0,5.0,1.0\n0,1,5.0,5.0,1.0\n")
    cal = read_calibration(p)
    with pytest.raises(StellarframeInputError, match=r"1 measured reseau marks have no calibrated coordinates \(r01c00\)"):
        marks_from_measurement([0, 0, 1], [0, 1, 0], [1, 2, 3], [1, 2, 3], [0.1] * 3, [0, 0, 0], cal, name=str(p))
    (tmp_path / "bad.csv").write_text("row,col,x\n0,0,1\n")
    with pytest.raises(StellarframeInputError, match="no column 'y_mm'|no column"):
        read_calibration(tmp_path / "bad.csv")
