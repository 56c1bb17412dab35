"""The same stars in two calibration exposures: which they are, and the smooth map between the exposures.

Calibration exposures of one field at nearby pointings (pipeline/psf_calibration.py) see each star at a new
sub-pixel phase. Two of them are related by the pointing change and the change of distortion over a few
pixels, a smooth 2-D polynomial of order :data:`MAP_ORDER` per axis; what a star's two centroids disagree by
beyond that map is their noise and the ePSF's phase-dependent error, which measure/epsf_repeatability.py
(the floor) and measure/epsf_phase.py (the pixel-phase bias) read from it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .centroid import Centroids

__all__ = ["MATCH_PX", "MAP_ORDER", "match_exposures", "map_monomials"]

#: a star's match in the other exposure: within this many px after the median shift (the calibration
#: pointings differ by a few px; stars of a star-tracker field are hundreds of px apart)
MATCH_PX = 3.0
#: the polynomial relating two exposures: the pointing change (a rotation) and the distortion's change
#: over a few px (quadratic for k1, cubic with k2): order 3
MAP_ORDER = 3


def map_monomials(p: np.ndarray) -> np.ndarray:
    """The design matrix (n, terms) of a 2-D polynomial of order MAP_ORDER in normalised coordinates of the
    positions ``p`` (n, 2), px."""
    q = (p - p.mean(axis=0)) / max(float(np.ptp(p, axis=0).max()), 1.0)
    return np.stack([q[:, 0] ** i * q[:, 1] ** j for i in range(MAP_ORDER + 1) for j in range(MAP_ORDER + 1 - i)], 1)


def match_exposures(a: Centroids, b: Centroids, ok_a: np.ndarray, ok_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) of the stars of exposure a found again in b: b's nearest star within MATCH_PX after
    the median shift of nearest neighbours (the pointing change); empty when either has fewer than 4."""
    ia, ib = np.nonzero(ok_a)[0], np.nonzero(ok_b)[0]
    if len(ia) < 4 or len(ib) < 4:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pa = np.c_[a.u_px[ia], a.v_px[ia]]
    pb = np.c_[b.u_px[ib], b.v_px[ib]]
    tree = cKDTree(pb)
    _, k0 = tree.query(pa, k=1)
    d, k = tree.query(pa + np.median(pb[k0] - pa, axis=0), k=1)
    m = d < MATCH_PX
    return ia[m], ib[k[m]]
