"""Reseau measurement: find the crosses of a register glass on a scan, label them, measure them.

1. Candidates: normalised cross-correlation (``cv2.matchTemplate``, TM_CCOEFF_NORMED) with a dark
   cross of the expected arm and line (from the pitch when not given), local maxima above a
   threshold with non-maximum suppression at half a pitch.
2. Lattice: a RANSAC-style search over the strongest candidates as the lattice origin; from each,
   the affine lattice (two basis vectors + origin) is grown outwards (radius 2, 4, 8, ... pitches),
   refitting by least squares on the candidates that fall within a quarter pitch of a node. The
   origin with the most inliers wins; false marks and marks on confusing ground fall out here.
   (Not ``skimage.measure.ransac``: that fits a model to point correspondences, and here the marks'
   lattice labels are the unknown; once labelled, the lattice is a plain least-squares affine map.)
3. Labels: the integer lattice indices are shifted into rows 0..R-1, columns 0..C-1 so that every
   inlier fits; when several shifts fit (a border row or column not seen), the one that centres
   the lattice on the image is taken and the labelling is reported as ambiguous.
4. Sub-pixel positions: each node's mark is refined by least squares of the pixel-integrated model
   of a cross (two rectangles, exact box overlap per pixel) on a plane background, with the line
   width and arm length estimated once from the strongest marks; the covariance of the fit (scaled
   by the residual variance) gives each mark's sigma. Where the plane fit is not significant
   (textured ground), the ground under the cross is taken from a grey closing of the scan instead.
   Nodes without a lattice-building mark are searched for near their predicted position
   (lattice-guided search): a correlation maximum with at least three dark arms and a significant
   fitted depth.
5. Outliers: marks whose refined position departs from a robust cubic surface through the marks
   (lens and film bend the lattice) by more than 5 robust sigma plus 3 mark sigmas (at least 0.5 px,
   at most a quarter pitch) are flagged; the affine lattice is then refitted on the rest.

Flags (``reseau.csv``): 0 measured, 1 outlier to the lattice, 2 not found (no candidate, or the
fit failed), 4 too close to the image border to measure.
"""

from __future__ import annotations

import math
import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import correlate

from stellarframe.scenes.errors import StellarframeInputError

__all__ = ["ReseauResult", "CrossFit", "measure_reseau", "measure_cross_near", "cross_model", "fit_cross",
           "FLAG_OUTLIER", "FLAG_MISSING",
           "FLAG_EDGE"]

FLAG_OUTLIER, FLAG_MISSING, FLAG_EDGE = 1, 2, 4


def _overlap(a, h, half):
    return np.clip(np.minimum(a + h, half) - np.maximum(a - h, -half), 0.0, None)


def _overlap_slope(a, h, half):
    """d _overlap(a, h, half) / d a: +1 where only the upper end is inside, -1 where only the lower end is,
    0 where both or neither move the overlap (piecewise linear: its derivative almost everywhere)."""
    inside = (np.minimum(a + h, half) - np.maximum(a - h, -half)) > 0.0
    return np.where(inside, (a + h < half).astype(float) - (a - h > -half).astype(float), 0.0)


def _cross_model_centre_slopes(uc: float, vc: float, arm_px: float, half_px: float, U: np.ndarray, V: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray]:
    """d :func:`cross_model` / d uc and d vc, each the shape of U."""
    ax, ay = U - uc, V - vc
    oxa, oxh = _overlap(ax, 0.5, arm_px), _overlap(ax, 0.5, half_px)
    oya, oyh = _overlap(ay, 0.5, arm_px), _overlap(ay, 0.5, half_px)
    sxa, sxh = _overlap_slope(ax, 0.5, arm_px), _overlap_slope(ax, 0.5, half_px)
    sya, syh = _overlap_slope(ay, 0.5, arm_px), _overlap_slope(ay, 0.5, half_px)
    d_ax = sxa * oyh + sxh * oya - sxh * oyh
    d_ay = oxa * syh + oxh * sya - oxh * syh
    return -d_ax, -d_ay


def cross_model(uc: float, vc: float, arm_px: float, half_px: float, U: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Fraction of each pixel (centres U, V; unit square) covered by a cross centred at (uc, vc)
    with arms of length ``arm_px`` and lines of half-width ``half_px``."""
    ax, ay = U - uc, V - vc
    return (_overlap(ax, 0.5, arm_px) * _overlap(ay, 0.5, half_px) + _overlap(ax, 0.5, half_px) * _overlap(ay, 0.5, arm_px)
            - _overlap(ax, 0.5, half_px) * _overlap(ay, 0.5, half_px))


@dataclass(frozen=True)
class CrossFit:
    """One reseau cross fitted by :func:`fit_cross`: centre (px) with its sigmas (from the fit
    covariance scaled by the residual variance), line depth (fraction of the light stopped), the arm
    length and line half-width used or fitted (px), whether the fit is usable, and the depth's SNR."""

    u_px: float
    v_px: float
    sigma_u_px: float
    sigma_v_px: float
    depth: float
    arm_px: float
    half_px: float
    ok: bool
    depth_snr: float


_NO_FIT = CrossFit(math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, False, 0.0)


#: residual lags (px) over which the cross fit's covariance sums the residuals' correlation
CORRELATION_LAG_PX = 8


def _sandwich_covariance(J: np.ndarray, res: np.ndarray, shape: tuple, lag_px: int = CORRELATION_LAG_PX) -> np.ndarray:
    """Covariance of a least-squares fit whose residuals are spatially correlated (ground texture that the
    model's background cannot follow, film grain blurred by the scan): the sandwich
    ``B (sum_l w_l C(l) M(l)) B`` with ``B = (J^T J)^-1``, ``C(l)`` the residuals' autocovariance at lag l,
    ``M(l) = sum_p J(p) J(p + l)^T`` and Bartlett weights ``w_l`` over lags up to ``lag_px`` (the spatial
    form of Newey and West's estimator; with white residuals it is the usual ``s^2 (J^T J)^-1``, scaled by
    n / (n - p) for the parameters fitted). The residuals of correlated errors lose more to the fit than white
    ones, about p of the field's ``n_eff = n / sum_l w_l rho(l)`` independent pixels (``rho`` the residuals'
    autocorrelation), so the scale is ``n_eff / (n_eff - p)``: on 1,200 crosses over textured ground rendered as
    the mission renders them, sum(e^2) / sum(sigma^2) 1.12 where ``n / (n - p)`` gave 1.26 (docs/mission.md "The
    photogrammetric share without its drawn parts"). Why by hand: no library computes it on an image grid.

    The sum over lags is one correlation per parameter: ``sum_l K(l) M_ab(l) = sum_p J_a(p) (J_b * K)(p)``
    with the kernel ``K(l) = w_l C(l)`` and both the autocovariance and ``J_b * K`` correlations of the
    zero-padded grids (SciPy's ``correlate``: exactly the pairs of pixels that overlap at each lag)."""
    n, p = J.shape
    H, W = shape
    L = int(lag_px)
    R = res.reshape(H, W)
    Ji = J.T.reshape(p, H, W)
    B = np.linalg.inv(J.T @ J)
    auto = correlate(R, R, mode="full")  # (2H - 1, 2W - 1): lag (0, 0) at (H - 1, W - 1)
    C = np.zeros((2 * L + 1, 2 * L + 1))
    ly, lx = min(L, H - 1), min(L, W - 1)  # lags beyond the grid have no pairs
    C[L - ly:L + ly + 1, L - lx:L + lx + 1] = auto[H - 1 - ly:H + ly, W - 1 - lx:W + lx] / n
    bartlett = 1.0 - np.abs(np.arange(-L, L + 1)) / (L + 1)
    K = np.outer(bartlett, bartlett) * C
    JK = np.stack([correlate(Ji[b], K, mode="same") for b in range(p)])
    meat = np.einsum("aij,bij->ab", Ji, JK)
    meat = 0.5 * (meat + meat.T)
    # the residuals lack what the fitted parameters absorbed: about p of the n_eff independent pixels a correlated
    # field holds (n_eff = n / sum_l w_l rho(l), the effective number of the window's pixels; white residuals: n),
    # so the meat is scaled by n_eff / (n_eff - p) (the n / (n - p) of white noise)
    n_eff = n / max(float(K.sum()) / max(float(C[L, L]), 1e-300), 1.0)
    return B @ meat @ B * n_eff / max(n_eff - p, 1.0)


def fit_cross(img: np.ndarray, u0: float, v0: float, arm_px: float, half_px: float, *, free_shape: bool = False,
              background: np.ndarray | None = None) -> CrossFit:
    """Least-squares centre of a dark cross near (u0, v0), a :class:`CrossFit`.

    ``free_shape`` also fits arm and half-width.
    ``background``: an image of the ground without the cross (a grey closing of the scan); the model
    is then ``gain * background * (1 - depth * coverage)``, which follows textured ground that a
    plane cannot, instead of a plane.
    """
    R = int(math.ceil(arm_px)) + 3
    iu, iv = int(round(u0)), int(round(v0))
    H, W = img.shape
    if iu - R < 0 or iv - R < 0 or iu + R >= W or iv + R >= H:
        return _NO_FIT
    V, U = np.mgrid[iv - R:iv + R + 1, iu - R:iu + R + 1].astype(float)
    sub = img[iv - R:iv + R + 1, iu - R:iu + R + 1].astype(float)
    b = float(np.median(sub))
    scale = max(b, 1e-6)

    bsub = None if background is None else background[iv - R:iv + R + 1, iu - R:iu + R + 1].astype(float)

    def model(p):
        uc, vc, depth, b0, bu, bv = p[:6]
        arm, half = (p[6], p[7]) if free_shape else (arm_px, half_px)
        if bsub is None:
            bg = b0 + bu * (U - iu) + bv * (V - iv)
        else:
            bg = bsub * (b0 / b) * (1.0 + bu * (U - iu) / b + bv * (V - iv) / b)
        return bg * (1.0 - depth * cross_model(uc, vc, arm, half, U, V))

    def jacobian(p):
        # the fixed-shape model's derivatives (the residuals' Jacobian, divided by ``scale`` as they are); a free
        # shape falls back to finite differences
        uc, vc, depth, b0, bu, bv = p[:6]
        cov = cross_model(uc, vc, arm_px, half_px, U, V)
        du, dv = _cross_model_centre_slopes(uc, vc, arm_px, half_px, U, V)
        trans = 1.0 - depth * cov
        if bsub is None:
            bg = b0 + bu * (U - iu) + bv * (V - iv)
            dbg = (np.ones_like(U), U - iu, V - iv)
        else:
            tilt = 1.0 + bu * (U - iu) / b + bv * (V - iv) / b
            bg = bsub * (b0 / b) * tilt
            dbg = (bsub / b * tilt, bsub * (b0 / b) * (U - iu) / b, bsub * (b0 / b) * (V - iv) / b)
        cols = [-bg * depth * du, -bg * depth * dv, -bg * cov, dbg[0] * trans, dbg[1] * trans, dbg[2] * trans]
        return np.stack([c.ravel() for c in cols], axis=1) / scale

    p0 = [u0, v0, 0.5, b, 0.0, 0.0] + ([arm_px, half_px] if free_shape else [])
    lo = [u0 - 3, v0 - 3, -0.5, -np.inf, -np.inf, -np.inf] + ([0.5 * arm_px, 0.1] if free_shape else [])
    hi = [u0 + 3, v0 + 3, 1.5, np.inf, np.inf, np.inf] + ([2.0 * arm_px, max(3.0, 3 * half_px)] if free_shape else [])
    p0 = np.clip(p0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    try:
        r = least_squares(lambda p: (model(p) - sub).ravel() / scale, p0, bounds=(lo, hi),
                          jac="2-point" if free_shape else jacobian,
                          x_scale=[0.1, 0.1, 0.1, b, b * 1e-3 + 1e-9, b * 1e-3 + 1e-9] + ([0.5, 0.1] if free_shape else []))
    except ValueError:
        return _NO_FIT
    J = r.jac
    dof = max(J.shape[0] - J.shape[1], 1)
    s2 = float(np.sum(r.fun**2)) / dof
    try:
        cov_white = np.linalg.inv(J.T @ J) * s2
        # the centre's sigmas count the residuals' correlation; the line's detection (its depth's SNR, which
        # picks the background model and accepts the mark) stays the white-noise test it was tuned as
        cov = _sandwich_covariance(J, r.fun, sub.shape)
    except np.linalg.LinAlgError:
        return _NO_FIT
    su, sv = math.sqrt(max(cov[0, 0], 0)), math.sqrt(max(cov[1, 1], 0))
    uc, vc, depth = r.x[:3]
    arm, half = (r.x[6], r.x[7]) if free_shape else (arm_px, half_px)
    ok = bool(r.success) and depth > 0.05 and abs(uc - u0) < 2.5 and abs(vc - v0) < 2.5
    snr = float(depth / math.sqrt(max(cov_white[2, 2], 1e-30)))
    return CrossFit(float(uc), float(vc), su, sv, float(depth), float(arm), float(half), ok, snr)


def _four_arms(img: np.ndarray, u0: float, v0: float, arm: float, half: float, k_sigma: float = 3.0,
               need: int = 4) -> bool:
    """Is (u0, v0) a cross: are all four arms darker than the ground on both their sides?

    The correlation alone also answers to straight dark edges (film borders, annotation strips)
    and to dark blobs; a cross darkens four arms and leaves the ground beside them alone.
    """
    H, W = img.shape
    a = max(int(round(arm)), 2)
    side = int(math.ceil(half)) + 3
    iu, iv = int(round(u0)), int(round(v0))
    if iu - a - side < 0 or iv - a - side < 0 or iu + a + side >= W or iv + a + side >= H:
        return False
    t = np.arange(2, a + 1)  # along the arm, leaving the centre out
    darks, noise = [], []
    for du, dv in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        uu, vv = iu + du * t, iv + dv * t
        nu, nv = dv, du  # the normal to the arm
        # the darkest of three parallel lines: a candidate may sit a pixel off a 1-px line
        line = np.min([img[vv + nv * o, uu + nu * o] for o in (-1, 0, 1)], axis=0)
        bg = np.concatenate([img[vv + nv * side, uu + nu * side], img[vv - nv * side, uu - nu * side]])
        darks.append(float(np.median(bg) - np.median(line)))
        noise.append(float(np.median(np.abs(bg - np.median(bg)))) * 1.4826 + 1e-3)
    thr = k_sigma * np.array(noise) / math.sqrt(len(t))
    return int(np.sum(np.array(darks) > thr)) >= need


def _template(arm_px: float, half_px: float) -> np.ndarray:
    R = int(math.ceil(arm_px)) + 2
    V, U = np.mgrid[-R:R + 1, -R:R + 1].astype(float)
    return (1.0 - cross_model(0.0, 0.0, arm_px, max(half_px, 0.5), U, V)).astype(np.float32)


@dataclass
class ReseauResult:
    """Measured reseau: one entry per lattice node (row-major), plus the lattice summary."""

    rows: np.ndarray
    cols: np.ndarray
    u_px: np.ndarray
    v_px: np.ndarray
    sigma_px: np.ndarray
    flag: np.ndarray
    affine: np.ndarray          # (2, 3): [u, v] = A @ [col, row, 1]
    summary: dict = field(default_factory=dict)


def _cubic_fit(cols, rows, u, v, ok) -> np.ndarray:
    """Robust (two-pass) cubic polynomial surfaces u(col, row), v(col, row); predictions at all nodes."""
    c = (cols - cols.mean()) / max(np.ptp(cols), 1)
    r = (rows - rows.mean()) / max(np.ptp(rows), 1)
    X = np.stack([c**i * r**j for i in range(4) for j in range(4 - i)], axis=1)
    sel = ok.copy()
    for _ in range(2):
        coef, *_ = np.linalg.lstsq(X[sel], np.c_[u[sel], v[sel]], rcond=None)
        pred = X @ coef
        e = np.hypot(u - pred[:, 0], v - pred[:, 1])
        thr = 5.0 * 1.4826 * float(np.nanmedian(e[sel])) + 1e-6
        sel = ok & (e < thr)
    return pred


def _affine_fit(ij: np.ndarray, uv: np.ndarray) -> np.ndarray:
    X = np.c_[ij, np.ones(len(ij))]
    A, *_ = np.linalg.lstsq(X, uv, rcond=None)
    return A.T


def _grow(cands: np.ndarray, start: int, pitch: float, rot: float, max_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Grow an affine lattice from candidate ``start``; returns (A (2, 3), inlier mask)."""
    c, s = math.cos(rot), math.sin(rot)
    A = np.array([[pitch * c, -pitch * s, cands[start, 0]], [pitch * s, pitch * c, cands[start, 1]]])
    d = np.hypot(cands[:, 0] - cands[start, 0], cands[:, 1] - cands[start, 1])
    inl = np.zeros(len(cands), bool)
    for radius in (2.5, 4.5, 8.5, 16.5, 32.5, 1e9):
        near = d <= radius * pitch
        Minv = np.linalg.inv(A[:, :2])
        q = (cands[:, :2] - A[:, 2]) @ Minv.T
        qi = np.round(q)
        res = np.hypot(*((q - qi) @ A[:, :2].T).T)
        inl = near & (res < 0.25 * pitch)
        if inl.sum() < 3:
            return A, inl
        # one candidate per node: keep the best-scoring
        keys = {}
        for k in np.where(inl)[0]:
            key = (qi[k, 0], qi[k, 1])
            if key not in keys or cands[k, 2] > cands[keys[key], 2]:
                keys[key] = k
        sel = np.zeros(len(cands), bool)
        sel[list(keys.values())] = True
        inl = sel
        if inl.sum() >= 3 and len({k[0] for k in keys}) > 1 and len({k[1] for k in keys}) > 1:
            A = _affine_fit(qi[inl], cands[inl, :2])
    return A, inl


def _grey_closing(img: np.ndarray, half: float) -> np.ndarray:
    """The scan's grey closing by a square a little wider than the lines (half-width ``half`` px): the dark lines
    removed, the ground kept."""
    import cv2

    k_close = 2 * int(math.ceil(2 * half)) + 1
    return cv2.morphologyEx(img, cv2.MORPH_CLOSE, np.ones((k_close, k_close), np.uint8))


def _ground_under_lines(img: np.ndarray, half: float, closed: np.ndarray | None = None) -> np.ndarray:
    """The ground under the lines: a grey closing removes the dark lines; a light blur averages the grain
    the closing picked up (a closing is a max-then-min filter: it takes the bright noise). ``closed``: the
    closing (:func:`_grey_closing`), when the caller has it."""
    import cv2

    return cv2.GaussianBlur(_grey_closing(img, half) if closed is None else closed, (0, 0), 1.0)


def _fit_node(img, uu, vv, arm, half, background, min_depth_snr) -> CrossFit:
    """A plane under the cross first (its sigma is honest on grain: normalised errors ~1); on textured
    ground where the plane fit is not significant, the closing background."""
    res = fit_cross(img, uu, vv, arm, half)
    if not (res.ok and res.depth_snr >= min_depth_snr):
        res = fit_cross(img, uu, vv, arm, half, background=background)
    return res


def measure_cross_near(img: np.ndarray, u0: float, v0: float, arm_px: float, half_px: float, *, search_px: int = 3,
                       threshold: float = 0.15, min_depth_snr: float = 8.0) -> CrossFit:
    """One cross near its predicted position (u0, v0) of ``img`` (a window of the scan): the correlation
    maximum of the cross's lines with the scan's black top-hat (its thin dark features) within ``search_px``,
    checked to be a cross (four dark arms), then
    fitted as :func:`measure_reseau` fits every node (plane, else the closing background). A cross not
    found or not significant comes back with ``ok`` False."""
    img = np.asarray(img, dtype=np.float32)
    tpl = _template(arm_px, half_px)
    off = tpl.shape[0] // 2
    closed = _grey_closing(img, half_px)  # once, for the search and for the fit's ground
    ncc = line_correlation(img, tpl, half_px, closed)
    r0, c0 = int(round(v0)) - off - search_px, int(round(u0)) - off - search_px
    win = ncc[max(r0, 0):r0 + 2 * search_px + 1, max(c0, 0):c0 + 2 * search_px + 1]
    if win.size == 0 or float(win.max()) < threshold:
        return _NO_FIT
    wr, wc = np.unravel_index(int(np.argmax(win)), win.shape)
    uu, vv = float(max(c0, 0) + wc + off), float(max(r0, 0) + wr + off)
    if not _four_arms(img, uu, vv, arm_px, half_px, k_sigma=2.0, need=3):
        return _NO_FIT
    res = _fit_node(img, uu, vv, arm_px, half_px, _ground_under_lines(img, half_px, closed), min_depth_snr)
    return res if res.depth_snr >= min_depth_snr else dataclasses.replace(res, ok=False)


def measure_reseau(image: np.ndarray, rows: int, cols: int, pitch_px: float, *, arm_px: float | None = None,
                   line_px: float | None = None, threshold: float = 0.5, guided_threshold: float = 0.15,
                   search_frac: float = 0.06, min_depth_snr: float = 8.0, max_rotation_deg: float = 3.0,
                   name: str = "image") -> ReseauResult:
    """Find, label and measure the ``rows`` x ``cols`` crosses of a reseau of ``pitch_px`` on ``image``
    (dark crosses; a 2-D array).

    ``threshold``: correlation of the marks that establish the lattice; ``guided_threshold``,
    ``search_frac`` (of a pitch) and ``min_depth_snr``: the search at every predicted node after it.
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2:
        raise StellarframeInputError(f"{name}: expected a one-channel image, got shape {img.shape}")
    H, W = img.shape
    if rows < 2 or cols < 2:
        raise StellarframeInputError(f"--rows and --cols must be >= 2, got {rows} x {cols}")
    if not pitch_px > 4:
        raise StellarframeInputError(f"--pitch-px must be > 4 px, got {pitch_px}")
    span_u, span_v = (cols - 1) * pitch_px, (rows - 1) * pitch_px
    if span_u > W * 1.02 or span_v > H * 1.02:
        raise StellarframeInputError(
            f"{name}: a {rows} x {cols} reseau at {pitch_px} px spans {span_u:.0f} x {span_v:.0f} px, more than the "
            f"{W} x {H} px image; check --rows (along v), --cols (along u) and --pitch-px")
    arm = arm_px if arm_px is not None else 0.125 * pitch_px
    half = 0.5 * (line_px if line_px is not None else max(1.0, 0.015 * pitch_px))
    tpl = _template(arm, half)
    # the scan's own correlation, not line_correlation's top-hat: on the KH-9 scan the top-hat (its closing sized
    # by the nominal line) found 101 nodes against 107, 30 of the 32 an outside filter found against 31, and lost
    # crosses that lie on the lattice to 0.1-0.2 px; the thresholds here are the scan correlation's
    ncc = cv2_match(img, tpl)
    off = tpl.shape[0] // 2
    # non-maximum suppression at half a pitch
    import cv2

    k = max(3, int(pitch_px * 0.5) | 1)
    dil = cv2.dilate(ncc, np.ones((k, k), np.uint8))
    peaks = np.argwhere((ncc >= dil) & (ncc > threshold))
    if len(peaks) < 4:
        raise StellarframeInputError(f"{name}: no reseau visible (found {len(peaks)} cross-like marks above "
                                     f"correlation {threshold}; expected up to {rows * cols} at {pitch_px} px)")
    cands = np.c_[peaks[:, 1] + off, peaks[:, 0] + off, ncc[peaks[:, 0], peaks[:, 1]]].astype(float)
    order = np.argsort(-cands[:, 2])
    cands = cands[order[: max(6 * rows * cols, 50)]]
    keep = np.array([_four_arms(img, u0, v0, arm, half) for u0, v0, _ in cands], bool)
    cands = cands[keep]
    if len(cands) < 4:
        raise StellarframeInputError(f"{name}: no reseau visible (no mark with four dark arms; expected up to "
                                     f"{rows * cols} crosses at {pitch_px} px)")
    best = None
    rots = np.radians(np.linspace(-max_rotation_deg, max_rotation_deg, 7))
    for start in range(min(len(cands), 12)):
        for rot in rots:
            A, inl = _grow(cands, start, pitch_px, rot, rows * cols)
            if best is None or inl.sum() > best[1].sum():
                best = (A, inl)
        if best[1].sum() >= 0.9 * rows * cols:
            break
    A, inl = best
    if inl.sum() < 6:
        raise StellarframeInputError(f"{name}: no reseau lattice: only {int(inl.sum())} marks line up at {pitch_px} px "
                                     "(expected dark crosses on a regular grid)")
    Minv = np.linalg.inv(A[:, :2])
    q = np.round((cands[inl, :2] - A[:, 2]) @ Minv.T).astype(int)
    ci, ri = q[:, 0], q[:, 1]
    span_c, span_r = ci.max() - ci.min() + 1, ri.max() - ri.min() + 1
    if span_c > cols or span_r > rows:
        raise StellarframeInputError(f"{name}: the marks span {span_r} rows x {span_c} columns, more than the "
                                     f"{rows} x {cols} given")
    # shifts that keep every inlier in range; prefer the one centring the lattice on the image
    options = []
    for dc in range(-ci.min(), cols - ci.max()):
        for dr in range(-ri.min(), rows - ri.max()):
            centre = A @ np.array([(cols - 1) / 2 - dc, (rows - 1) / 2 - dr, 1.0])
            options.append((math.hypot(centre[0] - (W - 1) / 2, centre[1] - (H - 1) / 2), dc, dr))
    options.sort()
    _, dc, dr = options[0]
    ambiguous = len(options) > 1
    # lattice in absolute labels: [u, v] = A' [col, row, 1]
    A_abs = A.copy()
    A_abs[:, 2] = A[:, 2] - A[:, :2] @ np.array([dc, dr], float)
    cols_all, rows_all = np.meshgrid(np.arange(cols), np.arange(rows))
    cols_all, rows_all = cols_all.ravel(), rows_all.ravel()
    pred = (A_abs @ np.c_[cols_all, rows_all, np.ones(rows * cols)].T).T
    n = rows * cols
    u = np.full(n, np.nan)
    v = np.full(n, np.nan)
    sig = np.full(n, np.nan)
    flag = np.full(n, FLAG_MISSING, dtype=int)
    found = {(int(c + dc), int(r + dr)): cands[k, :2] for k, c, r in zip(np.where(inl)[0], ci, ri)}
    # the shape (arm, line) from the strongest marks when not given
    if arm_px is None or line_px is None:
        strong = sorted(found.items(), key=lambda kv: -ncc[int(kv[1][1]) - off, int(kv[1][0]) - off])[:12]
        shapes = []
        for _, (uu, vv) in strong:
            res = fit_cross(img, uu, vv, arm, half, free_shape=True)
            if res.ok:
                shapes.append((res.arm_px, res.half_px))
        if shapes:
            arm, half = (float(x) for x in np.median(np.array(shapes), axis=0))
    background = _ground_under_lines(img, half)
    margin = int(math.ceil(arm)) + 3
    for idx in range(n):
        key = (int(cols_all[idx]), int(rows_all[idx]))
        pu, pv = pred[idx]
        if pu < margin or pv < margin or pu > W - 1 - margin or pv > H - 1 - margin:
            flag[idx] = FLAG_EDGE
            continue
        if key in found:
            uu, vv = found[key]
        else:
            # lattice-guided search: the correlation maximum near the predicted node
            s_px = max(3, int(round(search_frac * pitch_px)))
            r0, c0 = int(round(pv)) - off - s_px, int(round(pu)) - off - s_px
            win = ncc[max(r0, 0):r0 + 2 * s_px + 1, max(c0, 0):c0 + 2 * s_px + 1]
            if win.size == 0 or float(win.max()) < guided_threshold:
                continue
            wr, wc = np.unravel_index(int(np.argmax(win)), win.shape)
            uu, vv = float(max(c0, 0) + wc + off), float(max(r0, 0) + wr + off)
            if not _four_arms(img, uu, vv, arm, half, k_sigma=2.0, need=3):
                continue
        res = _fit_node(img, uu, vv, arm, half, background, min_depth_snr)
        if res.ok and res.depth_snr >= min_depth_snr:
            u[idx], v[idx] = res.u_px, res.v_px
            sig[idx] = math.hypot(res.sigma_u_px, res.sigma_v_px) / math.sqrt(2)
            flag[idx] = 0
    ok = flag == 0
    if ok.sum() >= 6:
        A_abs = _affine_fit(np.c_[cols_all[ok], rows_all[ok]], np.c_[u[ok], v[ok]])
        pred = (A_abs @ np.c_[cols_all, rows_all, np.ones(n)].T).T
        # lens and film distortion bend the lattice smoothly: judge outliers against a cubic
        # surface through the marks (an affine would flag the corners of a distorted frame)
        smooth = _cubic_fit(cols_all, rows_all, u, v, ok) if ok.sum() >= 30 else pred
        res = np.hypot(u - smooth[:, 0], v - smooth[:, 1])
        # film and lens distortion bend the lattice by up to a few px: the robust scatter of the
        # residuals (not the marks' sigmas) sets the outlier bound
        mad = float(np.median(np.abs(res[ok] - np.median(res[ok])))) * 1.4826
        bound = min(max(5.0 * mad + 3.0 * float(np.nanmedian(sig[ok])), 0.5), 0.25 * pitch_px)
        out = ok & (res > np.median(res[ok]) + bound)
        flag[out] = FLAG_OUTLIER
        ok = flag == 0
        A_abs = _affine_fit(np.c_[cols_all[ok], rows_all[ok]], np.c_[u[ok], v[ok]])
        pred = (A_abs @ np.c_[cols_all, rows_all, np.ones(n)].T).T
    resid = np.hypot(u - pred[:, 0], v - pred[:, 1])
    a, b = A_abs[:, 0], A_abs[:, 1]
    inside = flag != FLAG_EDGE
    summary = {
        "rows": rows, "cols": cols, "pitch_px_given": pitch_px,
        "pitch_u_px": float(np.hypot(*a)), "pitch_v_px": float(np.hypot(*b)),
        "pitch_px": float(0.5 * (np.hypot(*a) + np.hypot(*b))),
        "rotation_deg": float(math.degrees(math.atan2(a[1], a[0]))),
        "skew_deg": float(math.degrees(math.acos(np.clip(a @ b / (np.hypot(*a) * np.hypot(*b)), -1, 1))) - 90.0),
        "affine_u_v_from_col_row_1": A_abs.tolist(),
        "affine_residual_rms_px": float(np.sqrt(np.mean(resid[ok] ** 2))) if ok.any() else math.nan,
        "marks_expected": int(n), "marks_in_image": int(inside.sum()), "marks_found": int(ok.sum()),
        "outliers": int((flag == FLAG_OUTLIER).sum()), "missing": int((flag == FLAG_MISSING).sum()),
        "arm_px": float(arm), "line_px": float(2 * half), "labelling": "ambiguous (centred)" if ambiguous else "unique",
        "median_sigma_px": float(np.nanmedian(sig[ok])) if ok.any() else math.nan,
    }
    return ReseauResult(rows_all, cols_all, u, v, sig, flag, A_abs, summary)


def line_correlation(img: np.ndarray, tpl: np.ndarray, half_px: float, closed: np.ndarray | None = None) -> np.ndarray:
    """Normalised cross-correlation map (valid region) of a cross's lines (``1 - tpl``, the template's dark
    lines) with the scan's thin dark features alone: its black top-hat, the grey closing (a square a little wider
    than the lines) minus the scan. On the scan itself a broad dark band of ground across one arm (a field's
    edge) drew the correlation's peak along that arm to the band (7.5 px off on 1 of 1,200 crosses rendered over
    the mission's textured ground, then fitted there as a cross); the top-hat keeps only features narrower than
    the closing. ``closed``: the closing (:func:`_grey_closing`), when the caller has it."""
    lines = (_grey_closing(img, half_px) if closed is None else closed) - img
    return cv2_match(lines, (1.0 - tpl).astype(np.float32))


def cv2_match(img: np.ndarray, tpl: np.ndarray) -> np.ndarray:
    """Normalised cross-correlation map (valid region) of ``tpl`` over ``img``."""
    import cv2

    return cv2.matchTemplate(img, tpl, cv2.TM_CCOEFF_NORMED)
