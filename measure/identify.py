"""Star identification in tracking mode: match detections to catalogue predictions.

Each catalogue star is predicted at a pixel from an approximate attitude; a detection is matched
to the prediction when each is the other's nearest neighbour within ``radius_px`` and no second
prediction lies within ``radius_px`` of the detection (ambiguous pairs are reported, not used).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["Matches", "match_nearest"]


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


def match_nearest(u_det, v_det, u_pred, v_pred, radius_px: float) -> Matches:
    """Mutual-nearest matching of detections to predictions within ``radius_px``."""
    det_xy = np.stack([np.asarray(u_det, float), np.asarray(v_det, float)], 1)
    cat_xy = np.stack([np.asarray(u_pred, float), np.asarray(v_pred, float)], 1)
    nd, nc = len(det_xy), len(cat_xy)
    if nd == 0 or nc == 0:
        e = np.zeros(0, np.int64)
        return Matches(e, e, e, np.arange(nd), np.arange(nc))
    ct = cKDTree(cat_xy)
    dt = cKDTree(det_xy)
    k = min(2, nc)
    dist, idx = ct.query(det_xy, k=k, distance_upper_bound=radius_px)
    if k == 1:
        dist, idx = dist[:, None], idx[:, None]
    dist2, back = dt.query(cat_xy, k=1, distance_upper_bound=radius_px)
    near = np.isfinite(dist[:, 0])
    amb = near & (np.isfinite(dist[:, 1]) if k == 2 else False)
    cand = np.nonzero(near & ~amb)[0]
    ci = idx[cand, 0]
    mutual = back[ci] == cand
    det_i, cat_i = cand[mutual], ci[mutual]
    un_det = np.setdiff1d(np.arange(nd), np.concatenate([det_i, np.nonzero(amb)[0]]))
    un_cat = np.setdiff1d(np.arange(nc), cat_i)
    return Matches(det_i, cat_i, np.nonzero(amb)[0], un_det, un_cat)
