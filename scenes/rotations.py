"""Rotation conventions (docs/conventions.md "Frames, units, pixels"), written once.

Passive elementary rotations R1, R3 as in Qian et al. and the photogrammetric literature:
``R1(t) = [[1, 0, 0], [0, c, s], [0, -s, c]]``, ``R3(t) = [[c, s, 0], [-s, c, 0], [0, 0, 1]]``.

Stellar camera (Qian eq. 1): ``M = R3(kappa0) R1(90deg - delta0) R3(90deg + alpha0)``;
(U, V, W) = M (A, B, C); Qian's x = -f U/W, y = -f V/W. The canonical camera frame (OpenCV's:
+x right, +y down, +z along the line of sight) is ``R_cam_from_icrs = diag(-1, -1, 1) M``, so that
Qian's (x, y) = ((u - cx), (v - cy)) * pitch.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "R1", "R3", "dR3", "qian_M", "R_cam_from_icrs_qian", "qian_angles", "attitude_from_R_cam_from_icrs",
    "radec_to_unit", "unit_to_radec", "rotvec_matrix", "FLIP_XY", "gopss_R", "gopss_O",
    "gopss_angles",
]

#: diag(-1, -1, 1): a 180-degree turn about the line of sight (Qian's frame -> canonical frame).
FLIP_XY = np.diag([-1.0, -1.0, 1.0])


def R1(t: float) -> np.ndarray:
    """Passive rotation about x by angle ``t`` (rad), shape (3, 3)."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def R3(t: float) -> np.ndarray:
    """Passive rotation about z by angle ``t`` (rad), shape (3, 3)."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def dR3(t: float) -> np.ndarray:
    """Derivative of :func:`R3` with respect to ``t``, shape (3, 3)."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[-s, c, 0.0], [-c, -s, 0.0], [0.0, 0.0, 0.0]])


def gopss_R(omega: float, phi: float, kappa: float) -> np.ndarray:
    """R_j of GOPSS eq. (3.7): R(kappa) R(phi) R(omega), passive, radians."""
    ck, sk = math.cos(kappa), math.sin(kappa)
    cp, sp = math.cos(phi), math.sin(phi)
    co, so = math.cos(omega), math.sin(omega)
    Rk = np.array([[ck, sk, 0], [-sk, ck, 0], [0, 0, 1.0]])
    Rp = np.array([[cp, 0, -sp], [0, 1.0, 0], [sp, 0, cp]])
    Ro = np.array([[1.0, 0, 0], [0, co, so], [0, -so, co]])
    return Rk @ Rp @ Ro


def gopss_angles(R: np.ndarray, near=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The inverse of :func:`gopss_R`: (omega, phi, kappa) of R = R(kappa) R(phi) R(omega) (GOPSS eq. 3.7),
    radians, each taken within pi of ``near`` (the branch an adjustment iterates on); |phi| < pi / 2."""
    phi = math.asin(max(-1.0, min(1.0, float(R[2, 0]))))
    omega = math.atan2(-float(R[2, 1]), float(R[2, 2]))
    kappa = math.atan2(-float(R[1, 0]), float(R[0, 0]))
    near = np.asarray(near, float)
    return near + (np.array([omega, phi, kappa]) - near + math.pi) % (2 * math.pi) - math.pi


def gopss_O(A0: float, phi0: float, lambda0: float) -> np.ndarray:
    """O_j of GOPSS eq. (3.8): Earth-fixed -> local (x along azimuth A0, z up); radians."""
    ca, sa = math.cos(A0), math.sin(A0)
    cf, sf = math.cos(phi0), math.sin(phi0)
    cl, sl = math.cos(lambda0), math.sin(lambda0)
    RA = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1.0]])
    Rf = np.array([[sf, 0, cf], [0, 1.0, 0], [-cf, 0, sf]])
    Rl = np.array([[-cl, -sl, 0], [sl, -cl, 0], [0, 0, 1.0]])
    return RA @ Rf @ Rl


def qian_M(alpha0_rad: float, delta0_rad: float, kappa0_rad: float) -> np.ndarray:
    """Qian eq. (1) rotation ``M = R3(kappa0) R1(90deg - delta0) R3(90deg + alpha0)``, (3, 3)."""
    return R3(kappa0_rad) @ R1(np.pi / 2 - delta0_rad) @ R3(np.pi / 2 + alpha0_rad)


def R_cam_from_icrs_qian(alpha0_rad: float, delta0_rad: float, kappa0_rad: float) -> np.ndarray:
    """Canonical (OpenCV) camera frame from ICRS for a stellar camera's (alpha0, delta0, kappa0)."""
    return FLIP_XY @ qian_M(alpha0_rad, delta0_rad, kappa0_rad)


def qian_angles(R_cam_from_icrs) -> np.ndarray:
    """Invert :func:`R_cam_from_icrs_qian` for one or many rotations: (..., 3, 3) -> (..., 3) of
    (alpha0, delta0, kappa0) in rad, alpha0 in [0, 2 pi).

    The third row of M is the boresight (cos a cos d, sin a cos d, sin d); its third column is
    (sin k cos d, cos k cos d, sin d) (from M = R3(k) R1(90 - d) R3(90 + a)).
    """
    M = FLIP_XY @ np.asarray(R_cam_from_icrs, float)
    b = M[..., 2, :]
    alpha0 = np.arctan2(b[..., 1], b[..., 0]) % (2 * np.pi)
    delta0 = np.arcsin(np.clip(b[..., 2], -1.0, 1.0))
    kappa0 = np.arctan2(M[..., 0, 2], M[..., 1, 2])
    return np.stack([alpha0, delta0, kappa0], axis=-1)


def attitude_from_R_cam_from_icrs(R_cam_from_icrs: np.ndarray) -> tuple[float, float, float]:
    """:func:`qian_angles` of one rotation (3, 3), as three floats (rad)."""
    a, d, k = qian_angles(R_cam_from_icrs)
    return float(a), float(d), float(k)


def radec_to_unit(ra_rad, dec_rad) -> np.ndarray:
    """Unit vectors (A, B, C) = (cos a cos d, sin a cos d, sin d), shape (..., 3)."""
    ra_rad = np.asarray(ra_rad, float)
    dec_rad = np.asarray(dec_rad, float)
    cd = np.cos(dec_rad)
    return np.stack([np.cos(ra_rad) * cd, np.sin(ra_rad) * cd, np.sin(dec_rad)], axis=-1)


def unit_to_radec(p) -> tuple[np.ndarray, np.ndarray]:
    """(ra, dec) in rad of direction vectors ``p`` (..., 3); ra in [0, 2 pi)."""
    p = np.asarray(p, float)
    ra = np.arctan2(p[..., 1], p[..., 0]) % (2 * np.pi)
    dec = np.arctan2(p[..., 2], np.hypot(p[..., 0], p[..., 1]))
    return ra, dec


def rotvec_matrix(theta) -> np.ndarray:
    """Active rotation matrices exp([theta]x) of rotation vectors ``theta`` (3,) or (..., 3), rad
    (Rodrigues' formula, by SciPy's ``Rotation.from_rotvec``): (3, 3) or (..., 3, 3)."""
    from scipy.spatial.transform import Rotation

    theta = np.asarray(theta, float)
    return Rotation.from_rotvec(theta.reshape(-1, 3)).as_matrix().reshape(theta.shape[:-1] + (3, 3))
