"""The background mesh's piecewise bicubic spline (measure/mesh_spline.py) against the product of SciPy's natural
``CubicSpline`` bases (``B_y @ mesh @ B_x^T``), the form measure/background.py used before, and ``np.interp`` for
two nodes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from stellarframe.measure.mesh_spline import natural_curvature, spline_map

#: the map is float32: its rounding is 6e-8 of the level; 1e-6 of the mesh's spread allows the two forms' different
#: float64 sums and nothing a wrong curvature or piece would leave (those are of the order of the spread itself)
MAP_AGREEMENT_REL = 1e-6


def _basis(nodes, q):
    eye = np.eye(len(nodes))
    if len(nodes) >= 3:
        return CubicSpline(nodes, eye, axis=0, bc_type="natural")(q)
    return np.stack([np.interp(q, nodes, e) for e in eye], 1)


@pytest.mark.parametrize("ny, nx", [(2, 2), (2, 5), (3, 3), (4, 7), (15, 20), (64, 64)])
def test_piecewise_map_equals_the_basis_product(ny, nx):
    rng = np.random.default_rng(ny * 100 + nx)
    box_y, box_x = 64.0, 51.2
    y0, x0 = 3.0, 1.0
    cy = y0 + (np.arange(ny) + 0.5) * box_y - 0.5
    cx = x0 + (np.arange(nx) + 0.5) * box_x - 0.5
    H, W = int(ny * box_y + 2 * y0 + 1), int(nx * box_x + 2 * x0)
    mesh = 100.0 + 10.0 * rng.normal(size=(ny, nx))
    # every pixel, the edges beyond the end nodes (extrapolated) included, and a coarse grid of cell centres
    for yq, xq in ((np.arange(H, dtype=float), np.arange(W, dtype=float)),
                   ((np.arange(-(-H // 8)) + 0.5) * 8 - 0.5, (np.arange(-(-W // 8)) + 0.5) * 8 - 0.5)):
        got = spline_map(mesh, (cy[0], box_y, natural_curvature(ny, box_y)), (cx[0], box_x, natural_curvature(nx, box_x)),
                         yq, xq)
        ref = _basis(cy, yq) @ mesh @ _basis(cx, xq).T
        assert got.dtype == np.float32 and got.shape == ref.shape
        assert np.max(np.abs(got - ref)) < MAP_AGREEMENT_REL * np.ptp(mesh)


def test_curvature_equals_cubic_splines_second_derivative():
    """The curvature operator against CubicSpline's second derivative at the nodes; a straight line has none."""
    K = natural_curvature(9, 2.5)
    x = np.arange(9) * 2.5
    np.testing.assert_allclose(K @ (3.0 * x - 7.0), 0.0, atol=1e-12)
    y = np.sin(x / 3.0) + 0.5 * x**2
    np.testing.assert_allclose(K @ y, CubicSpline(x, y, bc_type="natural")(x, 2), rtol=0, atol=1e-12)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_floor_and_subtraction_in_the_maps_pass_equal_numpys_and_opencvs(dtype):
    """The rms map's floor and the detection's background subtraction, made in the spline's own pass, equal
    ``np.maximum(map, float32(floor))`` and ``cv2.subtract(image, map, dtype=CV_32F)`` to the bit, NaN included."""
    import cv2

    from stellarframe.measure.kernel_threads import kernel_threads

    rng = np.random.default_rng(3)
    ny, nx, box = 6, 9, 40.0
    cy = (np.arange(ny) + 0.5) * box - 0.5
    cx = (np.arange(nx) + 0.5) * box - 0.5
    H, W = int(ny * box), int(nx * box)
    mesh = 20.0 + 5.0 * rng.normal(size=(ny, nx))
    nodes = ((cy[0], box, natural_curvature(ny, box)), (cx[0], box, natural_curvature(nx, box)))
    q = (np.arange(H, dtype=float), np.arange(W, dtype=float))
    plain = spline_map(mesh, *nodes, *q)
    floor = float(np.quantile(plain, 0.3))  # a floor the map crosses
    img = rng.uniform(0, 60, (H, W)).astype(dtype)
    if dtype == np.float32:
        img[5, 7] = np.nan
    with kernel_threads(2) as threads:
        got, diff = spline_map(mesh, *nodes, *q, threads=threads, floor=floor, minuend=img)
    ref = np.maximum(plain, np.float32(floor))
    assert np.array_equal(got, ref)
    assert np.array_equal(diff, cv2.subtract(img, ref, dtype=cv2.CV_32F), equal_nan=True)
    with pytest.raises(ValueError, match="minuend"):
        spline_map(mesh, *nodes, *q, minuend=img[:-1])


@pytest.mark.parametrize("threads_n", [1, 2])
def test_the_maps_lowest_value_from_its_pass_is_its_minimum(threads_n):
    """The smallest value the spline's pass reports equals ``map.min()`` (float32, NaN where a mesh value is NaN),
    with and without the floor, on one and two threads; and the background mesh's rms map and lowest, on the
    spline's every-pixel path and the 8 px grid's (a frame above 4 Mpx), equal its map and ``map.min()``."""
    from stellarframe.measure.background import background_mesh
    from stellarframe.measure.kernel_threads import kernel_threads

    rng = np.random.default_rng(8)
    ny, nx, box = 5, 7, 32.0
    cy = (np.arange(ny) + 0.5) * box - 0.5
    cx = (np.arange(nx) + 0.5) * box - 0.5
    nodes = ((cy[0], box, natural_curvature(ny, box)), (cx[0], box, natural_curvature(nx, box)))
    q = (np.arange(int(ny * box), dtype=float), np.arange(int(nx * box), dtype=float))
    mesh = 10.0 + 3.0 * rng.normal(size=(ny, nx))
    with kernel_threads(threads_n) as threads:
        for floor in (None, float(np.quantile(spline_map(mesh, *nodes, *q), 0.2))):
            got, low = spline_map(mesh, *nodes, *q, threads=threads, floor=floor, lowest=True)
            assert low.dtype == np.float32 and low == got.min()
        bad = mesh.copy()
        bad[2, 3] = np.nan
        got, low = spline_map(bad, *nodes, *q, threads=threads, lowest=True)
        assert np.isnan(low) and np.isnan(got.min())
        for shape in ((300, 500), (2100, 2100)):  # every pixel; the 8 px grid resampled (above 4 Mpx)
            img = rng.poisson(40.0, shape).astype(np.uint16)
            m = background_mesh(img, threads=threads)
            rms, low = m.rms_map_and_lowest(threads)
            assert np.array_equal(rms, m.rms_map(threads)) and low == rms.min() and low.dtype == np.float32
