"""Stellar-camera attitude by iterated weighted least squares (Qian eqs. 1-4).

Observation equations (Qian eq. 1 in the canonical frame, docs/conventions.md): for a star of apparent unit
direction ``s`` (ICRS axes), ``X = R_cam_from_icrs s`` and the ideal (undistorted) film coordinates
are ``x = x0 + f X/Z``, ``y = y0 + f Y/Z`` (Qian's x, y; mm; x0 = y0 = 0 unless self-calibrated).
Linearised (eq. 2) ``B Delta - L = V`` with weight ``P``, normal equations (eq. 3),
``Q = (B^T P B)^-1`` and ``m_i = sqrt(Q_ii) m0`` (eq. 4).

The attitude unknowns are a small rotation vector ``dtheta`` (camera axes) applied as
``R <- exp([dtheta]x) R``: no singularity at the pole (at delta0 -> 90 deg alpha0 and kappa0 couple,
the rotation does not care). The covariance is converted to (alpha0, delta0, kappa0) with the
analytic Jacobian of the Euler angles (:func:`euler_jacobian`), so it is exact to first order at any
declination short of the pole itself.

Weights: ``P_i = sigma_ref^2 Sigma_i^-1`` with ``Sigma_i`` the 2 x 2 covariance of star i's film
coordinates and ``sigma_ref`` the rms of the stated sigmas, so ``m0`` (a posteriori, um) compares
with the centroid errors and ``chi2 = V^T Sigma^-1 V`` follows chi^2(redundancy) when the stated
covariances are right. Blunders are found by Baarda's data snooping: the w-test on the
decorrelated residuals ``w = v~ / sqrt(r_ii)`` (r_ii the redundancy number), the star with the
largest |w| above the critical value removed and the adjustment repeated.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stellarframe.scenes.catalog import StarSet
from stellarframe.scenes.forward import ForwardModel
from stellarframe.scenes.units import ARCSEC_PER_RAD, RAD_PER_MAS
from scipy import special

from stellarframe.scenes.errors import StellarframeInputError
from stellarframe.scenes.rotations import FLIP_XY, attitude_from_R_cam_from_icrs, rotvec_matrix

__all__ = ["AttitudeSolution", "solve_attitude", "euler_jacobian", "design_rotvec", "AttitudeError",
           "ARCSEC_PER_RAD", "W_CRITICAL_0001", "catalog_covariance_mm2", "attitude_from_pixels"]

#: Baarda's critical value for the w-test at alpha0 = 0.1 % (two-sided normal)
W_CRITICAL_0001 = float(-special.ndtri(0.0005))  # scipy.stats.norm.isf's own formula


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
        The same with the stated centroid sigmas (m0 = sigma_ref): the predicted precision.
    cov_rotvec_rad2 : ndarray (3, 3)
        A-posteriori covariance of the rotation vector, camera axes.
    m0_um, sigma_ref_um : float
        A-posteriori and a-priori standard errors of unit weight, um.
    n_stars, redundancy : int
        Stars used (after blunder removal) and 2 n + constraints - unknowns.
    chi2, chi2_pvalue : float
        ``V^T Sigma^-1 V`` and its upper-tail probability under chi^2(redundancy).
    residuals_um : ndarray (n, 2)
        Observed minus computed film coordinates (Qian's x, y), um, for the stars used.
    used : ndarray[int]
        Indices (into the input) of the stars used; ``rejected`` those removed by the w-test.
    w_max : ndarray (n_input,)
        Largest |w| of each input star's two coordinates in the final adjustment (NaN if rejected).
    calibration : dict or None
        Self-calibrated ``f_mm``, ``x0_mm``, ``y0_mm`` (offsets along Qian's x, y) with their sigmas; with
        the distortion adjusted also ``dk1``, ``dk2`` (corrections to the camera's values), their sigmas and
        the 5 x 5 ``covariance`` of (df, x0, y0, dk1, dk2).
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
    used: np.ndarray
    rejected: np.ndarray
    w_max: np.ndarray
    calibration: dict | None = None
    notes: list = field(default_factory=list)
    #: the part of the a-priori covariance above that the direction parameters' prior errors carry (a ground site's
    #: calibrated pressure and temperature, adjusted as weighted unknowns: adjust/interior_calibration.py), the share
    #: ``J (N^-1 P N^-1) J^T`` of their prior weights P; None: no such parameters
    cov_euler_calibration_rad2: np.ndarray | None = None
    #: the global (overall model) test of Baarda's procedure, on all input stars before data snooping:
    #: chi-square and its p-value (the snooped chi2 above is biased low, having lost its largest residuals)
    chi2_global: float = float("nan")
    chi2_global_pvalue: float = float("nan")

    @property
    def sigma_arcsec(self) -> dict:
        s = np.sqrt(np.diag(self.cov_euler_rad2)) * ARCSEC_PER_RAD
        return {"ra": float(s[0]), "dec": float(s[1]), "swing": float(s[2]),
                "ra_cosdec": float(s[0] * np.cos(self.dec_rad))}

    @property
    def sigma_apriori_arcsec(self) -> dict:
        s = np.sqrt(np.diag(self.cov_euler_apriori_rad2)) * ARCSEC_PER_RAD
        return {"ra": float(s[0]), "dec": float(s[1]), "swing": float(s[2]),
                "ra_cosdec": float(s[0] * np.cos(self.dec_rad))}


def euler_jacobian(R_cam_from_icrs) -> np.ndarray:
    """d(alpha0, delta0, kappa0) / d(rotation vector, camera axes), analytic; (..., 3, 3).

    With ``R' = (I + [t]x) R`` and ``M = diag(-1, -1, 1) R`` (Qian's matrix), ``M' = (I + [t']x) M``
    with ``t' = (-t_x, -t_y, t_z)``. The boresight is M's third row ``b`` (alpha = atan2(b_y, b_x),
    delta = asin b_z) and ``db = -t'_y M[0] + t'_x M[1]``; kappa = atan2(M[0, 2], M[1, 2]) with
    ``dM02 = -t'_z M12 + t'_y M22``, ``dM12 = t'_z M02 - t'_x M22``.
    """
    R = np.asarray(R_cam_from_icrs, float)
    M = FLIP_XY @ R
    m0, m1, b = M[..., 0, :], M[..., 1, :], M[..., 2, :]
    J = np.zeros(R.shape[:-2] + (3, 3))
    # derivatives wrt t' = (tx', ty', tz'); then chain with t' = (-tx, -ty, tz)
    dbx = np.stack([m1[..., 0], -m0[..., 0], np.zeros_like(b[..., 0])], -1)
    dby = np.stack([m1[..., 1], -m0[..., 1], np.zeros_like(b[..., 0])], -1)
    dbz = np.stack([m1[..., 2], -m0[..., 2], np.zeros_like(b[..., 0])], -1)
    # at the pole itself alpha0 and kappa0 are undefined; keep the numbers finite (and huge)
    rho2 = np.maximum(b[..., 0] ** 2 + b[..., 1] ** 2, 1e-300)
    J[..., 0, :] = (b[..., 0, None] * dby - b[..., 1, None] * dbx) / rho2[..., None]
    J[..., 1, :] = dbz / np.sqrt(rho2)[..., None]
    M02, M12, M22 = M[..., 0, 2], M[..., 1, 2], M[..., 2, 2]
    z = np.zeros_like(M02)
    dM02 = np.stack([z, M22, -M12], -1)
    dM12 = np.stack([-M22, z, M02], -1)
    J[..., 2, :] = (M12[..., None] * dM02 - M02[..., None] * dM12) / np.maximum(M02**2 + M12**2, 1e-300)[..., None]
    return J * np.array([-1.0, -1.0, 1.0])


def design_rotvec(X, f_mm) -> np.ndarray:
    """d(x, y)/d(dtheta) for x = f X/Z, y = f Y/Z and X' = X + dtheta x X; X (..., 3) -> (..., 2, 3)."""
    X = np.asarray(X, float)
    Xc, Yc, Zc = X[..., 0], X[..., 1], X[..., 2]
    A = np.empty(X.shape[:-1] + (2, 3))
    # d(fX/Z)/dX . (-[X]x) written out
    A[..., 0, 0] = -f_mm * Xc * Yc / Zc**2
    A[..., 0, 1] = f_mm * (1 + Xc**2 / Zc**2)
    A[..., 0, 2] = -f_mm * Yc / Zc
    A[..., 1, 0] = -f_mm * (1 + Yc**2 / Zc**2)
    A[..., 1, 1] = f_mm * Xc * Yc / Zc**2
    A[..., 1, 2] = f_mm * Xc / Zc
    return A



def _project(R, s, f_mm):
    X = s @ R.T
    return X, f_mm * X[:, 0] / X[:, 2], f_mm * X[:, 1] / X[:, 2]


def _check_inputs(s, x, y, C):
    n = len(s)
    if n < 2:
        raise AttitudeError(f"an attitude needs at least 2 identified stars, got {n}")
    if C.shape != (n, 2, 2) or not np.all(np.isfinite(C)):
        raise AttitudeError("each star needs a finite 2 x 2 covariance")
    if x.shape != (n,) or y.shape != (n,) or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise AttitudeError("each star needs finite film coordinates x, y")
    if np.any(np.linalg.eigvalsh(C)[:, 0] <= 0):
        raise AttitudeError("a star's 2 x 2 covariance is not positive definite")
    # Directions that are all parallel (one star measured n times, or antipodes) leave the rotation
    # about that direction free. (Stars along one image line are not degenerate under perspective.)
    sv = np.linalg.svd(s, compute_uv=False)
    if sv[1] < 1e-9 * sv[0]:
        raise AttitudeError(f"the {n} star directions are collinear (all along one line through the "
                            "origin): the rotation about it is undetermined")


def _adjust(s, x, y, W, f_mm, R, calib, prior, max_iter, tol_rad, G=None, f_column=True):
    """Gauss-Newton on the stars given; returns R, calibration, N, residuals, A, iterations.

    ``G`` (n, 2, 3): d(measured ideal x, y) / d(f, x0, y0) at the stars' pixels (the camera's
    ``interior_jacobian``); the model is then ``x = pinhole(f + df) - G (df, x0, y0)``: a calibration error
    moves the measured coordinates through the undistortion, not only the pinhole. Default: 0 for f and -I
    for the principal point (the plain collinearity equations, x = x0 + f X / Z). ``f_column`` False: the
    calibration's first parameter is not the principal distance (no interior unknowns, only ``G``'s)."""
    n = len(s)
    npar = 3 if calib is None else 3 + len(calib)
    it = 0
    cal = np.zeros(3) if calib is None else np.array(calib, float)  # (df, x0, y0[, dk1, dk2])
    if npar == 6 and G is None:
        G = np.zeros((n, 2, 3))
        G[:, 0, 1] = G[:, 1, 2] = -1.0

    def linearise(R, cal):
        f = f_mm + cal[0] if f_column else f_mm
        X, xc, yc = _project(R, s, f)
        if np.any(X[:, 2] <= 0):
            raise AttitudeError("a star lies behind the camera for the approximate attitude")
        model = np.stack([xc, yc], 1)
        A = np.zeros((n, 2, npar))
        A[:, :, :3] = design_rotvec(X, f)
        if npar > 3:
            model = model - np.einsum("nij,j->ni", G, cal)
            A[:, :, 3:] = -G
            if f_column:
                A[:, 0, 3] += X[:, 0] / X[:, 2]
                A[:, 1, 3] += X[:, 1] / X[:, 2]
        r = np.stack([x, y], 1) - model
        N = np.einsum("nki,nkl,nlj->ij", A, W, A)
        if npar > 3:  # calibration priors as weighted pseudo-observations
            N[3:, 3:] += np.diag(1.0 / np.asarray(prior, float) ** 2)
        return r, A, N

    for it in range(1, max_iter + 1):
        r, A, N = linearise(R, cal)
        b = np.einsum("nki,nkl,nl->i", A, W, r)
        if npar > 3:
            b[3:] += (np.array(calib, float) - cal) / np.asarray(prior, float) ** 2
        # the condition of the normal matrix scaled to a unit diagonal: its unknowns' units (radians, mm, a
        # parameter in sigmas) cannot make a determined geometry look singular
        dn = np.sqrt(np.maximum(np.diag(N), 1e-300))
        ev = np.linalg.eigvalsh(N / np.outer(dn, dn))
        if not ev[0] > 1e-12 * ev[-1]:
            raise AttitudeError(f"rank-deficient geometry ({n} stars): the normal matrix has condition "
                                f"{ev[-1] / max(ev[0], 1e-300):.2g} (scaled to a unit diagonal)")
        step = np.linalg.solve(N, b)
        R = rotvec_matrix(step[:3]) @ R
        if npar > 3:
            cal = cal + step[3:]
        if np.linalg.norm(step[:3]) < tol_rad and (npar == 3 or np.max(np.abs(step[3:])) < 1e-12):
            break
    r, A, N = linearise(R, cal)
    n_con = npar - 3
    return R, cal, N, r, A, it, n_con


def _w_statistics(A, W, N, r):
    """Baarda w for every coordinate (n, 2): whitened residual over sqrt(redundancy number)."""
    L = np.linalg.cholesky(W)  # W = L L^T; whitened residual L^T r has unit covariance a priori
    Lt = np.transpose(L, (0, 2, 1))
    rw = np.einsum("nij,nj->ni", Lt, r)
    Aw = np.einsum("nij,njk->nik", Lt, A)
    Ninv = np.linalg.inv(N)
    h = np.einsum("nik,kl,nil->ni", Aw, Ninv, Aw)  # hat-matrix diagonal
    red = np.clip(1.0 - h, 1e-12, None)
    return rw / np.sqrt(red)


def solve_attitude(directions_icrs, x_mm, y_mm, cov_mm2, f_mm: float, R0: np.ndarray, *,
                   max_iter: int = 20, tol_rad: float = 1e-13, snooping: bool = False,
                   w_critical: float = W_CRITICAL_0001, self_calibrate: bool = False,
                   calibration_prior_mm=(1.0, 1.0, 1.0), interior_jacobian=None,
                   distortion_prior=None, direction_jacobian_mm=None, direction_prior=None) -> AttitudeSolution:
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
    snooping : bool
        Baarda data snooping: remove, one at a time, the star with the largest |w| > ``w_critical``.
    self_calibrate : bool
        Also estimate f, x0, y0, constrained to their nominal values (f_mm, 0, 0) with the prior
        sigmas ``calibration_prior_mm`` (needs a wide, well-spread field to be worth it); with
        ``calibration_prior_mm`` None, only the direction parameters below.
    interior_jacobian : ndarray (n, 2, 3) or (n, 2, 5), optional
        With ``self_calibrate``: d(x, y) / d(f, x0, y0[, k1, k2]) of the measured coordinates at their pixels
        (``ForwardModel.interior_jacobian``); default: the plain shift and scale.
    distortion_prior : (float, float), optional
        With ``self_calibrate`` and a 5-column ``interior_jacobian``: also adjust k1, k2, constrained to the
        camera's values with these sigmas (an in-flight calibration from a star field, GOPSS 3.2.3).
    direction_jacobian_mm : ndarray (n, 2, k), optional
        With ``self_calibrate``: d(model x, y) / d(q) of k parameters q of the stars' apparent directions (a
        ground site's pressure and temperature, which the refraction correction takes), mm per unit of q at the
        starting attitude; q is adjusted too, constrained to zero with the sigmas ``direction_prior`` (k,), so
        the covariance and the chi-square carry their errors. The model is taken as linear in q: a refraction
        correction is proportional to the pressure and to about 1 / T, so over one sigma the curvature left out is
        about sigma_T / T of the weather's own effect (0.7 % at 2 K).
    """
    s = np.asarray(directions_icrs, float)
    x = np.asarray(x_mm, float)
    y = np.asarray(y_mm, float)
    C = np.asarray(cov_mm2, float)
    _check_inputs(s, x, y, C)
    n_in = len(s)
    keep = np.arange(n_in)
    rejected = []
    prior_all = tuple(calibration_prior_mm) if calibration_prior_mm is not None else ()
    if self_calibrate and not prior_all and direction_jacobian_mm is None:
        raise ValueError("self_calibrate needs calibration_prior_mm or direction_jacobian_mm")
    if self_calibrate and distortion_prior is not None:
        if interior_jacobian is None or np.shape(interior_jacobian)[-1] != 5:
            raise ValueError("distortion_prior needs the 5-column interior_jacobian (f, x0, y0, k1, k2)")
        prior_all = prior_all + tuple(distortion_prior)
    elif interior_jacobian is not None:
        interior_jacobian = np.asarray(interior_jacobian, float)[:, :, :3]
    n_interior = len(prior_all)
    if direction_jacobian_mm is not None:
        if not self_calibrate:
            raise ValueError("direction_jacobian_mm needs self_calibrate (its parameters are weighted unknowns)")
        if not n_interior:
            interior_jacobian = np.zeros((n_in, 2, 0))
        elif interior_jacobian is None:  # the plain shift and scale (_adjust's default)
            interior_jacobian = np.zeros((n_in, 2, 3))
            interior_jacobian[:, 0, 1] = interior_jacobian[:, 1, 2] = -1.0
        # the model is x = pinhole - G cal: a direction parameter's column of G is minus its derivative
        interior_jacobian = np.concatenate([interior_jacobian, -np.asarray(direction_jacobian_mm, float)], axis=2)
        prior_all = prior_all + tuple(float(q) for q in direction_prior)
    calib0 = (0.0,) * len(prior_all) if self_calibrate else None
    npar = 3 + len(prior_all) if self_calibrate else 3
    while True:
        W = np.linalg.inv(C[keep])
        G = None if interior_jacobian is None else np.asarray(interior_jacobian, float)[keep]
        R, cal, N, r, A, it, n_con = _adjust(s[keep], x[keep], y[keep], W, f_mm, np.array(R0, float),
                                             calib0, prior_all, max_iter, tol_rad, G, f_column=n_interior > 0)
        red = 2 * len(keep) + n_con - npar
        w = _w_statistics(A, W, N, r) if red > 0 else np.zeros((len(keep), 2))
        wmax = np.max(np.abs(w), axis=1)
        if not rejected:  # the global test, before any star is removed
            chi2_0 = float(np.einsum("nk,nkl,nl->", r, W, r))
            if self_calibrate:
                chi2_0 += float(np.sum((cal / np.asarray(prior_all)) ** 2))
            p_0 = float(special.chdtrc(red, chi2_0)) if red > 0 else float("nan")
        if not snooping or red <= 1 or wmax.max() <= w_critical or len(keep) <= 3:
            break
        worst = int(np.argmax(wmax))
        rejected.append(int(keep[worst]))
        keep = np.delete(keep, worst)
        R0 = R  # restart from the current solution
    chi2 = float(np.einsum("nk,nkl,nl->", r, W, r))
    if self_calibrate:  # the prior pseudo-observations' residuals count too
        chi2 += float(np.sum((cal / np.asarray(prior_all)) ** 2))
    Ninv = np.linalg.inv(N)
    sigma_ref_mm = float(np.sqrt(np.mean(np.trace(C[keep], axis1=1, axis2=2) / 2)))
    vf = chi2 / red if red > 0 else 1.0  # a-posteriori variance factor
    J = euler_jacobian(R)
    Nrv = Ninv[:3, :3]
    alpha, delta, kappa = attitude_from_R_cam_from_icrs(R)
    notes = []
    if red < 3:
        notes.append(f"redundancy {red}: m0 and the chi-square test rest on very few degrees of freedom")
    if abs(np.degrees(delta)) > 89.99:
        notes.append("the boresight is within 0.01 deg of the pole: alpha0 and kappa0 are individually "
                     "ill-defined there (their sum is not); see covariance_rotvec_cam_rad2")
    wfull = np.full(n_in, np.nan)
    wfull[keep] = wmax
    calibration = None
    cov_direction = None
    if self_calibrate:
        sc = np.sqrt(np.diag(Ninv[3:, 3:]) * vf)
        calibration = {}
        if n_interior:
            calibration = {"f_mm": f_mm + cal[0], "x0_mm": cal[1], "y0_mm": cal[2],
                           "sigma_f_mm": sc[0], "sigma_x0_mm": sc[1], "sigma_y0_mm": sc[2]}
        if n_interior == 5:  # corrections to the camera's k1, k2
            calibration.update({"dk1": cal[3], "dk2": cal[4], "sigma_k1": sc[3], "sigma_k2": sc[4],
                                "covariance": (Ninv[3:3 + n_interior, 3:3 + n_interior] * vf).tolist()})
        if len(cal) > n_interior:  # the direction parameters' corrections and sigmas, and their share
            calibration.update({"direction_parameters": cal[n_interior:].tolist(),
                                "sigma_direction_parameters": sc[n_interior:].tolist()})
            P = np.zeros_like(N)
            k = np.arange(3 + n_interior, npar)
            P[k, k] = 1.0 / np.asarray(prior_all[n_interior:], float) ** 2
            cov_direction = J @ (Ninv @ P @ Ninv)[:3, :3] @ J.T
    return AttitudeSolution(
        R_cam_from_icrs=R, ra_rad=alpha, dec_rad=delta, swing_rad=kappa,
        cov_euler_rad2=J @ Nrv @ J.T * vf, cov_euler_apriori_rad2=J @ Nrv @ J.T, cov_rotvec_rad2=Nrv * vf,
        m0_um=float(sigma_ref_mm * np.sqrt(vf) * 1e3), sigma_ref_um=sigma_ref_mm * 1e3, n_stars=len(keep),
        redundancy=red, chi2=chi2, chi2_pvalue=float(special.chdtrc(red, chi2)) if red > 0 else float("nan"),
        residuals_um=r * 1e3, iterations=it, used=keep, rejected=np.array(rejected, dtype=np.int64),
        w_max=wfull, calibration=calibration, notes=notes, chi2_global=chi2_0, chi2_global_pvalue=p_0,
        cov_euler_calibration_rad2=cov_direction)


def catalog_covariance_mm2(R_cam_from_icrs, f_mm: float, stars: StarSet, directions) -> np.ndarray:
    """Catalogue position errors of ``stars`` projected onto the film (Qian's frame), (n, 2, 2) mm^2:
    each star's ra cos dec and dec sigmas along the local East and North, through the pinhole's
    Jacobian at its apparent direction (n, 3)."""
    ra, dec = stars.ra_rad, stars.dec_rad
    e_ra = np.stack([-np.sin(ra), np.cos(ra), np.zeros_like(ra)], 1)
    e_de = np.stack([-np.sin(dec) * np.cos(ra), -np.sin(dec) * np.sin(ra), np.cos(dec)], 1)
    X = np.asarray(directions) @ R_cam_from_icrs.T
    f = f_mm
    P = np.zeros((len(X), 2, 3))
    P[:, 0, 0] = f / X[:, 2]; P[:, 0, 2] = -f * X[:, 0] / X[:, 2] ** 2
    P[:, 1, 1] = f / X[:, 2]; P[:, 1, 2] = -f * X[:, 1] / X[:, 2] ** 2
    g_ra = np.einsum("nij,nj->ni", P, e_ra @ R_cam_from_icrs.T) * (stars.sigma_ra_cosdec_mas * RAD_PER_MAS)[:, None]
    g_de = np.einsum("nij,nj->ni", P, e_de @ R_cam_from_icrs.T) * (stars.sigma_dec_mas * RAD_PER_MAS)[:, None]
    return g_ra[:, :, None] * g_ra[:, None, :] + g_de[:, :, None] * g_de[:, None, :]


def attitude_from_pixels(camera: ForwardModel, u, v, cov_px2, stars: StarSet, R0=None, *,
                         calibration_prior_mm=None, distortion_prior=None, direction_jacobian_mm=None,
                         direction_prior=None) -> AttitudeSolution:
    """Least-squares attitude from identified stars: pixels (n,) with covariances (n, 2, 2) px^2 and
    their catalogue stars, through the camera interface (``camera.ideal_from_pixel``).

    The stars' apparent directions come from the camera's systematic models (aberration, deflection,
    refraction) applied to the catalogue places, taken as exact (docs/architecture.md "Knowledge
    boundary"); the catalogue's own errors are added to the weights. ``R0``: the starting attitude
    (default: the camera's). ``calibration_prior_mm``: (f, x0, y0) sigmas of the camera's calibrated
    interior orientation; given, those three are adjusted too, constrained to the camera's values with
    these sigmas (weighted unknowns), so the attitude's covariance carries the calibration's errors;
    ``distortion_prior`` (k1, k2 sigmas) adjusts those two as well (an in-flight calibration);
    ``direction_jacobian_mm`` and ``direction_prior`` add parameters of the stars' apparent directions
    (:func:`solve_attitude`), with the interior's.
    """
    directions = camera.apparent(stars)
    x, y, cov = camera.ideal_from_pixel(u, v, cov_px2)
    R_start = camera.R_cam_from_icrs if R0 is None else np.asarray(R0, float)
    cov = cov + catalog_covariance_mm2(R_start, camera.intrinsics.focal_length_mm, stars, directions)
    if calibration_prior_mm is None and direction_jacobian_mm is None:
        return solve_attitude(directions, x, y, cov, camera.intrinsics.focal_length_mm, R_start, snooping=True)
    prior = None if calibration_prior_mm is None else tuple(float(c) for c in calibration_prior_mm)
    return solve_attitude(directions, x, y, cov, camera.intrinsics.focal_length_mm, R_start, snooping=True,
                          self_calibrate=True, calibration_prior_mm=prior,
                          interior_jacobian=camera.interior_jacobian(u, v, distortion=distortion_prior is not None),
                          distortion_prior=distortion_prior, direction_jacobian_mm=direction_jacobian_mm,
                          direction_prior=direction_prior)
