"""Predicted attitude precision of a stellar camera, each formula once with its source.

Units: film coordinates, f, d and m0 in the same length unit (mm here); angles returned in rad.
Angles are Qian's alpha0 (right ascension of the boresight, *not* multiplied by cos delta0),
delta0 and kappa0 (swing).

- :func:`classical` — Qian eq. (4): ``Q = (B^T P B)^-1``, ``m_i = sqrt(Q_ii) m0`` for any layout.
- :func:`qian_eq5` — 4 symmetric stars at (+-d, +-d) (Qian Fig. 1).
- :func:`qian_eq6` — 9 stars, a 3 x 3 grid of spacing d (Qian Fig. 1).
- :func:`qian_eq8` — n stars as n/4 concentric squares (Qian Fig. 2); ``kappa_tan_term`` False
  reproduces the paper's table, whose (8) rows omit ``tan^2(delta0) Q22`` in Q33 (docs/conventions.md).
- :func:`qian_eq9` — eq. (8) with f >> d assumed (Qian eq. 9).
- :func:`manual_eq7` — Manual of Photogrammetry, 4th ed. (Qian eq. 7), L the field width.
- :func:`liebe` — Liebe (2002), "Accuracy performance of star trackers - a tutorial", IEEE TAES
  38(2): cross-boresight ``theta_fov sigma_c / (N_px sqrt n)`` and roll
  ``atan(sigma_c / (0.3825 N_px)) / sqrt n``, written here with theta_fov / N_px = pitch / f, so
  cross = m0 / (f sqrt n) and roll = atan(m0 / (0.3825 L)) / sqrt n.
- :func:`quest` — QUEST measurement model (Shuster & Oh 1981, J. Guid. Control 4(1), eq. 69):
  ``P_theta = (sum sigma_i^-2 (I - b_i b_i^T))^-1`` (body axes), sigma_i = m0 / f per star,
  converted to (alpha0, delta0, kappa0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stellarframe.scenes.units import ARCSEC_PER_RAD

from stellarframe.scenes.rotations import R_cam_from_icrs_qian
from .attitude import design_rotvec, euler_jacobian

__all__ = ["Precision", "classical", "qian_eq5", "qian_eq6", "qian_eq8", "qian_eq9", "manual_eq7",
           "liebe", "quest", "layout_grid", "layout_squares"]


#: eq. (4)'s normal matrix counts as singular below this ratio of its extreme eigenvalues
SINGULAR_RCOND = 1e-12


@dataclass(frozen=True)
class Precision:
    """Standard errors (rad) of alpha0, delta0, kappa0."""

    ra: float
    dec: float
    swing: float

    def arcsec(self) -> dict:
        k = ARCSEC_PER_RAD
        return {"ra_arcsec": self.ra * k, "dec_arcsec": self.dec * k, "swing_arcsec": self.swing * k}


def layout_grid(n: int, d: float) -> np.ndarray:
    """sqrt(n) x sqrt(n) grid with corners at (+-d, +-d); (n, 2). n must be a square >= 4."""
    k = int(round(np.sqrt(n)))
    if k * k != n or k < 2:
        raise ValueError(f"the grid layout needs a square number of stars >= 4, got {n}")
    t = np.linspace(-d, d, k)
    xx, yy = np.meshgrid(t, t)
    return np.stack([xx.ravel(), yy.ravel()], 1)


def layout_squares(n: int, d: float) -> np.ndarray:
    """Qian Fig. 2: n/4 concentric squares of half-sizes j d/(n/4), stars at the corners; (n, 2)."""
    if n % 4 or n < 4:
        raise ValueError(f"the squares layout needs a multiple of 4 stars, got {n}")
    m = n // 4
    pts = [(s * j * d / m, t * j * d / m) for j in range(1, m + 1) for s in (-1, 1) for t in (-1, 1)]
    return np.array(pts, float)


def classical(xy, f: float, m0: float, alpha0: float, delta0: float, kappa0: float) -> Precision:
    """Qian eq. (4) for stars at film coordinates ``xy`` (n, 2) in Qian's frame, unit weights."""
    xy = np.asarray(xy, float)
    R = R_cam_from_icrs_qian(alpha0, delta0, kappa0)
    X = np.concatenate([xy / f, np.ones((len(xy), 1))], 1)
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    B = design_rotvec(X, f).reshape(-1, 3)  # d(x, y)/d(rotation vector)
    N = B.T @ B
    # stars at one point (or on one line through the boresight) leave a rotation free: the inverse of the
    # rounding-level eigenvalue would read as a precision of 1e8"
    ev = np.linalg.eigvalsh(N)
    if not ev[0] > SINGULAR_RCOND * ev[-1]:
        raise np.linalg.LinAlgError(f"the star layout does not determine the attitude (normal matrix condition "
                                    f"{ev[-1] / max(ev[0], 1e-300):.2g})")
    Q_rv = np.linalg.inv(N)
    J = euler_jacobian(R)
    Q = J @ Q_rv @ J.T
    s = np.sqrt(np.diag(Q)) * m0
    return Precision(*map(float, s))


def qian_eq5(f: float, d: float, m0: float, delta0: float) -> Precision:
    Q22 = f**2 / (4 * (2 * d**4 + f**4 + 2 * f**2 * d**2))
    Q11 = Q22 / np.cos(delta0) ** 2
    Q33 = 1 / (8 * d**2) + np.tan(delta0) ** 2 * Q22
    return Precision(*(float(np.sqrt(q) * m0) for q in (Q11, Q22, Q33)))


def qian_eq6(f: float, d: float, m0: float, delta0: float) -> Precision:
    Q22 = f**2 / (10 * d**4 + 9 * f**4 + 12 * f**2 * d**2)
    Q11 = Q22 / np.cos(delta0) ** 2
    Q33 = 1 / (12 * d**2) + np.tan(delta0) ** 2 * Q22
    return Precision(*(float(np.sqrt(q) * m0) for q in (Q11, Q22, Q33)))


def qian_eq8(n: int, f: float, d: float, m0: float, delta0: float, *, kappa_tan_term: bool = True) -> Precision:
    Q22 = 15 * n**3 * f**2 / (2 * d**2 * (n + 2) * (n + 4) * ((3 * n**2 + 12 * n - 16) * d**2 + 5 * n**2 * f**2)
                              + 15 * n**4 * f**4)
    Q11 = Q22 / np.cos(delta0) ** 2
    Q33 = 3 * n / (2 * (n + 2) * (n + 4) * d**2) + (np.tan(delta0) ** 2 * Q22 if kappa_tan_term else 0.0)
    return Precision(*(float(np.sqrt(q) * m0) for q in (Q11, Q22, Q33)))


def qian_eq9(n: int, f: float, d: float, m0: float, delta0: float) -> Precision:
    """Eq. (9) replaces Q22 of eq. (8); Q11 and Q33 follow eq. (8)'s form."""
    Q22 = 3 * n / (2 * (n + 2) * (n + 4) * d**2 + 3 * n**2 * f**2)
    Q11 = Q22 / np.cos(delta0) ** 2
    Q33 = 3 * n / (2 * (n + 2) * (n + 4) * d**2) + np.tan(delta0) ** 2 * Q22
    return Precision(*(float(np.sqrt(q) * m0) for q in (Q11, Q22, Q33)))


def manual_eq7(n: int, f: float, L: float, m0: float) -> Precision:
    """Manual of Photogrammetry (Qian eq. 7): delta_q = sqrt2/(2n-3) m_x/f, delta_k = sqrt2/(2n-3) m_x/L."""
    k = np.sqrt(2) / (2 * n - 3)
    return Precision(float(k * m0 / f), float(k * m0 / f), float(k * m0 / L))


def liebe(n: int, f: float, L: float, m0: float, delta0: float) -> Precision:
    """Liebe (2002) cross-boresight and roll errors, mapped to (alpha0, delta0, kappa0)."""
    cross = m0 / (f * np.sqrt(n))
    roll = np.arctan(m0 / (0.3825 * L)) / np.sqrt(n)
    return Precision(float(cross / np.cos(delta0)), float(cross), float(roll))


def quest(xy, f: float, m0: float, alpha0: float, delta0: float, kappa0: float) -> Precision:
    """Shuster & Oh (1981) QUEST covariance for unit vectors of the stars at ``xy``."""
    xy = np.asarray(xy, float)
    b = np.concatenate([xy / f, np.ones((len(xy), 1))], 1)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    sig = m0 / f
    F = sum((np.eye(3) - np.outer(bi, bi)) / sig**2 for bi in b)
    P_rv = np.linalg.inv(F)
    J = euler_jacobian(R_cam_from_icrs_qian(alpha0, delta0, kappa0))
    s = np.sqrt(np.diag(J @ P_rv @ J.T))
    return Precision(*map(float, s))
