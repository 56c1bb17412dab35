"""Stellar-camera attitude by iterated weighted least squares (Qian eqs. 1-4).

Observation equations (Qian eq. 1 in the canonical frame, DESIGN.md): for a star of apparent unit
direction ``s`` (ICRS axes), ``X = R_cam_from_icrs s`` and the ideal (undistorted) film coordinates
are ``x = f X/Z``, ``y = f Y/Z`` (Qian's x, y; mm). Linearised (eq. 2) ``B Delta - L = V`` with
weight ``P``, normal equations (eq. 3) and ``Q = (B^T P B)^-1``, ``m_i = sqrt(Q_ii) m0`` (eq. 4).

The unknowns are a small rotation vector ``dtheta`` (camera axes) applied as
``R <- exp([dtheta]x) R``: this parameterisation has no singularity at the pole (at delta0 -> 90
deg alpha0 and kappa0 couple, but the rotation does not care). The covariance is converted to
(alpha0, delta0, kappa0) with the Jacobian of the Euler angles at the solution.

Weights: ``P_i = sigma_ref^2 Sigma_i^-1`` with ``Sigma_i`` the 2 x 2 covariance of star i's
film coordinates (centroid covariance through the undistortion, plus the catalogue position error
projected onto the film) and ``sigma_ref`` the rms of the stated sigmas, so ``m0`` (a posteriori,
um) is comparable with the centroid errors and ``chi2 = V^T Sigma^-1 V`` follows chi^2(2n - 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from ..scenes.errors import StellarframeInputError
from ..scenes.rotations import attitude_from_R_cam_from_icrs, rotvec_matrix

__all__ = ["AttitudeSolution", "solve_attitude", "euler_jacobian", "AttitudeError", "ARCSEC_PER_RAD"]

ARCSEC_PER_RAD = 180.0 / np.pi * 3600.0


class AttitudeError(StellarframeInputError):
    """The stars given cannot determine an attitude (too few, collinear, rank deficient)."""


@dataclass(frozen=True)
class AttitudeSolution:
    """Result of :func:`solve_attitude`.

    Attributes
    ----------
    R_cam_from_icrs : ndarray (3, 3)
    ra_rad, dec_rad, swing_rad : float
        Qian's alpha0, delta0, kappa0.
    cov_euler_rad2 : ndarray (3, 3)
        A-posteriori covariance of (alpha0, delta0, kappa0), Q m0^2 (Qian eq. 4).
    cov_euler_apriori_rad2 : ndarray (3, 3)
        The same with the stated centroid sigmas (m0 = sigma_ref).
    cov_rotvec_rad2 : ndarray (3, 3)
        A-posteriori covariance of the rotation vector, camera axes.
    m0_um : float
        A-posteriori standard error of unit weight, um.
    sigma_ref_um : float
        A-priori standard error of unit weight (rms of the stated sigmas), um.
    n_stars, redundancy : int
    chi2, chi2_pvalue : float
        ``V^T Sigma^-1 V`` and its upper-tail probability under chi^2(redundancy).
    residuals_um : ndarray (n, 2)
        Observed minus computed film coordinates (x, y of Qian), um.
    iterations : int
    """

    R_cam_from_icrs: np.ndarray
    ra_rad: float
    dec_rad: float
    swing_rad: float
    cov_euler_rad2: np.ndarray
    cov_euler_apriori_rad2: np.ndarray
    cov_rotvec_rad2: np.ndarray
    m0_um: float
    sigma_ref_um: float
    n_stars: int
    redundancy: int
    chi2: float
    chi2_pvalue: float
    residuals_um: np.ndarray
    iterations: int
    notes: list = field(default_factory=list)

    @property
    def sigma_arcsec(self) -> dict:
        s = np.sqrt(np.diag(self.cov_euler_rad2)) * ARCSEC_PER_RAD
        return {"ra": float(s[0]), "dec": float(s[1]), "swing": float(s[2]),
                "ra_cosdec": float(s[0] * np.cos(self.dec_rad))}


def euler_jacobian(R_cam_from_icrs: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """d(alpha0, delta0, kappa0) / d(rotation vector in camera axes), (3, 3), central differences."""
    J = np.zeros((3, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        a1 = np.array(attitude_from_R_cam_from_icrs(rotvec_matrix(e) @ R_cam_from_icrs))
        a0 = np.array(attitude_from_R_cam_from_icrs(rotvec_matrix(-e) @ R_cam_from_icrs))
        d = a1 - a0
        d[[0, 2]] = (d[[0, 2]] + np.pi) % (2 * np.pi) - np.pi
        J[:, k] = d / (2 * h)
    return J


def _project(R, s, f_mm):
    X = s @ R.T
    return X, f_mm * X[:, 0] / X[:, 2], f_mm * X[:, 1] / X[:, 2]


def _design(X, f_mm):
    """d(x, y)/d(dtheta) for x = f X/Z, y = f Y/Z, X' = X + dtheta x X: shape (n, 2, 3)."""
    Xc, Yc, Zc = X[:, 0], X[:, 1], X[:, 2]
    dproj = np.zeros((len(X), 2, 3))
    dproj[:, 0, 0] = f_mm / Zc
    dproj[:, 0, 2] = -f_mm * Xc / Zc**2
    dproj[:, 1, 1] = f_mm / Zc
    dproj[:, 1, 2] = -f_mm * Yc / Zc**2
    # d(dtheta x X)/d(dtheta) = -[X]x
    Xx = np.zeros((len(X), 3, 3))
    Xx[:, 0, 1], Xx[:, 0, 2] = -Zc, Yc
    Xx[:, 1, 0], Xx[:, 1, 2] = Zc, -Xc
    Xx[:, 2, 0], Xx[:, 2, 1] = -Yc, Xc
    return dproj @ (-Xx)


def solve_attitude(directions_icrs, x_mm, y_mm, cov_mm2, f_mm: float, R0: np.ndarray, *,
                   max_iter: int = 20, tol_rad: float = 1e-13) -> AttitudeSolution:
    """Solve the attitude from identified stars.

    Parameters
    ----------
    directions_icrs : ndarray (n, 3)
        Apparent unit directions of the stars (corrected catalogue places), ICRS axes.
    x_mm, y_mm : ndarray (n,)
        Measured ideal film coordinates in Qian's frame (x = (u - cx) pitch, y = (v - cy) pitch
        after undistortion), mm.
    cov_mm2 : ndarray (n, 2, 2)
        Covariance of (x, y), mm^2.
    f_mm : float
        Principal distance.
    R0 : ndarray (3, 3)
        Approximate R_cam_from_icrs (a few degrees off is fine).
    """
    s = np.asarray(directions_icrs, float)
    x = np.asarray(x_mm, float)
    y = np.asarray(y_mm, float)
    n = len(s)
    if n < 2:
        raise AttitudeError(f"an attitude needs at least 2 identified stars, got {n}")
    C = np.asarray(cov_mm2, float)
    if C.shape != (n, 2, 2) or not np.all(np.isfinite(C)):
        raise AttitudeError("each star needs a finite 2 x 2 covariance")
    W = np.linalg.inv(C)
    # Directions that are all parallel (one star measured n times, or antipodes) leave the rotation
    # about that direction free. (Stars along one image line are not degenerate under perspective.)
    sv = np.linalg.svd(s, compute_uv=False)
    if sv[1] < 1e-9 * sv[0]:
        raise AttitudeError(f"the {n} star directions are collinear (all along one line through the "
                            "origin): the rotation about it is undetermined")
    R = np.array(R0, float)
    it = 0
    for it in range(1, max_iter + 1):
        X, xc, yc = _project(R, s, f_mm)
        if np.any(X[:, 2] <= 0):
            raise AttitudeError("a star lies behind the camera for the approximate attitude")
        r = np.stack([x - xc, y - yc], 1)
        A = _design(X, f_mm)
        N = np.einsum("nki,nkl,nlj->ij", A, W, A)
        b = np.einsum("nki,nkl,nl->i", A, W, r)
        ev = np.linalg.eigvalsh(N)
        if ev[0] <= 1e-12 * ev[-1]:
            raise AttitudeError(f"rank-deficient geometry ({n} stars): the normal matrix has condition "
                                f"{ev[-1] / max(ev[0], 1e-300):.2g}")
        dtheta = np.linalg.solve(N, b)
        R = rotvec_matrix(dtheta) @ R
        if np.linalg.norm(dtheta) < tol_rad:
            break
    X, xc, yc = _project(R, s, f_mm)
    A = _design(X, f_mm)
    N = np.einsum("nki,nkl,nlj->ij", A, W, A)
    r = np.stack([x - xc, y - yc], 1)
    chi2 = float(np.einsum("nk,nkl,nl->", r, W, r))
    red = 2 * n - 3
    Ninv = np.linalg.inv(N)
    sigma_ref_mm = float(np.sqrt(np.mean(np.trace(C, axis1=1, axis2=2) / 2)))
    vf = chi2 / red  # a-posteriori variance factor (red >= 1 since n >= 2)
    cov_rv = Ninv * vf
    J = euler_jacobian(R)
    alpha, delta, kappa = attitude_from_R_cam_from_icrs(R)
    notes = []
    if red < 3:
        notes.append(f"redundancy {red}: m0 and the chi-square test rest on very few degrees of freedom")
    return AttitudeSolution(
        R_cam_from_icrs=R, ra_rad=alpha, dec_rad=delta, swing_rad=kappa,
        cov_euler_rad2=J @ cov_rv @ J.T, cov_euler_apriori_rad2=J @ Ninv @ J.T, cov_rotvec_rad2=cov_rv,
        m0_um=float(sigma_ref_mm * np.sqrt(vf) * 1e3), sigma_ref_um=sigma_ref_mm * 1e3, n_stars=n,
        redundancy=red, chi2=chi2, chi2_pvalue=float(stats.chi2.sf(chi2, red)),
        residuals_um=r * 1e3, iterations=it, notes=notes)
