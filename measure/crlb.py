"""The Cramer-Rao lower bound of a star's centroid (Fisher information of the pixel-integrated
Gaussian PSF).

Model: pixel i holds mu_i = F P_i(u, v, sigma) + B electrons, P_i the Gaussian integrated over the
pixel (erf differences), observed with Poisson noise plus Gaussian read noise of variance r^2.
Fisher information (Poisson with the read noise as an added variance; exact for r = 0):

    I_jk = sum_i (d mu_i / d theta_j)(d mu_i / d theta_k) / (mu_i + r^2),

theta = (u, v, F, B) (and sigma when it is estimated too). The bound on u is (I^-1)_uu: flux and
background are nuisance parameters estimated with the position. In the photon-limited limit
(B = r = 0, sigma >> 1 px) it tends to sigma^2 / F (the closed form the tests check).
"""

from __future__ import annotations

import numpy as np

from stellarframe.scenes.gaussian_psf import pixel_integrated_gaussian

__all__ = ["fisher_information", "crlb_centroid", "snr"]


def _axis(c, s, edges_lo):
    return pixel_integrated_gaussian(c, s, edges_lo, derivatives=True)


def fisher_information(flux_e: float, sigma_px: float, background_e: float, read_noise_e: float = 0.0,
                       u_frac: float = 0.0, v_frac: float = 0.0, half_px: int | None = None,
                       fit_sigma: bool = False) -> np.ndarray:
    """Fisher matrix for (u, v, F, B[, sigma]) of one star.

    ``u_frac, v_frac``: sub-pixel position of the star relative to the centre of its pixel (px);
    ``half_px``: half-width of the window (default ceil(6 sigma) + 2: the whole star).
    """
    h = half_px if half_px is not None else int(np.ceil(6 * sigma_px)) + 2
    edges = np.arange(-h, h + 1, dtype=float) - 0.5
    Ex, dEx, sEx = _axis(u_frac, sigma_px, edges)
    Ey, dEy, sEy = _axis(v_frac, sigma_px, edges)
    P = Ey[:, None] * Ex[None, :]
    mu = flux_e * P + background_e
    grads = [flux_e * Ey[:, None] * dEx[None, :], flux_e * dEy[:, None] * Ex[None, :], P, np.ones_like(P)]
    if fit_sigma:
        grads.append(flux_e * (sEy[:, None] * Ex[None, :] + Ey[:, None] * sEx[None, :]))
    G = np.stack([g.ravel() for g in grads], 1)
    w = 1.0 / (mu.ravel() + read_noise_e**2)
    return G.T @ (G * w[:, None])


def crlb_centroid(flux_e, sigma_px, background_e, read_noise_e=0.0, u_frac=0.0, v_frac=0.0, *,
                  half_px=None, fit_sigma=False) -> tuple[float, float]:
    """(sigma_u, sigma_v) lower bounds in px for one star (flux and background estimated too)."""
    I = fisher_information(flux_e, sigma_px, background_e, read_noise_e, u_frac, v_frac, half_px, fit_sigma)
    C = np.linalg.inv(I)
    return float(np.sqrt(C[0, 0])), float(np.sqrt(C[1, 1]))


def snr(flux_e, sigma_px, background_e, read_noise_e=0.0) -> float:
    """Signal-to-noise ratio of a star in an optimal aperture of 4 pi sigma^2 pixels (the usual
    definition for a Gaussian PSF): F / sqrt(F + 4 pi sigma^2 (B + r^2))."""
    return float(flux_e / np.sqrt(flux_e + 4 * np.pi * sigma_px**2 * (background_e + read_noise_e**2)))
