"""Star identification in tracking mode: match detections to catalogue predictions.

Each catalogue star is predicted at a pixel from an approximate attitude; a detection is matched
to the prediction when each is the other's nearest neighbour within ``radius_px`` and no second
prediction lies within ``radius_px`` of the detection (ambiguous pairs are reported, not used).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["Matches", "match_nearest", "TrackingResult", "identify_tracking", "FieldIdentification", "identify_field"]


@dataclass(frozen=True)
class Matches:
    """Index pairs: detection ``det[k]`` is catalogue star ``cat[k]``.

    ``ambiguous`` lists detections with two predictions within the radius; ``unmatched_det`` and
    ``unmatched_cat`` the rest.
    """

    det: np.ndarray
    cat: np.ndarray
    ambiguous: np.ndarray
    unmatched_det: np.ndarray
    unmatched_cat: np.ndarray


#: detection x prediction pairs up to which the matching compares every pair directly (a 500 x 500 distance matrix
#: is 2 MB): two k-d trees cost ~0.3 ms to build and query at a real image's 40-700 stars, the direct comparison
#: 20-60 us; beyond it the trees' n log n wins
DIRECT_MATCH_MAX_PAIRS = 250_000


def match_nearest(u_det, v_det, u_pred, v_pred, radius_px: float) -> Matches:
    """Mutual-nearest matching of detections to predictions within ``radius_px`` (strictly less than it, as
    ``cKDTree.query``'s ``distance_upper_bound``)."""
    det_xy = np.stack([np.asarray(u_det, float), np.asarray(v_det, float)], 1)
    cat_xy = np.stack([np.asarray(u_pred, float), np.asarray(v_pred, float)], 1)
    nd, nc = len(det_xy), len(cat_xy)
    if nd == 0 or nc == 0:
        e = np.zeros(0, np.int64)
        return Matches(e, e, e, np.arange(nd), np.arange(nc))
    k = min(2, nc)
    if nd * nc <= DIRECT_MATCH_MAX_PAIRS:
        # the squared distances the trees compare with radius^2, summed in the same order
        dx = det_xy[:, 0, None] - cat_xy[None, :, 0]
        dy = det_xy[:, 1, None] - cat_xy[None, :, 1]
        d2 = dx * dx + dy * dy
        within = d2 < radius_px * radius_px
        first = np.argmin(d2, axis=1)
        near = within[np.arange(nd), first]
        if k == 2:
            two = np.partition(d2, 1, axis=1)[:, 1]
            amb = near & (two < radius_px * radius_px)
        else:
            amb = np.zeros(nd, bool)
        idx0 = first
        nearest_det = np.argmin(d2, axis=0)
        back = np.where(within[nearest_det, np.arange(nc)], nearest_det, nd)
    else:
        ct = cKDTree(cat_xy)
        dt = cKDTree(det_xy)
        dist, idx = ct.query(det_xy, k=k, distance_upper_bound=radius_px)
        if k == 1:
            dist, idx = dist[:, None], idx[:, None]
        _, back = dt.query(cat_xy, k=1, distance_upper_bound=radius_px)
        near = np.isfinite(dist[:, 0])
        amb = near & (np.isfinite(dist[:, 1]) if k == 2 else False)
        idx0 = idx[:, 0]
    cand = np.nonzero(near & ~amb)[0]
    ci = idx0[cand]
    mutual = back[ci] == cand
    det_i, cat_i = cand[mutual], ci[mutual]
    ambiguous = np.nonzero(amb)[0]
    un_det = np.ones(nd, bool)
    un_det[det_i] = False
    un_det[ambiguous] = False
    un_cat = np.ones(nc, bool)
    un_cat[cat_i] = False
    return Matches(det_i, cat_i, ambiguous, np.nonzero(un_det)[0], np.nonzero(un_cat)[0])


@dataclass(frozen=True)
class TrackingResult:
    """Tracking-mode identification: the corrected attitude and the detection <-> star matches."""

    R_cam_from_icrs: np.ndarray
    matches: Matches
    votes: int
    candidates: int


def _triad(b1, b2, r1, r2):
    """Rotations R (m, 3, 3) with R r1 = b1 exactly and R r2 ~ b2 (TRIAD, Black 1964)."""
    def frame(a, b):
        t1 = a / np.linalg.norm(a, axis=-1, keepdims=True)
        t2 = np.cross(a, b)
        t2 /= np.linalg.norm(t2, axis=-1, keepdims=True)
        return np.stack([t1, t2, np.cross(t1, t2)], -1)  # columns

    return frame(b1, b2) @ np.transpose(frame(r1, r2), (0, 2, 1))


def identify_tracking(rays_cam, flux, cat_dirs, R0, *, half_fov_rad: float, tol_rad: float,
                      max_error_rad: float = np.radians(3.0), n_det: int = 25, n_cat: int = 60,
                      cat_mag=None) -> TrackingResult | None:
    """Identify stars from an approximate attitude that may be off by a few degrees.

    Star pairs vote: every pair of the ``n_det`` brightest detections whose angular separation
    matches (within ``tol_rad``) a pair of the ``n_cat`` brightest catalogue stars that the prior
    attitude puts in or near the field proposes the rotation that maps one pair onto the other
    (TRIAD); proposals further than ``max_error_rad`` from ``R0`` are dropped; the proposal under
    which most detections land within ``tol_rad`` of a catalogue star wins. False detections and
    missing stars only cost votes. Returns None when no proposal gets 3 votes.

    Parameters
    ----------
    rays_cam : ndarray (n, 3)
        Unit rays of the detections in the camera frame (undistorted).
    flux : ndarray (n,)
        Detection brightness (to pick the brightest).
    cat_dirs : ndarray (m, 3)
        Unit directions of the catalogue stars near the field (ICRS).
    R0 : ndarray (3, 3)
        Approximate R_cam_from_icrs.
    """
    rays = np.asarray(rays_cam, float)
    cat = np.asarray(cat_dirs, float)
    if len(rays) < 3 or len(cat) < 3:
        return None
    d_sel = np.argsort(-np.asarray(flux, float))[:n_det]
    pc = cat @ R0.T
    near = np.nonzero(pc[:, 2] > np.cos(half_fov_rad + max_error_rad))[0]
    if cat_mag is not None:
        near = near[np.argsort(np.asarray(cat_mag)[near])]
    c_sel = near[:n_cat]
    D, C = rays[d_sel], cat[c_sel]
    i, j = np.triu_indices(len(D), 1)
    k, l = np.triu_indices(len(C), 1)
    ds = np.arccos(np.clip(np.sum(D[i] * D[j], 1), -1, 1))
    cs = np.arccos(np.clip(np.sum(C[k] * C[l], 1), -1, 1))
    order = np.argsort(cs)
    cs_sorted = cs[order]
    lo = np.searchsorted(cs_sorted, ds - tol_rad)
    hi = np.searchsorted(cs_sorted, ds + tol_rad)
    counts = hi - lo
    if counts.sum() == 0:
        return None
    pair_d = np.repeat(np.arange(len(ds)), counts)
    pair_c = order[np.concatenate([np.arange(a, b) for a, b in zip(lo, hi) if b > a])]
    # both assignments of the pair's ends
    bi = np.concatenate([i[pair_d], i[pair_d]]); bj = np.concatenate([j[pair_d], j[pair_d]])
    rk = np.concatenate([k[pair_c], l[pair_c]]); rl = np.concatenate([l[pair_c], k[pair_c]])
    Rs = _triad(D[bi], D[bj], C[rk], C[rl])
    # closeness to the prior: rotation angle of R R0^T
    tr = np.einsum("mij,ij->m", Rs, R0)
    ang = np.arccos(np.clip((tr - 1) / 2, -1, 1))
    keep = ang <= max_error_rad
    if not keep.any():
        return None
    Rs = Rs[keep]
    pred = np.einsum("mij,nj->mni", Rs, C)  # (m, n_cat, 3)
    cosd = np.einsum("ai,mni->man", D, pred)  # (m, n_det, n_cat)
    votes = (cosd.max(axis=2) > np.cos(tol_rad)).sum(axis=1)
    best = int(np.argmax(votes))
    if votes[best] < 3:
        return None
    R = Rs[best]
    f = 1.0 / tol_rad  # a tangent-plane 'pixel' of one tolerance
    for _ in range(3):
        # all detections against all catalogue stars under the current rotation, then the rotation
        # re-estimated from every match (Wahba's problem, scipy's align_vectors)
        pa = cat @ R.T
        ok = pa[:, 2] > 0
        m = match_nearest(rays[:, 0] / rays[:, 2] * f, rays[:, 1] / rays[:, 2] * f,
                          np.where(ok, pa[:, 0] / np.where(ok, pa[:, 2], 1), 1e9) * f,
                          np.where(ok, pa[:, 1] / np.where(ok, pa[:, 2], 1), 1e9) * f, 2.0)
        if len(m.det) < 3:
            break
        from scipy.spatial.transform import Rotation

        rot, _ = Rotation.align_vectors(rays[m.det], cat[m.cat])
        R = rot.as_matrix()
    pa = cat @ R.T
    ok = pa[:, 2] > 0
    m = match_nearest(rays[:, 0] / rays[:, 2] * f, rays[:, 1] / rays[:, 2] * f,
                      np.where(ok, pa[:, 0] / np.where(ok, pa[:, 2], 1), 1e9) * f,
                      np.where(ok, pa[:, 1] / np.where(ok, pa[:, 2], 1), 1e9) * f, 1.0)
    return TrackingResult(R, m, int(votes[best]), int(len(Rs)))


@dataclass(frozen=True)
class FieldIdentification:
    """The stars of a frame identified from its image and an a-priori attitude.

    ``det`` indexes the detections, ``stars`` holds their catalogue stars (same order), ``R_cam_from_icrs``
    the attitude the identification settled on (where the adjustment starts), ``prior_error_rad`` the
    prior's largest angular error it allowed, ``catalogue_stars_in_field`` how many it could have found.
    """

    det: np.ndarray
    stars: object  # StarSet
    R_cam_from_icrs: np.ndarray
    prior_error_rad: float
    catalogue_stars_in_field: int
    votes: int


def identify_field(u_px, v_px, flux, camera, catalog, *, prior_sigma_rad, match_radius_px: float,
                   usable=None) -> FieldIdentification | None:
    """Identify the detections of a frame by tracking from the camera's a-priori attitude.

    Parameters
    ----------
    u_px, v_px, flux : ndarray (n,)
        Measured centroids (OpenCV pixels) and their brightness.
    camera : ForwardModel
        The camera as known: calibrated intrinsics and the **a-priori** attitude (not the truth).
    catalog : Catalog
    prior_sigma_rad : array_like (3,)
        Error of the prior (ra, dec, swing), rad: the search allows a rotation of 5 times its total
        (at least 0.05 deg) and looks for catalogue stars 5 times its largest image displacement outside
        the format.
    match_radius_px : float
        The pair and match tolerance in pixels of angle.
    usable : ndarray of bool (n,), optional
        Detections that may vote (e.g. fitted, unsaturated ones).

    Returns None when the field cannot be identified (fewer than 3 agreeing stars).
    """
    cam = camera.intrinsics
    s_ra, s_dec, s_sw = (float(x) for x in prior_sigma_rad)
    half = cam.half_diagonal_rad()
    s_ra_cos = s_ra * math.cos(math.radians(camera.scene.attitude.dec_deg))
    # the prior's rotation error (the angle identify_tracking bounds) and the largest image displacement
    # it causes (a swing error moves a corner by swing x the half-diagonal), 5 sigmas each
    max_err = max(5.0 * math.sqrt(s_ra_cos**2 + s_dec**2 + s_sw**2), math.radians(0.05))
    margin_px = max(5.0 * math.hypot(math.hypot(s_ra_cos, s_dec), s_sw * half), math.radians(0.05)) * cam.f_px
    wide = camera.field_stars(catalog, margin_px=margin_px)
    u, v = np.asarray(u_px, float), np.asarray(v_px, float)
    ok = np.isfinite(u + v) if usable is None else (np.asarray(usable, bool) & np.isfinite(u + v))
    idx = np.nonzero(ok)[0]
    if len(idx) < 3 or len(wide.stars) < 3:
        return None
    rays = cam.rays(u[idx], v[idx])
    tol = match_radius_px / cam.f_px
    res = identify_tracking(rays, np.asarray(flux, float)[idx], wide.apparent, camera.R_cam_from_icrs,
                            half_fov_rad=half, tol_rad=tol, max_error_rad=max_err, cat_mag=wide.stars.mag)
    if res is None:
        return None
    m = res.matches
    uu, vv, front = cam.project(wide.apparent @ res.R_cam_from_icrs.T)
    n_in = int(np.sum(front & cam.inside(uu, vv)))
    return FieldIdentification(idx[m.det], wide.stars.take(m.cat), res.R_cam_from_icrs, max_err, n_in, res.votes)
