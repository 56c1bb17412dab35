"""The calibrated ePSF's whole error, from the repeatability of its centroids between exposures.

Two ePSFs built from independent halves of the stars (measure/epsf.py) state the ePSF's noise as the median
star sees it. A bright star's fit weights the core, where the ePSF is least certain, so its centroid error
from the ePSF is larger than that; and what the spline cannot represent (both halves smooth a sharp core the
same way) the halves do not see at all. Either is a centroid bias that depends on the star's sub-pixel
phase and grows relative to the photon noise as the star brightens. A calibration team measures it the way
this module does: the same star imaged in two exposures at different pointings has different phases, so its
two centroids, carried into one frame by the smooth map between the exposures, differ by the noise the fits
state plus the ePSF's error at both phases.

``repeatability_floor``:

1. the ePSF built from one half of the exposures fits the other half's stars and vice versa, so no star's
   centroid comes from an ePSF that saw its pixels (out of sample);
2. each pair of exposures, one from each half, is matched (measure/exposure_pairs.py: nearest star within
   ``MATCH_PX`` after the median shift) and related by a 2-D polynomial of order ``MAP_ORDER`` per axis (the
   pointing change and the differential distortion it brings: exact to 2e-6 px on the Qian camera's field);
3. per axis, each displacement's variance is its two stated variances plus ``2 s^2``; the map is fitted by
   weighted least squares with those variances, and ``s^2`` is the root of the likelihood's score over every
   pair (SciPy's ``brentq``), each residual compared with what the fit expects of it, ``var (1 - h)`` with
   ``h`` its leverage; residuals beyond ``CLIP_SIGMA`` of that are dropped (blends, mismatches). The fit is
   written here rather than taken from scikit-image's ``PolynomialTransform``: the map must be weighted (the
   faint stars' noise, ~0.02 px, would otherwise move it by ~0.007 px at every star) and the leverages must
   be known, which the library does not return.

The floor (u, v) is the half-ePSFs' extra error over what their own halves state; the calibrated ePSF from
all the exposures (:func:`calibrated_epsf`) carries it scaled to its own star count and adds it to its model
error in quadrature (pipeline/psf_calibration.py), where at least ``FLOOR_STARS_MIN`` stars carry it; it is
recorded either way.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import brentq

from .centroid import Centroids
from .detect import FLAG_BLEND, FLAG_EDGE, FLAG_SATURATED
from .epsf import EffectivePsf, EpsfFrame, build_epsf, fit_epsf
from .epsf_exposure_groups import exposure_halves_sigma, synthetic_stars, zero_sigma
from .epsf_phase import combined, corrected, measure_phase_bias
from .exposure_pairs import map_monomials, match_exposures

__all__ = ["repeatability_floor", "calibrated_epsf", "CLIP_SIGMA", "PAIRS_MIN", "FLOOR_STARS_MIN"]

#: residuals beyond this many stated sigmas are not the ePSF's error (blends, mismatches)
CLIP_SIGMA = 5.0
#: fewer matched stars than this in all pairs: no floor is measured
PAIRS_MIN = 40
#: the floor is applied only where at least this many stars carry it: the likelihood weights each residual by
#: 1 / its variance^2, so the brightest few stars of a pair hold all its information, and they are the same
#: stars in every pair. On the Qian field (32 exposures) two stars did: the floor, scaled to the whole
#: calibration, came out 0 in u and 2.1 mpx in v (2.9 mpx for the half-ePSFs), while the true ePSF's error (its
#: fits to the rendered PSF at 256 phases) was 0.93 / 0.74 mpx beside the halves' 0.63 / 0.78
#: (docs/star-path.md "PSF"). Two stars' phase errors are not the ePSF's.
FLOOR_STARS_MIN = 10


def _matched(a: Centroids, b: Centroids, ok_a: np.ndarray, ok_b: np.ndarray):
    """The stars of exposure a found again in b: (design matrix (n, terms), displacement b - a (n, 2),
    stated variances of the displacement (n, 2)), or None when too few repeat."""
    ia, ib = match_exposures(a, b, ok_a, ok_b)
    if len(ia) == 0:
        return None
    X = map_monomials(np.c_[a.u_px[ia], a.v_px[ia]])
    if len(ia) <= 2 * X.shape[1]:
        return None
    var = np.c_[a.cov_px2[ia, 0, 0] + b.cov_px2[ib, 0, 0], a.cov_px2[ia, 1, 1] + b.cov_px2[ib, 1, 1]]
    return X, np.c_[b.u_px[ib] - a.u_px[ia], b.v_px[ib] - a.v_px[ia]], var


def _residuals(X: np.ndarray, y: np.ndarray, var: np.ndarray):
    """Weighted least-squares residuals of y (n,) on X (n, p) with variances var (n,), and their
    expected squares diag((I - H) Sigma (I - H)^T) = var (1 - h) for the weighted hat matrix H."""
    w = 1.0 / var
    A = X * np.sqrt(w)[:, None]
    Q, _ = np.linalg.qr(A)
    h = np.sum(Q * Q, axis=1)  # leverages of the weighted fit
    r = y - X @ np.linalg.lstsq(A, y * np.sqrt(w), rcond=None)[0]
    return r, var * (1.0 - h)


def _floor_axis(pairs: list, axis: int) -> float:
    """s^2 >= 0 (px^2) with which every exposure pair's residuals along ``axis`` have the variances their fit
    expects: the root of the likelihood's score sum (r^2 - e) / e^2 over s^2 (SciPy's ``brentq``); the map is
    refitted with the weights of each s^2 and residuals beyond CLIP_SIGMA of their expectation are dropped."""
    def parts(s2):
        out = []
        for X, dxy, var in pairs:
            keep = np.ones(len(X), bool)
            for _ in range(3):
                r, e = _residuals(X[keep], dxy[keep, axis], var[keep, axis] + 2.0 * s2)
                bad = np.abs(r) > CLIP_SIGMA * np.sqrt(e)
                if not bad.any():
                    break
                keep[np.nonzero(keep)[0][bad]] = False
            out.append((r, e))
        return out

    def score(s2):
        return float(sum(np.sum((r * r - e) / (e * e)) for r, e in parts(s2)))

    if score(0.0) <= 0.0:
        return 0.0
    hi = max(float(np.max([np.max(v[:, axis]) for _, _, v in pairs])), 1e-10)
    while score(hi) > 0.0:
        hi *= 4.0
    return brentq(score, 0.0, hi, xtol=1e-14, rtol=1e-8)


def _stars_carrying(pairs: list, axis: int) -> float:
    """How many stars carry the floor's information along ``axis``: per pair, the effective number of the
    score's weights 1 / var^2, ``(sum w)^2 / sum w^2``; the median over the pairs (the same stars repeat in
    every pair, so the pairs' count does not add to it)."""
    n = [np.sum(w) ** 2 / np.sum(w * w) for w in (1.0 / var[:, axis] ** 2 for _, _, var in pairs)]
    return float(np.median(n))


def repeatability_floor(fits_a: list[tuple[Centroids, np.ndarray]], fits_b: list[tuple[Centroids, np.ndarray]]
                        ) -> tuple[tuple[float, float], int, float] | None:
    """The ePSF's error not stated by its fits (u, v), px, the number of residuals that measured it and the
    number of stars that carry it (the smaller axis's, :func:`_stars_carrying`).

    Parameters
    ----------
    fits_a, fits_b : list of (Centroids, ok)
        Each exposure of one half fitted with the other half's ePSF (out of sample), and the stars that may
        take part (bright, isolated, unsaturated, fitted).

    Returns None when too few stars repeat (fewer than ``PAIRS_MIN``).
    """
    pairs = [m for ca, oka in fits_a for cb, okb in fits_b if (m := _matched(ca, cb, oka, okb)) is not None]
    n = sum(len(X) for X, _, _ in pairs)
    if n < PAIRS_MIN:
        return None
    s = tuple(float(np.sqrt(_floor_axis(pairs, k))) for k in range(2))
    return (s[0], s[1]), int(n), min(_stars_carrying(pairs, k) for k in range(2))


def _fit_out_of_sample(frames: list[EpsfFrame], epsf: EffectivePsf) -> list[tuple[Centroids, np.ndarray]]:
    out = []
    for fr in frames:
        c = fr.centroids
        u0, v0 = np.rint(c.u_px).astype(np.int64), np.rint(c.v_px).astype(np.int64)
        cen = fit_epsf(fr.image, u0, v0, epsf, rms=fr.rms, background=fr.background, gain_e_per_adu=fr.gain_e_per_adu)
        clean = (np.asarray(fr.flags) & (FLAG_SATURATED | FLAG_EDGE | FLAG_BLEND)) == 0
        out.append((cen, cen.ok & c.ok & clean))
    return out


def calibrated_epsf(frames: list[EpsfFrame], *, width_guess_px: float) -> EffectivePsf | None:
    """The ePSF of all the exposures with its whole error: its noise by halves of the stars
    (:func:`~.epsf.build_epsf`) and, with two exposures or more, by halves of the exposures
    (:mod:`.epsf_exposure_groups`, the larger of the two) with the uncertainty of its zero, its pixel-phase bias from the dithers
    (:mod:`.epsf_phase`, taken off every centroid it fits) and the floor the halves do not see beyond that,
    measured by the repeatability of out-of-sample centroids between exposures (alternate exposures build the
    two ePSFs). None when the exposures hold too few bright stars."""
    epsf = build_epsf(frames, width_guess_px=width_guess_px)
    if epsf is None or len(frames) < 2:
        return epsf
    half_a, half_b = frames[0::2], frames[1::2]
    ea = build_epsf(half_a, width_guess_px=width_guess_px)
    eb = build_epsf(half_b, width_guess_px=width_guess_px)
    if ea is None or eb is None:
        return epsf
    # the noise by halves of the exposures, which share no pixel (measure/epsf_exposure_groups.py); never less
    # than the halves of the stars state
    # both fit the same noise-free stars drawn from the whole ePSF (none without a bright star)
    stars = synthetic_stars(epsf, frames)
    if stars is not None:
        by_exposures = exposure_halves_sigma(epsf, ea, eb, stars)
        epsf = dataclasses.replace(epsf, star_halves_sigma_px=epsf.model_sigma_px,
                                   model_sigma_px=tuple(map(float, np.maximum(by_exposures, epsf.model_sigma_px))))
        # the zero's uncertainty, common to every star (a campaign that calibrates once sees it as a bias)
        epsf = dataclasses.replace(epsf, zero_sigma_px=zero_sigma(epsf, frames, stars, width_guess_px=width_guess_px))
    fits_a, fits_b = _fit_out_of_sample(half_a, eb), _fit_out_of_sample(half_b, ea)
    # the pixel-phase bias the dithers show (measure/epsf_phase.py), checked by a second round on the corrected
    # centroids; the floor is then what remains beyond it
    bias = measure_phase_bias([fits_a, fits_b])
    if bias is not None and any(np.any(np.asarray(c) != 0) for c in bias.coefficients_px):
        bias = combined(bias, measure_phase_bias([[(corrected(c, bias), ok) for c, ok in f] for f in (fits_a, fits_b)]))
        fits_a, fits_b = ([(corrected(c, bias), ok) for c, ok in f] for f in (fits_a, fits_b))
    epsf = dataclasses.replace(epsf, phase_bias=bias)
    got = repeatability_floor(fits_a, fits_b)
    if got is None:
        return epsf
    (fu, fv), n, carriers = got
    # The half-ePSFs' unstated error is taken to be their noise that the halves' median does not state (the
    # bright stars' share: their fits weight the core, where the ePSF is noisiest): it scales as 1 / stars,
    # so the ePSF of all the exposures carries it in the ratio of the star counts. (A smoothing error of the
    # spline would not scale; a 100-trial defocus campaign with the unscaled floor stated the centroid errors
    # 3-6 % too large, docs/star-path.md "PSF".)
    scale = float(np.sqrt(0.5 * (ea.n_stars + eb.n_stars) / epsf.n_stars))
    floor = (fu * scale, fv * scale)
    applied = carriers >= FLOOR_STARS_MIN
    return dataclasses.replace(epsf, floor_px=floor if applied else None, floor_residuals=n,
                               floor_measured_px=floor, floor_stars=carriers)
