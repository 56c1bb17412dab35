"""The Cramer-Rao lower bound of a star's centroid: Fisher information of the pixel-integrated
Gaussian PSF, or numerically of any PSF table (:func:`fisher_information_table`).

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

__all__ = ["fisher_information", "crlb_centroid", "snr", "fisher_information_table", "crlb_centroid_table",
           "FISHER_STEP_PX"]

#: central-difference step of the table PSF's position derivatives: the pixel values are exactly
#: piecewise bilinear in the position between the cells' 1/8 px corners, so a step well inside a cell
#: gives the exact slope there
FISHER_STEP_PX = 1e-3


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


def fisher_information_table(flux_e: float, psf, background_e: float, read_noise_e: float = 0.0,
                             u_frac: float = 0.0, v_frac: float = 0.0, zone: int = 0) -> np.ndarray:
    """Fisher matrix for (u, v, F, B) of one star drawn from a PSF table (the truth the renderers draw,
    :class:`~stellarframe.scenes.psf_profile.PsfModel`; scoring only).

    The pixel values are the exact integrals of the table over the pixels' sensitive squares
    (:func:`~stellarframe.scenes.psf_profile.table_stamps`); their position derivatives are central
    differences with step :data:`FISHER_STEP_PX` (numerical Fisher information: no closed form exists
    for a diffraction, defocus or intra-pixel PSF). Noise model as :func:`fisher_information`.
    """
    from stellarframe.scenes.psf_profile import table_stamps

    t = psf.tables[zone]
    h = FISHER_STEP_PX
    # a star on a pixel edge is taken 2 steps inside it, so that all five stamps share the star's pixel
    u_frac = float(np.clip(u_frac, -0.5 + 2 * h, 0.5 - 2 * h))
    v_frac = float(np.clip(v_frac, -0.5 + 2 * h, 0.5 - 2 * h))
    us = np.array([u_frac, u_frac + h, u_frac - h, u_frac, u_frac])
    vs = np.array([v_frac, v_frac, v_frac, v_frac + h, v_frac - h])
    stamps, _, _ = table_stamps(t, us, vs, psf.fill_factor)
    P = stamps[0]
    dP_du = (stamps[1] - stamps[2]) / (2 * h)
    dP_dv = (stamps[3] - stamps[4]) / (2 * h)
    mu = flux_e * P + background_e
    G = np.stack([(flux_e * dP_du).ravel(), (flux_e * dP_dv).ravel(), P.ravel(), np.ones(P.size)], 1)
    w = 1.0 / (mu.ravel() + read_noise_e**2)
    return G.T @ (G * w[:, None])


def crlb_centroid_table(flux_e, psf, background_e, read_noise_e=0.0, u_frac=0.0, v_frac=0.0, zone=0
                        ) -> tuple[float, float]:
    """(sigma_u, sigma_v) lower bounds in px for a star of a PSF table (flux and background estimated too)."""
    C = np.linalg.inv(fisher_information_table(flux_e, psf, background_e, read_noise_e, u_frac, v_frac, zone))
    return float(np.sqrt(C[0, 0])), float(np.sqrt(C[1, 1]))
