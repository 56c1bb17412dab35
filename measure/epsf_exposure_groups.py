"""The calibrated ePSF's noise and the uncertainty of its zero, by ePSFs built from groups of its exposures.

The builder's own estimate (measure/epsf.py, by halves of the stars) builds two ePSFs from alternate stars of
the *same* exposures. Those halves share each exposure's errors (its background map, its stars' Gaussian-fit
starting places and fluxes, which enter every sample of the exposure), so their difference leaves out what
they share: on the Qian field's focused Airy calibration (32 exposures) they stated 0.63 / 0.78 mpx (u / v)
while the ePSF's true error, found by a diagnostic that fits the rendered PSF's exact pixels at 256 phases,
was 0.93 / 0.74 mpx, and the campaign's right ascension came out 5.7 % understated (docs/star-path.md "PSF").

ePSFs from disjoint groups of *exposures* share no pixel. Their differences are measured here on noise-free
stars drawn from the calibrated ePSF of all the exposures at a grid of ``PHASES x PHASES`` sub-pixel phases,
with the calibration's median background, noise and gain, at two fluxes: the calibration stars' median and
their ``BRIGHT_QUANTILE`` quantile (the brightest stars carry an attitude, and their fits weight the core,
where the ePSF is least certain). The stars are noise-free, so the fits differ only by the ePSFs' errors, and
an ePSF of ``m`` stars has ``n / m`` times the error variance of the whole's ``n``:

- :func:`exposure_halves_sigma`, the noise: the two halves (alternate exposures) differ by ``d`` per star,
  ``sigma_whole^2 = mean(d^2) / 2 * n_half / n`` per axis, the mean over the phases (so the halves' difference
  of zero is in it). On that calibration 0.92 / 0.79 mpx (defocused: 1.08 / 1.03 against the true
  1.05 / 0.91).
- :func:`zero_sigma`, the zero: a shift common to every star that the ePSF fits, like an error of the
  principal point, so a campaign that draws the calibration once sees it as a bias of every trial
  (adjust/interior_calibration.py carries it in the attitude's covariance as a principal-point error;
  pipeline/campaign.py in the bias test's standard error). ``g`` ePSFs from every ``g``-th exposure fit the
  stars, ``g`` the most up to ``GROUPS_MAX`` whose groups keep the builder's fine knots (``EPSF_FINE_KNOTS_MIN``
  stars each: an ePSF of coarser knots has another error) and at least ``GROUPS_MIN``; each one's zero is its
  mean offset over the phases, and ``sigma_zero^2 = var(zeros, ddof=1) * n_group / n``: a ``g - 1``
  degrees-of-freedom estimate (its relative error ~ 1 / sqrt(2 (g - 1)) in sigma: 27 % with 8 groups). On the
  Qian field's 32 exposures, 8 groups; the focused Airy calibration's true zero error (the truth diagnostic)
  was 0.05-0.12 mpx per axis against a stated 0.29 / 0.21. The spread cannot see a bias common to every group:
  with few stars (12 exposures of 100 stars) the builder's zero was off by ~0.4 mpx, twice the stated sigma
  (docs/star-path.md "PSF").

The larger of the two fluxes' estimates is stated, per axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .epsf import EPSF_FINE_KNOTS_MIN, EPSF_SNR_MIN, EffectivePsf, EpsfFrame, build_epsf, fit_epsf

__all__ = ["SyntheticStars", "synthetic_stars", "exposure_halves_sigma", "zero_sigma", "PHASES", "BRIGHT_QUANTILE",
           "GROUPS_MAX", "GROUPS_MIN"]

#: sub-pixel phases per axis of the noise-free stars (12 x 12 = 144 stars: the ePSFs' difference is a smooth
#: surface over the phase square, and its mean square over this grid settles to ~1 % beyond 8 x 8)
PHASES = 12
#: the bright flux at which the estimates are also made: this quantile of the calibration stars' fluxes
BRIGHT_QUANTILE = 0.9
#: groups of exposures for the zero's uncertainty, at most and at least (each group an ePSF of its own: 8 groups
#: cost about what one build of all the exposures costs)
GROUPS_MAX = 8
GROUPS_MIN = 3


@dataclass(frozen=True)
class SyntheticStars:
    """Noise-free stars drawn from an ePSF on a mosaic (per flux an image (H, W)), their integer places (N,)
    and sub-pixel phases (N,), px, the flat background and noise maps (H, W), ADU, and the gain, e-/ADU."""

    images: tuple
    u0: np.ndarray
    v0: np.ndarray
    phase_u: np.ndarray
    phase_v: np.ndarray
    background: np.ndarray
    rms: np.ndarray
    gain: float | None

    def fits(self, epsf: EffectivePsf) -> list[np.ndarray]:
        """Per flux, the ePSF's fitted offsets from the stars' true places (N, 2), px, NaN where a fit failed."""
        out = []
        for image in self.images:
            c = fit_epsf(image, self.u0, self.v0, epsf, rms=self.rms, background=self.background,
                         gain_e_per_adu=self.gain)
            d = np.c_[c.u_px - self.u0 - self.phase_u, c.v_px - self.v0 - self.phase_v]
            out.append(np.where(c.ok[:, None], d, np.nan))
        return out


def synthetic_stars(full: EffectivePsf, frames: list[EpsfFrame]) -> SyntheticStars | None:
    """The noise-free stars of ``full`` at the calibration's fluxes, sky and noise; None without a bright star."""
    f = [fr.centroids.flux[fr.centroids.ok & (fr.centroids.snr >= EPSF_SNR_MIN)] for fr in frames]
    flux = np.concatenate(f) if f else np.zeros(0)
    if flux.size == 0:
        return None
    sky = float(np.median([np.median(fr.background) for fr in frames]))
    noise = float(np.median([np.median(fr.rms[np.isfinite(fr.rms)]) for fr in frames]))
    # each star far enough from its neighbours that no ePSF reaches the next one
    reach = int(np.ceil(full.half_px))
    step = 2 * reach + 3
    ph = (np.arange(PHASES) + 0.5) / PHASES - 0.5
    pu, pv = (a.ravel() for a in np.meshgrid(ph, ph))
    size = (PHASES + 1) * step
    u0 = step + (np.arange(pu.size) % PHASES) * step
    v0 = step + (np.arange(pu.size) // PHASES) * step
    spline = full.spline()
    off = np.arange(-reach, reach + 1, dtype=float)
    # RectBivariateSpline's first axis is rows (y), its second columns (x); beyond the ePSF's square it is 0
    unit = np.stack([spline(off - dv, off - du) for du, dv in zip(pu, pv)])
    inside = (np.abs(off[None, :, None] - pv[:, None, None]) <= full.half_px) & \
             (np.abs(off[None, None, :] - pu[:, None, None]) <= full.half_px)
    unit = np.where(inside, unit, 0.0)
    background = np.full((size, size), sky)
    images = []
    for F in (float(np.median(flux)), float(np.quantile(flux, BRIGHT_QUANTILE))):
        image = background.copy()
        for k in range(pu.size):
            image[v0[k] - reach:v0[k] + reach + 1, u0[k] - reach:u0[k] + reach + 1] += F * unit[k]
        images.append(image)
    return SyntheticStars(tuple(images), u0, v0, pu, pv, background, np.full((size, size), noise),
                           frames[0].gain_e_per_adu)


def exposure_halves_sigma(full: EffectivePsf, ea: EffectivePsf, eb: EffectivePsf,
                          stars: SyntheticStars) -> tuple[float, float]:
    """The ePSF ``full``'s noise as a centroid error (u, v), px, from the ePSFs ``ea`` and ``eb`` built from
    alternate exposures (the module's docstring), fitted to ``stars`` (:func:`synthetic_stars` of ``full``)."""
    n_half = 0.5 * (ea.n_stars + eb.n_stars)
    worst = np.zeros(2)
    for da, db in zip(stars.fits(ea), stars.fits(eb)):
        d = da - db
        d = d[np.all(np.isfinite(d), axis=1)]
        if len(d) >= da.shape[0] // 2:
            worst = np.maximum(worst, np.sqrt(np.mean(d * d, axis=0) / 2.0 * n_half / full.n_stars))
    return float(worst[0]), float(worst[1])


def zero_sigma(full: EffectivePsf, frames: list[EpsfFrame], stars: SyntheticStars, *,
               width_guess_px: float) -> tuple[float, float] | None:
    """The uncertainty (u, v), px, of the zero of ``full`` (the ePSF of all of ``frames``): the spread of the
    zeros of ePSFs built from every ``g``-th exposure, fitted to ``stars`` (:func:`synthetic_stars` of ``full``;
    the module's docstring); None where fewer than ``GROUPS_MIN`` groups would each hold ``EPSF_FINE_KNOTS_MIN``
    stars, or a group builds no ePSF."""
    g = min(GROUPS_MAX, len(frames), full.n_stars // EPSF_FINE_KNOTS_MIN)
    if g < GROUPS_MIN:
        return None
    groups = [build_epsf(frames[k::g], width_guess_px=width_guess_px) for k in range(g)]
    if any(g is None for g in groups):
        return None
    n_group = float(np.mean([g.n_stars for g in groups]))
    per_group = [g_fits for g_fits in (stars.fits(g) for g in groups)]
    worst = np.zeros(2)
    for k in range(len(stars.images)):
        zeros = np.array([np.nanmean(f[k], axis=0) for f in per_group])  # (GROUPS, 2)
        worst = np.maximum(worst, np.sqrt(np.var(zeros, axis=0, ddof=1) * n_group / full.n_stars))
    return float(worst[0]), float(worst[1])
