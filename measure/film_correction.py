"""Film-distortion correction from the reseau: scan pixels -> calibrated plate coordinates (mm).

GOPSS 3.2.1.3 names two philosophies; both are here, as maps fitted to the measured reseau marks
(scan pixels) and their calibrated plate coordinates:

- local interpolation from the surrounding marks (the second philosophy, "a reseau spacing of
  1 centimeter is recommended"): ``bilinear`` (the four corners of the point's lattice cell, the
  bilinear map inverted exactly; cells with a missing corner fall back to ``local-affine``) and
  ``local-affine`` (an inverse-distance-weighted affine fit to the k nearest marks);
- a global analytic model (the first, "an 8- to 10-parameter equation"): ``poly8``
  (x' = a0 + a1 u + a2 v + a3 u v, the same for y'), ``poly10`` (poly8 plus u^2 in x' and v^2 in y'),
  ``projective`` (8 parameters) and ``tps`` (a thin-plate spline through every mark: global, but
  local in effect).

Every method is a linear smoother of the calibrated plate values for fixed pixel geometry:
``plate(p) = sum_k h_k(p) plate_k`` (the nonlinear ``projective`` is linearised at its solution).
So the marks' errors propagate exactly (to first order): each mark's plate-equivalent variance is
``sigma_cal^2 + (scale * sigma_px)^2`` (calibration plus measurement), and
``var(plate(p)) = sum_k h_k(p)^2 var_k`` per axis; the point's own measurement sigma adds through the
map's local scale. Missing or flagged marks are left out.

Why these are written here and not taken from ``skimage.transform``: the library's ThinPlateSpline,
Projective and Polynomial transforms give the same corrected coordinates (tests/measure/
test_library_agreement.py: within 1.5 nm for the spline, 1e-7 mm for the others), but not the influence
weights ``h_k(p)`` that the error propagation above needs; poly8 and poly10 are the GOPSS report's 8- and
10-parameter forms, not a full polynomial; the projective map is weighted by each mark's variance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stellarframe.scenes.errors import StellarframeInputError
from stellarframe.scenes.tables import read_csv

__all__ = ["ReseauMarks", "marks_from_measurement", "read_calibration", "correct_points", "METHODS", "Corrected"]

METHODS = ("bilinear", "local-affine", "poly8", "poly10", "projective", "tps")


@dataclass(frozen=True)
class ReseauMarks:
    """Usable reseau marks: lattice labels, measured scan position and sigma, calibrated plate position."""

    rows: np.ndarray
    cols: np.ndarray
    u_px: np.ndarray
    v_px: np.ndarray
    sigma_px: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    sigma_cal_mm: np.ndarray

    def __len__(self):
        return len(self.rows)


def read_calibration(path: str | Path) -> dict:
    """``reseau_calibration.csv`` -> {(row, col): (x_mm, y_mm, sigma_mm)}."""
    p = Path(path)
    t = read_csv(p, what="reseau calibration file", comments=True)
    for k in ("row", "col", "x_mm", "y_mm"):
        if k not in t:
            raise StellarframeInputError(f"{p}: no column '{k}' (expected row, col, x_mm, y_mm[, sigma_um])")
    sig = t.get("sigma_um", ["0"] * len(t["row"]))
    out = {}
    for r, c, x, y, s in zip(t["row"], t["col"], t["x_mm"], t["y_mm"], sig):
        try:
            out[(int(r), int(c))] = (float(x), float(y), float(s) * 1e-3)
        except ValueError:
            raise StellarframeInputError(f"{p}: row {r}, col {c}: not a number") from None
    return out


def marks_from_measurement(rows, cols, u_px, v_px, sigma_px, flag, calibration: dict, *, name: str = "calibration"
                           ) -> ReseauMarks:
    """Join measured marks (flag 0 only) with their calibrated coordinates.

    Every measured mark must have a calibrated position: a calibration file with missing marks
    is an error that names them (a correction must not silently drop marks).
    """
    ok = np.asarray(flag) == 0
    keys = [(int(r), int(c)) for r, c in zip(np.asarray(rows)[ok], np.asarray(cols)[ok])]
    missing = [k for k in keys if k not in calibration]
    if missing:
        shown = ", ".join(f"r{r:02d}c{c:02d}" for r, c in missing[:8])
        raise StellarframeInputError(f"{name}: {len(missing)} measured reseau marks have no calibrated coordinates "
                                     f"({shown}{' ...' if len(missing) > 8 else ''}); the calibration must list every cross")
    cal = np.array([calibration[k] for k in keys]) if keys else np.zeros((0, 3))
    return ReseauMarks(np.asarray(rows)[ok], np.asarray(cols)[ok], np.asarray(u_px, float)[ok], np.asarray(v_px, float)[ok],
                       np.asarray(sigma_px, float)[ok], cal[:, 0], cal[:, 1], cal[:, 2])


@dataclass(frozen=True)
class Corrected:
    """Corrected plate coordinates (mm) of image points and their 1-sigma per axis (mm)."""

    x_mm: np.ndarray
    y_mm: np.ndarray
    sigma_x_mm: np.ndarray
    sigma_y_mm: np.ndarray
    method: str


# ---- the smoothers: each returns H (n_points, n_marks) with plate = H @ plate_marks -----------

def _design_poly(u, v, kind):
    if kind == "affine":
        return np.stack([np.ones_like(u), u, v], axis=-1), np.stack([np.ones_like(u), u, v], axis=-1)
    base = [np.ones_like(u), u, v, u * v]
    if kind == "poly8":
        X = np.stack(base, axis=-1)
        return X, X
    if kind == "poly10":
        return np.stack(base + [u * u], axis=-1), np.stack(base + [v * v], axis=-1)
    raise ValueError(kind)


def _norm(m: ReseauMarks):
    cu, cv = float(np.mean(m.u_px)), float(np.mean(m.v_px))
    s = float(max(np.ptp(m.u_px), np.ptp(m.v_px), 1.0)) / 2
    return cu, cv, s


def _hat_global(m: ReseauMarks, u, v, kind, w):
    cu, cv, s = _norm(m)
    Xx, Xy = _design_poly((m.u_px - cu) / s, (m.v_px - cv) / s, kind)
    Px, Py = _design_poly((u - cu) / s, (v - cv) / s, kind)
    out = []
    for X, P in ((Xx, Px), (Xy, Py)):
        WX = X * w[:, None]
        N = X.T @ WX
        out.append(P @ np.linalg.solve(N, WX.T))  # (n_points, n_marks)
    return out


def _hat_local_affine(m: ReseauMarks, u, v, k: int):
    from scipy.spatial import cKDTree

    tree = cKDTree(np.c_[m.u_px, m.v_px])
    k = min(k, len(m))
    d, idx = tree.query(np.c_[u, v], k=k)
    scale = np.maximum(np.median(d[:, 1:2]) if k > 1 else 1.0, 1e-9)
    w = 1.0 / (d / scale + 1e-3) ** 2
    du = m.u_px[idx] - u[:, None]
    dv = m.v_px[idx] - v[:, None]
    X = np.stack([np.ones_like(du), du / scale, dv / scale], axis=-1)  # (n, k, 3)
    N = np.einsum("nki,nk,nkj->nij", X, w, X)
    # the prediction at the point itself (du = dv = 0) is row [1, 0, 0] of (X'WX)^-1 X'W
    e0 = np.linalg.solve(N, np.broadcast_to(np.array([1.0, 0.0, 0.0]), (len(u), 3))[..., None])[..., 0]
    h = np.einsum("ni,nki,nk->nk", e0, X, w)
    return idx, h


def _hat_bilinear(m: ReseauMarks, u, v):
    """Cell corners and bilinear weights per point; points whose cell lacks a corner get idx -1."""
    lut = {(int(r), int(c)): i for i, (r, c) in enumerate(zip(m.rows, m.cols))}
    # the cell of each point: from a local affine of lattice index vs pixel
    from scipy.spatial import cKDTree

    tree = cKDTree(np.c_[m.u_px, m.v_px])
    k = min(9, len(m))
    _, near = tree.query(np.c_[u, v], k=k)
    n = len(u)
    idx = np.full((n, 4), -1, dtype=int)
    h = np.zeros((n, 4))
    for p in range(n):
        nb = near[p]
        X = np.c_[np.ones(k), m.u_px[nb], m.v_px[nb]]
        cc, *_ = np.linalg.lstsq(X, m.cols[nb].astype(float), rcond=None)
        rr, *_ = np.linalg.lstsq(X, m.rows[nb].astype(float), rcond=None)
        fc = cc @ [1.0, u[p], v[p]]
        fr = rr @ [1.0, u[p], v[p]]
        c0, r0 = int(math.floor(fc)), int(math.floor(fr))
        corners = [(r0, c0), (r0, c0 + 1), (r0 + 1, c0), (r0 + 1, c0 + 1)]
        if not all(cn in lut for cn in corners):
            continue
        q = [lut[cn] for cn in corners]
        P = np.c_[m.u_px[q], m.v_px[q]]
        # invert the bilinear map (s, t) -> P00 (1-s)(1-t) + P01 s (1-t) + P10 (1-s) t + P11 s t
        s, t = fc - c0, fr - r0
        for _ in range(20):
            f = (P[0] * (1 - s) * (1 - t) + P[1] * s * (1 - t) + P[2] * (1 - s) * t + P[3] * s * t) - [u[p], v[p]]
            J = np.c_[(P[1] - P[0]) * (1 - t) + (P[3] - P[2]) * t, (P[2] - P[0]) * (1 - s) + (P[3] - P[1]) * s]
            step = np.linalg.solve(J, f)
            s, t = s - step[0], t - step[1]
            if abs(step).max() < 1e-14:
                break
        idx[p] = q
        h[p] = [(1 - s) * (1 - t), s * (1 - t), (1 - s) * t, s * t]
    return idx, h


def _tps(m: ReseauMarks, u, v):
    """The thin-plate spline's influence matrix (n_points, n_marks): ``plate(p) = H(p) @ plate_marks``.

    The interpolant is skimage.transform.ThinPlateSplineTransform's (the module docstring says why it is
    written out: H is what propagates the marks' errors); coordinates are normalised to the marks' extent
    (the spline is invariant to that, and the system is then well conditioned)."""
    cu, cv, s = _norm(m)
    su, sv = (m.u_px - cu) / s, (m.v_px - cv) / s
    qu, qv = (u - cu) / s, (v - cv) / s

    def phi(r2):
        with np.errstate(divide="ignore", invalid="ignore"):
            out = 0.5 * r2 * np.log(r2)
        return np.nan_to_num(out)

    n = len(m)
    K = phi((su[:, None] - su[None, :]) ** 2 + (sv[:, None] - sv[None, :]) ** 2)
    P = np.c_[np.ones(n), su, sv]
    M = np.zeros((n + 3, n + 3))
    M[:n, :n], M[:n, n:], M[n:, :n] = K, P, P.T
    Minv = np.linalg.inv(M)[:, :n]
    Q = np.c_[phi((qu[:, None] - su[None, :]) ** 2 + (qv[:, None] - sv[None, :]) ** 2), np.ones(len(u)), qu, qv]
    return Q @ Minv  # (n_points, n_marks)


def _homography_and_jacobian(h: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 2) mapped by the homography ``h`` (8,; h_22 = 1) and the derivatives (n, 2, 8)."""
    x, y = pts[:, 0], pts[:, 1]
    den = h[6] * x + h[7] * y + 1.0
    X = (h[0] * x + h[1] * y + h[2]) / den
    Y = (h[3] * x + h[4] * y + h[5]) / den
    J = np.zeros((len(pts), 2, 8))
    J[:, 0, 0], J[:, 0, 1], J[:, 0, 2] = x / den, y / den, 1.0 / den
    J[:, 1, 3], J[:, 1, 4], J[:, 1, 5] = x / den, y / den, 1.0 / den
    J[:, 0, 6], J[:, 0, 7] = -X * x / den, -X * y / den
    J[:, 1, 6], J[:, 1, 7] = -Y * x / den, -Y * y / den
    return np.c_[X, Y], J


def _projective(m: ReseauMarks, u, v, var_mm2):
    """Homography pixel -> plate, weighted by each mark's variance: OpenCV's findHomography starts SciPy's
    Levenberg-Marquardt (``least_squares``, analytic Jacobian); output and its covariance, linearised."""
    import cv2
    from scipy.optimize import least_squares

    cu, cv_, s = _norm(m)
    src = np.c_[(m.u_px - cu) / s, (m.v_px - cv_) / s]
    dst = np.c_[m.x_mm, m.y_mm]
    H, _ = cv2.findHomography(src, dst, 0)
    w = 1.0 / np.sqrt(var_mm2)

    def residual(h):
        return ((_homography_and_jacobian(h, src)[0] - dst) * w[:, None]).ravel()

    def jacobian(h):
        return (_homography_and_jacobian(h, src)[1] * w[:, None, None]).reshape(-1, 8)

    fit = least_squares(residual, H.ravel()[:8] / H[2, 2], jac=jacobian, method="lm", xtol=1e-15, ftol=1e-15,
                        gtol=1e-15)
    C = np.linalg.inv(fit.jac.T @ fit.jac)
    out, Jp = _homography_and_jacobian(fit.x, np.c_[(u - cu) / s, (v - cv_) / s])
    cov = np.einsum("nij,jk,nlk->nil", Jp, C, Jp)
    return out, cov


def correct_points(u_px, v_px, marks: ReseauMarks, method: str = "bilinear", *, sigma_point_px=0.0,
                   k_local: int = 8) -> Corrected:
    """Corrected plate coordinates of image points measured at scan pixels (u, v)."""
    if method not in METHODS:
        raise StellarframeInputError(f"unknown film correction '{method}'; expected one of {', '.join(METHODS)}")
    need = {"bilinear": 4, "local-affine": 3, "poly8": 4, "poly10": 5, "projective": 4, "tps": 3}[method]
    if len(marks) < need:
        raise StellarframeInputError(f"film correction '{method}' needs at least {need} reseau marks, got {len(marks)}")
    u = np.atleast_1d(np.asarray(u_px, float))
    v = np.atleast_1d(np.asarray(v_px, float))
    # the map's local scale (mm per px) from the marks, for the measurement variances
    A = np.linalg.lstsq(np.c_[np.ones(len(marks)), marks.u_px, marks.v_px], np.c_[marks.x_mm, marks.y_mm], rcond=None)[0]
    scale = math.sqrt(abs(np.linalg.det(A[1:, :])))
    var_k = marks.sigma_cal_mm**2 + (scale * np.nan_to_num(marks.sigma_px)) ** 2 + 1e-18
    sp = np.broadcast_to(np.asarray(sigma_point_px, float), u.shape)
    if method in ("poly8", "poly10"):
        Hx, Hy = _hat_global(marks, u, v, method, 1.0 / var_k)
        x, y = Hx @ marks.x_mm, Hy @ marks.y_mm
        vx, vy = (Hx**2) @ var_k, (Hy**2) @ var_k
    elif method == "tps":
        H = _tps(marks, u, v)
        x, y = H @ marks.x_mm, H @ marks.y_mm
        vx = vy = (H**2) @ var_k
    elif method == "projective":
        out, cov = _projective(marks, u, v, var_k)
        x, y, vx, vy = out[:, 0], out[:, 1], cov[:, 0, 0], cov[:, 1, 1]
    else:
        if method == "bilinear":
            idx, h = _hat_bilinear(marks, u, v)
            bad = np.any(idx < 0, axis=1)
            if bad.any():  # a missing corner: the local affine of the nearest marks
                i2, h2 = _hat_local_affine(marks, u[bad], v[bad], k_local)
                idx = idx.astype(int)
                full_idx = np.zeros((len(u), max(4, i2.shape[1])), int)
                full_h = np.zeros_like(full_idx, dtype=float)
                full_idx[~bad, :4], full_h[~bad, :4] = idx[~bad], h[~bad]
                full_idx[bad, :i2.shape[1]], full_h[bad, :i2.shape[1]] = i2, h2
                idx, h = full_idx, full_h
        else:
            idx, h = _hat_local_affine(marks, u, v, k_local)
        x = np.sum(h * marks.x_mm[idx], axis=1)
        y = np.sum(h * marks.y_mm[idx], axis=1)
        vx = vy = np.sum(h**2 * var_k[idx], axis=1)
    sx = np.sqrt(vx + (scale * sp) ** 2)
    sy = np.sqrt(vy + (scale * sp) ** 2)
    return Corrected(np.asarray(x), np.asarray(y), sx, sy, method)
