"""The background mesh's bicubic spline, evaluated piece by piece in compiled code (measure/background.py).

SExtractor's background map is a natural bicubic spline through the box centres (zero curvature at the end nodes,
extrapolated by the end pieces to the image's edges). A spline is linear in its node values and the bicubic one is
the tensor product of two 1-D splines, so the map is ``B_y @ mesh @ B_x^T`` with dense basis matrices; that product
costs H W nx multiply-adds (a 1.2 Mpx frame's 15 x 20 mesh: 25 M, ~2 ms a map on this machine). Piece by piece a
1-D natural spline on uniform nodes x_j = x_0 + j h is, for t = (x - x_j) / h in its piece j,

    S(x) = (1 - t) y_j + t y_{j+1} + h^2 / 6 [((1 - t)^3 - (1 - t)) M_j + (t^3 - t) M_{j+1}],

with M the second derivatives at the nodes, ``M = K y`` (:func:`natural_curvature`). Along x for each mesh row, then
along y for each column: 4 multiply-adds a pixel. Written by hand because SciPy's 2-D interpolating splines
(``RectBivariateSpline``) have other end conditions than SExtractor's natural ones and its ``CubicSpline`` is 1-D;
tests/measure/test_mesh_spline.py checks the map against the product of ``CubicSpline`` bases.

Two nodes: the interpolation is linear between them and constant beyond them (``np.interp``'s, as the mesh had it).
"""

from __future__ import annotations

import numba
import numpy as np

from .kernel_threads import KernelThreads, part_range, run_parts

__all__ = ["natural_curvature", "spline_map"]


def natural_curvature(n: int, h: float) -> np.ndarray:
    """The natural cubic spline's second derivatives at n uniform nodes of spacing ``h`` per unit of each node's
    value: (n, n), ``M = K y``; zero rows at the ends (the natural condition) and for n < 3.

    The interior rows solve the spline's continuity equations ``M_{j-1} + 4 M_j + M_{j+1} = 6 (y_{j-1} - 2 y_j +
    y_{j+1}) / h^2``."""
    K = np.zeros((n, n))
    if n < 3:
        return K
    m = n - 2
    # the tridiagonal system and the second differences set by index (np.diag's three matrices and a Python loop
    # were half of the 50 us a call)
    j = np.arange(m)
    A = np.zeros((m, m))
    A[j, j] = 4.0
    A[j[:-1], j[:-1] + 1] = 1.0
    A[j[:-1] + 1, j[:-1]] = 1.0
    D = np.zeros((m, n))
    D[j, j], D[j, j + 1], D[j, j + 2] = 1.0, -2.0, 1.0
    K[1:-1] = np.linalg.solve(A, D * (6.0 / (h * h)))
    return K


@numba.njit(cache=True, nogil=True)
def _pieces(q, x0, h, n, clamp):
    """Each query's piece j (len(q),) and its four weights (len(q), 4) on y_j, y_{j+1}, M_j, M_{j+1}."""
    j = np.empty(q.size, np.int64)
    w = np.empty((q.size, 4))
    for k in range(q.size):
        u = (q[k] - x0) / h
        jj = int(np.floor(u))
        jj = min(max(jj, 0), n - 2)
        t = u - jj
        if clamp:
            t = min(max(t, 0.0), 1.0)
        s = 1.0 - t
        j[k] = jj
        w[k, 0], w[k, 1] = s, t
        w[k, 2], w[k, 3] = h * h / 6.0 * (s * s * s - s), h * h / 6.0 * (t * t * t - t)
    return j, w


@numba.njit(cache=True, nogil=True)
def _map(mesh, Ky, Kx, jy, wy, jx, wx, out, floor, minuend, diff, with_diff, want_min):
    # the map's rows for the pieces jy, wy into out (len(jy), len(jx)), raised to ``floor`` where below it (a NaN
    # stays NaN, as np.maximum keeps it); with_diff: also minuend - map into diff, in float32 as OpenCV's
    # subtraction to CV_32F computes it. Every caller forms the mesh's rows along x anew (ny x Wq values, ~1 % of a
    # map). want_min: returns the rows' smallest value (+inf for no rows; the caller has made sure the mesh is
    # finite, so the map is): the detection's threshold floor without a pass of its own over the map
    ny, nx = mesh.shape
    Hq, Wq = jy.size, jx.size
    Mx = mesh @ Kx.T                               # (ny, nx): each mesh row's curvature along x
    T = np.empty((ny, Wq))                         # each mesh row's spline at the query columns
    for i in range(ny):
        for k in range(Wq):
            j = jx[k]
            T[i, k] = (wx[k, 0] * mesh[i, j] + wx[k, 1] * mesh[i, j + 1] + wx[k, 2] * Mx[i, j]
                       + wx[k, 3] * Mx[i, j + 1])
    Ty = Ky @ T                                    # (ny, Wq): the curvature along y of each query column
    lowest = np.float32(np.inf)
    for r in range(Hq):
        j = jy[r]
        a, b, c, d = wy[r, 0], wy[r, 1], wy[r, 2], wy[r, 3]
        for k in range(Wq):
            m = np.float32(a * T[j, k] + b * T[j + 1, k] + c * Ty[j, k] + d * Ty[j + 1, k])
            if m < floor:
                m = floor
            out[r, k] = m
            if with_diff:
                diff[r, k] = np.float32(minuend[r, k]) - m
        if want_min:
            # the row just written, while it is in the cache; in the loop above the reduction kept it from being
            # vectorised (the bkg and rms maps took 1.2-1.5 ms instead of 0.5)
            lowest = min(lowest, _finite_min(out[r]))
    return lowest


@numba.njit(cache=True, nogil=True, fastmath=True)
def _finite_min(row):
    # the smallest of finite values: reassociating a minimum changes nothing, and fastmath lets it be vectorised
    # (the caller has ruled out NaN and inf: a finite mesh's map is finite)
    lowest = np.float32(np.inf)
    for k in range(row.size):
        lowest = min(lowest, row[k])
    return lowest


#: a thread's share of a map is at least this many rows
MIN_ROWS_PER_THREAD = 64


def spline_map(mesh: np.ndarray, nodes_y: tuple[float, float, np.ndarray], nodes_x: tuple[float, float, np.ndarray],
               yq: np.ndarray, xq: np.ndarray, threads: KernelThreads | None = None, floor: float | None = None,
               minuend: np.ndarray | None = None, lowest: bool = False):
    """The natural bicubic spline of ``mesh`` (ny, nx), ny and nx >= 2, at the grid ``yq`` x ``xq``.

    Parameters
    ----------
    mesh : ndarray (ny, nx)
        The node values.
    nodes_y, nodes_x : (first node, spacing, curvature operator)
        Each axis's uniform nodes (px) and its :func:`natural_curvature` (n, n).
    yq, xq : ndarray
        The query rows and columns, px.
    threads : KernelThreads, optional
        Bands of the map's rows on these threads.
    floor : float, optional
        Raise the map to this value where it is below it (``np.maximum(map, float32(floor))``), in the same pass.
    minuend : ndarray (len(yq), len(xq)), optional
        An image to subtract the map from in the same pass (``cv2.subtract(minuend, map, dtype=cv2.CV_32F)``): the
        detection's background-subtracted frame without a pass of its own over the frame and the map.

    lowest : bool
        Also return the map's smallest value (float32, ``map.min()``: NaN where the map has one), found in the same
        pass.

    Returns
    -------
    map : ndarray (len(yq), len(xq)), float32
        And ``minuend - map`` (float32) after it where ``minuend`` is given, and the smallest value last where
        ``lowest``.
    """
    m = np.ascontiguousarray(mesh, np.float64)
    (y0, hy, Ky), (x0, hx, Kx) = nodes_y, nodes_x
    ny, nx = m.shape
    jy, wy = _pieces(np.asarray(yq, np.float64), float(y0), float(hy), ny, ny < 3)
    jx, wx = _pieces(np.asarray(xq, np.float64), float(x0), float(hx), nx, nx < 3)
    Ky, Kx = np.ascontiguousarray(Ky), np.ascontiguousarray(Kx)
    out = np.empty((jy.size, jx.size), np.float32)
    raise_to = np.float32(-np.inf if floor is None else floor)
    with_diff = minuend is not None
    if with_diff:
        if minuend.shape != out.shape:
            raise ValueError(f"spline_map: minuend {minuend.shape} is not the map's {out.shape}")
        img = np.ascontiguousarray(minuend)
        diff = np.empty(out.shape, np.float32)
    else:
        img = diff = np.empty((0, 0), np.float32)

    # the smallest value in the pass for a finite mesh and floor (then the map is finite); else NumPy's, NaN included
    in_pass = lowest and bool(np.isfinite(m).all()) and bool(np.isfinite(raise_to) or floor is None)

    def band(k, parts):
        lo, hi = part_range(k, parts, jy.size)
        return _map(m, Ky, Kx, jy[lo:hi], wy[lo:hi], jx, wx, out[lo:hi], raise_to, img[lo:hi] if with_diff else img,
                    diff[lo:hi] if with_diff else diff, with_diff, in_pass)

    parts_lowest = run_parts(threads, band, jy.size, MIN_ROWS_PER_THREAD)
    result = (out, diff) if with_diff else (out,)
    if lowest:
        least = np.float32(min(parts_lowest)) if in_pass else (out.min() if out.size else np.float32(np.inf))
        result = result + (np.float32(least),)
    return result[0] if len(result) == 1 else result
