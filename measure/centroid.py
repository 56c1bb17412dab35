"""Sub-pixel centroids with per-star 2 x 2 covariance, vectorised over all stars.

Estimators (``method``):

- ``"gaussian-fit"``: weighted Gauss-Newton / Levenberg-Marquardt fit of a pixel-integrated
  Gaussian (u, v, flux F, background B, sigma) to each star's window. Weights are the inverse
  model variance, ``var = (model - B) / gain + rms_bkg^2`` (photon noise of the star plus the
  background's measured noise); saturated pixels get zero weight. The covariance is the inverse
  Fisher information ``(J^T W J)^-1`` at the solution. The fit runs compiled, one star at a time
  (measure/gauss_fit_kernel.py); :func:`fit_windows_lm` is the same Levenberg-Marquardt over all stars at once as
  array operations, for any model (the ePSF fit's) and as the compiled fit's reference.
- ``"windowed"``: SExtractor's XWIN iteration, ``x <- x + 2 sum(w I (x_i - x)) / sum(w I)`` with a
  Gaussian window of the pixel-integrated PSF's width sqrt(sigma^2 + 1/12); error from SExtractor's
  ERRX2WIN formula.
- ``"moments"``: background-subtracted centre of mass in a (2 ceil(2.5 s) + 1)^2 window.

Pixels: (u, v) OpenCV convention, pixel (i, j) spans [i - 1/2, i + 1/2].
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .gauss_fit_kernel import LAM_DOWN, LAM_MAX, LAM_START, LAM_UP, fit_gaussian_windows
from .kernel_threads import KernelThreads

__all__ = ["Centroids", "measure_centroids", "extract_windows", "fit_windows_lm", "photon_weights", "moment_centre"]


@dataclass(frozen=True)
class Centroids:
    """Measured stars (arrays of length N).

    ``cov_px2`` is (N, 2, 2) in px^2 (u, v order); ``ok`` False where the estimator failed
    (no convergence, non-positive flux); ``sigma_psf_px`` is the fitted width (NaN for moments).
    """

    u_px: np.ndarray
    v_px: np.ndarray
    cov_px2: np.ndarray
    flux: np.ndarray
    snr: np.ndarray
    background: np.ndarray
    sigma_psf_px: np.ndarray
    ok: np.ndarray

    @property
    def sigma_u_px(self) -> np.ndarray:
        return np.sqrt(self.cov_px2[:, 0, 0])

    @property
    def sigma_v_px(self) -> np.ndarray:
        return np.sqrt(self.cov_px2[:, 1, 1])


def extract_windows(image: np.ndarray, u0, v0, half: int, fill=np.nan) -> np.ndarray:
    """Windows (N, 2 half + 1, 2 half + 1), float64, centred on integer pixels (u0, v0); outside -> ``fill``.

    Compiled (:func:`_gather`): NumPy's fancy indexing (the clipped index grids, the gather, the cast, the outside
    mask) took ~130 us a call at a real image's 70 stars, three calls a measurement, where the loop takes ~10."""
    u = np.ascontiguousarray(u0, np.int64).ravel()
    v = np.ascontiguousarray(v0, np.int64).ravel()
    return _gather(np.asarray(image), u, v, int(half), float(fill))


@numba.njit(cache=True, nogil=True)
def _gather(image, u0, v0, half, fill):
    H, W = image.shape
    size = 2 * half + 1
    out = np.empty((u0.size, size, size))
    for n in range(u0.size):
        for i in range(size):
            r = v0[n] - half + i
            for j in range(size):
                c = u0[n] - half + j
                out[n, i, j] = image[r, c] if 0 <= r < H and 0 <= c < W else fill
    return out


def moment_centre(win, bkg_win, half):
    """Background-subtracted moments of windows (N, S, S): (I, F, du, dv).

    Each window's centre is cv2.moments' ``m10 / m00, m01 / m00`` (tests/measure/test_library_agreement.py);
    written as array sums so that all N windows go in one vectorised pass instead of N library calls."""
    off = np.arange(-half, half + 1, dtype=float)
    I = np.where(np.isfinite(win), win, 0.0) - bkg_win
    F = I.sum(axis=(1, 2))
    Fs = np.where(np.abs(F) > 0, F, 1.0)
    du = (I * off[None, None, :]).sum(axis=(1, 2)) / Fs
    dv = (I * off[None, :, None]).sum(axis=(1, 2)) / Fs
    return I, F, du, dv


def measure_centroids(image: np.ndarray, u0, v0, *, rms: np.ndarray, background: np.ndarray,
                      method: str = "gaussian-fit", psf_sigma_px: float = 1.0,
                      gain_e_per_adu: float | None = None, saturation_adu: float | None = None,
                      max_iter: int = 30, fit_sigma: bool = True, threads: KernelThreads | None = None) -> Centroids:
    """Measure centroids of stars detected at integer pixels (u0, v0).

    Parameters
    ----------
    image : ndarray (H, W)
    u0, v0 : ndarray[int] (N,)
        Peak pixels from :func:`~.detect.detect_stars`.
    rms, background : ndarray (H, W)
        Noise and background maps (same units as the image).
    method : {"gaussian-fit", "windowed", "moments"}
    psf_sigma_px : float
        Starting PSF sigma (and the window scale).
    gain_e_per_adu : float, optional
        Electrons per ADU; with it the star's photon noise enters the weights and the covariance.
    saturation_adu : float, optional
        Pixels at or above it are excluded from the fit.
    fit_sigma : bool
        gaussian-fit only: estimate the PSF width too (default), or hold it at ``psf_sigma_px``
        when the PSF is known (closer to the bound at low SNR).
    threads : KernelThreads, optional
        gaussian-fit only: the stars' fits on these threads (measure/kernel_threads.py); the same centroids.
    """
    u0 = np.asarray(u0, np.int64)
    v0 = np.asarray(v0, np.int64)
    n = u0.size
    s0 = max(float(psf_sigma_px), 0.3)
    if n == 0:
        e = np.zeros(0)
        return Centroids(e, e, np.zeros((0, 2, 2)), e, e, e, e, np.zeros(0, bool))
    if method == "moments":
        half = int(np.ceil(2.5 * s0))
    else:
        half = max(3, int(np.ceil(3.0 * s0)))
    win = extract_windows(image, u0, v0, half)
    bw = extract_windows(background, u0, v0, half, fill=0.0)
    rw = extract_windows(rms, u0, v0, half, fill=np.inf)
    bkg_c = bw[:, half, half][:, None, None]
    valid = np.isfinite(win)
    if saturation_adu is not None:
        valid &= win < saturation_adu
    var_b = rw**2
    off = np.arange(-half, half + 1, dtype=float)
    if method == "moments":
        I, F, du, dv = moment_centre(win, bkg_c, half)
        Fs = np.where(F > 0, F, np.nan)
        var = np.where(np.isfinite(var_b), var_b, 0.0) + (np.maximum(I, 0) / gain_e_per_adu if gain_e_per_adu else 0.0)
        cu = (var * (off[None, None, :] - du[:, None, None]) ** 2).sum(axis=(1, 2)) / Fs**2
        cv = (var * (off[None, :, None] - dv[:, None, None]) ** 2).sum(axis=(1, 2)) / Fs**2
        cov = np.zeros((n, 2, 2)); cov[:, 0, 0] = cu; cov[:, 1, 1] = cv
        noise = np.sqrt(var.sum(axis=(1, 2)))
        ok = (F > 0) & np.isfinite(cu) & np.isfinite(cv)
        return Centroids(u0 + du, v0 + dv, cov, F, F / noise, bkg_c[:, 0, 0], np.full(n, np.nan), ok)
    if method == "windowed":
        return _windowed(win, bkg_c[:, 0, 0], var_b, valid, u0, v0, half, s0, gain_e_per_adu, max_iter)
    if method != "gaussian-fit":
        raise ValueError(f"unknown centroid method {method!r}")
    return _gauss_fit(win, var_b, valid, u0, v0, half, s0, bkg_c[:, 0, 0], gain_e_per_adu, max_iter, fit_sigma,
                      threads)


def _windowed(win, bkg, var_b, valid, u0, v0, half, s0, gain, max_iter):
    n = u0.size
    # the window matches the *pixel-integrated* profile, sigma^2 + 1/12: the XWIN update's factor 2
    # assumes window and profile have the same width (undersampled PSFs diverge otherwise)
    s0 = float(np.sqrt(s0 * s0 + 1.0 / 12.0))
    off = np.arange(-half, half + 1, dtype=float)
    I = np.where(valid, win - bkg[:, None, None], 0.0)
    du = np.zeros(n); dv = np.zeros(n)
    for _ in range(max_iter):
        w = np.exp(-0.5 * ((off[None, None, :] - du[:, None, None]) ** 2
                           + (off[None, :, None] - dv[:, None, None]) ** 2) / s0**2) * valid
        wI = w * I
        S = wI.sum(axis=(1, 2))
        Ss = np.where(S > 0, S, np.nan)
        ddu = 2 * (wI * (off[None, None, :] - du[:, None, None])).sum(axis=(1, 2)) / Ss
        ddv = 2 * (wI * (off[None, :, None] - dv[:, None, None])).sum(axis=(1, 2)) / Ss
        ddu = np.clip(np.nan_to_num(ddu), -1, 1); ddv = np.clip(np.nan_to_num(ddv), -1, 1)
        du += ddu; dv += ddv
        if np.max(np.hypot(ddu, ddv)) < 2e-5:
            break
    var = np.where(np.isfinite(var_b), var_b, 0.0) + (np.maximum(I, 0) / gain if gain else 0.0)
    r2 = (off[None, None, :] - du[:, None, None]) ** 2 + (off[None, :, None] - dv[:, None, None]) ** 2
    w = np.exp(-0.5 * r2 / s0**2) * valid
    S = (w * I).sum(axis=(1, 2))
    Ss = np.where(S > 0, S, np.nan)
    cu = 4 * (w**2 * var * (off[None, None, :] - du[:, None, None]) ** 2).sum(axis=(1, 2)) / Ss**2
    cv = 4 * (w**2 * var * (off[None, :, None] - dv[:, None, None]) ** 2).sum(axis=(1, 2)) / Ss**2
    cov = np.zeros((n, 2, 2)); cov[:, 0, 0] = cu; cov[:, 1, 1] = cv
    F = I.sum(axis=(1, 2))
    noise = np.sqrt(var.sum(axis=(1, 2)))
    ok = (S > 0) & (np.abs(du) < half) & (np.abs(dv) < half) & np.isfinite(cu)
    return Centroids(u0 + du, v0 + dv, cov, F, F / noise, bkg, np.full(n, s0), ok)


def photon_weights(m, background, wb, gain):
    """Inverse variances of window pixels (k, P): the background's measured ``1 / wb`` plus the photon noise
    ``(m - B) / gain`` of the light above the sky ``B`` (k,) at the model ``m`` (no photon term without a gain)."""
    if gain:
        star = np.maximum(m - background[:, None], 0.0) / gain
        return np.where(wb > 0, 1.0 / (1.0 / np.where(wb > 0, wb, 1.0) + star), 0.0)
    return wb


#: the fit has converged when the centre moves by less than this fraction of its sigma in a step (the error left is
#: about one step at the linear convergence of a misfit model: 1e-3 sigma, a bias 1000 trials cannot see)
CENTRE_STEP_TOL_SIGMA = 1e-3
#: ... or by less than this (px), whatever its sigma
CENTRE_STEP_TOL_PX = 1e-6


def fit_windows_lm(data, wts_b, p, model_and_jac, clip, npar: int, gain, max_iter: int, sky=None):
    """Levenberg-Marquardt on all stars' windows at once; each iteration works only on the stars still moving.

    Parameters
    ----------
    data, wts_b : ndarray (N, P)
        Window pixels and the background's inverse variance (0: pixel not used).
    p : ndarray (N, >= npar)
        Start; columns 0, 1 are the centre (u, v offsets, px), column 3 the background; updated in place.
    model_and_jac : callable
        ``p (k, .) -> (model (k, P), J (k, npar, P))``.
    clip : callable
        Keeps a trial step's parameters in their domain, in place.
    npar : int
        Parameters fitted (the first ``npar`` columns).
    gain : float or None
        e-/ADU for the photon-noise weights (:func:`photon_weights`).
    sky : ndarray (N,), optional
        The sky level whose noise ``wts_b`` states (the frame's background map at each star, ADU): the photon
        noise is that of the light above it. None: the fitted background (column 3), which is the sky where
        the model holds the whole star (a Gaussian). An ePSF is cut a few pixels out, and its fitted
        background also takes the halo beyond the cut (an Airy pattern's 1/r^3 wings: ~1 % of the peak);
        that light is photons too, and leaving it out of the variance overstated a bright star's Fisher
        information by 17 % (docs/star-path.md "PSF").

    Returns
    -------
    p, cov (N, npar, npar), good (N,)
        The solution, the inverse Fisher information ``(J^T W J)^-1`` there, and where it is defined.
    """
    n = len(p)
    lam = np.full(n, LAM_START)
    eye = np.eye(npar)
    m, J = model_and_jac(p)
    w = photon_weights(m, p[:, 3] if sky is None else sky, wts_b, gain)
    c2 = (w * (data - m) ** 2).sum(axis=1)
    active = np.arange(n)
    failed = np.zeros(n, bool)
    for _ in range(max_iter):
        if active.size == 0:
            break
        a = active
        if a.size == n:  # every star still moving (the first iterations): no gathered copies
            pa, ma, Ja, wa, da = p, m, J, w, data
        else:
            pa, ma, Ja, wa, da = p[a], m[a], J[a], w[a], data[a]
        JW = Ja * wa[:, None, :]
        A = JW @ np.transpose(Ja, (0, 2, 1))
        g = (JW @ (da - ma)[:, :, None])[:, :, 0]
        diag = np.maximum(np.einsum("nkk->nk", A), 1e-30)
        Ad = A + lam[a][:, None, None] * eye[None] * diag[:, :, None]
        try:
            step = np.linalg.solve(Ad, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            step = np.zeros_like(g)
            for k in range(len(a)):
                try:
                    step[k] = np.linalg.solve(Ad[k], g[k])
                except np.linalg.LinAlgError:
                    failed[a[k]] = True
        pn = pa.copy()
        pn[:, :npar] += step
        clip(pn)
        mn, Jn = model_and_jac(pn)
        wn = photon_weights(mn, pn[:, 3] if sky is None else sky[a], wts_b[a], gain)
        c2n = (wn * (da - mn) ** 2).sum(axis=1)
        better = c2n <= c2[a]
        b = a[better]
        p[b], m[b], J[b], w[b], c2[b] = pn[better], mn[better], Jn[better], wn[better], c2n[better]
        lam[a] = np.where(better, lam[a] * LAM_DOWN, lam[a] * LAM_UP)
        moved = np.max(np.abs(step[:, :2]), axis=1)
        # converged when the centre's step is below CENTRE_STEP_TOL_SIGMA of its own precision (1 / sqrt(A_kk) is
        # at most the centre's sigma) or CENTRE_STEP_TOL_PX: a real star is not the model, its residuals are large
        # and Gauss-Newton converges only linearly there (a JPEG's stars at ~0.5 a step: 30 iterations to 1e-6 px)
        tol = np.maximum(CENTRE_STEP_TOL_PX, CENTRE_STEP_TOL_SIGMA / np.sqrt(np.max(diag[:, :2], axis=1)))
        done = (better & (moved < tol)) | (lam[a] >= LAM_MAX) | failed[a]
        active = a[~done]
    JW = J * w[:, None, :]
    cov, good = _covariance(JW @ np.transpose(J, (0, 2, 1)), failed)
    return p, cov, good


def _covariance(A, failed):
    """The inverse normal matrices (N, k, k) of a fit's solutions and where they are defined (N,): finite, positive
    definite, condition number below 1e14 and the fit not ``failed``."""
    n, npar = A.shape[0], A.shape[1]
    cov = np.full((n, npar, npar), np.nan)
    # the condition number of the symmetric normal matrix from its eigenvalues (its singular values): half the
    # time of np.linalg.cond's SVD; a rounding-negative smallest eigenvalue is a singular matrix
    finite = np.isfinite(A).all(axis=(1, 2))
    eig = np.zeros((n, npar))
    eig[finite] = np.linalg.eigvalsh(A[finite])
    good = finite & (eig[:, 0] > 0) & (eig[:, -1] < 1e14 * np.where(eig[:, 0] > 0, eig[:, 0], np.inf)) & ~failed
    if good.any():
        cov[good] = np.linalg.inv(A[good])
    return cov, good


def _gauss_fit(win, var_b, valid, u0, v0, half, s0, bkg0, gain, max_iter, fit_sigma=True, threads=None):
    """The pixel-integrated Gaussian fit (:func:`fit_windows_lm`), parameters (u, v, F, B, sigma); with
    ``fit_sigma`` False sigma stays at ``s0`` (a known PSF: at low SNR the free width costs a few per
    cent of centroid variance)."""
    n = u0.size
    npar = 5 if fit_sigma else 4
    size = 2 * half + 1
    P = size * size
    data = np.where(valid, win, 0.0).reshape(n, P)
    # start: moments for the centre, the window sum for the flux
    hm = min(half, int(np.ceil(2 * s0)))
    core = np.where(valid, win, bkg0[:, None, None])[:, half - hm:half + hm + 1, half - hm:half + hm + 1]
    I, F, du, dv = moment_centre(core, bkg0[:, None, None], hm)
    p = np.stack([np.clip(du, -1, 1), np.clip(dv, -1, 1), np.maximum(F, 1e-3), bkg0, np.full(n, s0)], 1)
    wts_b = np.where(valid & np.isfinite(var_b), 1.0 / np.where(var_b > 0, var_b, np.inf), 0.0).reshape(n, P)

    # compiled, one star at a time (measure/gauss_fit_kernel.py): fit_windows_lm's algorithm with this model
    p, A, failed = fit_gaussian_windows(data, wts_b, p, half, npar, gain, max_iter, CENTRE_STEP_TOL_SIGMA,
                                        CENTRE_STEP_TOL_PX, threads)
    cov, good = _covariance(A, failed)
    ok = good & (p[:, 2] > 0) & (np.abs(p[:, 0]) < half - 0.5) & (np.abs(p[:, 1]) < half - 0.5)
    flux = p[:, 2]
    snr = flux / np.sqrt(np.where(np.isfinite(cov[:, 2, 2]) & (cov[:, 2, 2] > 0), cov[:, 2, 2], np.inf))
    return Centroids(u0 + p[:, 0], v0 + p[:, 1], cov[:, :2, :2], flux, snr, p[:, 3], p[:, 4], ok)
