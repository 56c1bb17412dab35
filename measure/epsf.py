"""The frame's effective PSF, built from its own bright stars, and the fit of every star with it.

The effective PSF (ePSF; Anderson & King 2000, PASP 112, 1360) is the PSF convolved with the pixel's
response, sampled finer than the pixels: its value at an offset (dx, dy) from a star is the fraction
of the star's light the pixel centred there records, whatever the optics, defocus, jitter or
intra-pixel response made it. It is built (:func:`build_epsf`, Anderson & King's iteration with a
least-squares spline surface) from the bright, isolated, unsaturated stars of one or more exposures;
nothing about the true PSF is used.

Every star is then fitted with the ePSF by weighted Levenberg-Marquardt (:func:`~.centroid.fit_windows_lm`):
parameters (u, v, F, B), model ``F E(x - u, y - v) + B`` with ``E`` the ePSF's bicubic spline and its
exact derivatives, weights from the measured background noise plus the star's photon noise; the
covariance is the inverse Fisher information. The ePSF's own error (built from a few dozen noisy
stars) is not in that covariance: docs/star-path.md "PSF" gives its size.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np
from scipy import special
from scipy.interpolate import RectBivariateSpline

from .centroid import Centroids, extract_windows, fit_windows_lm, moment_centre
from .detect import FLAG_BLEND, FLAG_EDGE, FLAG_SATURATED

__all__ = ["EffectivePsf", "EpsfFrame", "build_epsf", "fit_epsf", "EPSF_ITERATIONS", "EPSF_OVERSAMPLING",
           "EPSF_SNR_MIN", "EPSF_STARS_MIN", "EPSF_STARS_MAX", "EPSF_FINE_KNOTS_MIN", "EPSF_EDGE_MARGIN_PX",
           "PhaseBias", "phase_basis", "PHASE_HARMONICS"]

#: ePSF knots and samples per pixel (Anderson & King use 4)
EPSF_OVERSAMPLING = 6
#: build / refit rounds
EPSF_ITERATIONS = 3
#: stars needed for the fine knots of the core (fewer: every 1/2 px); each half of the split that
#: measures the ePSF's own error must have enough too
EPSF_FINE_KNOTS_MIN = 200
#: the core's knots: every 1 / EPSF_CORE_KNOTS_PER_PX px within EPSF_CORE_PX of the centre
EPSF_CORE_KNOTS_PER_PX = 4
EPSF_CORE_PX = 2.0
#: px of cut-out beyond the fit's window: the least-squares spline is ill-determined within a knot or two of the
#: samples' edge, and a star half-way between pixels puts its window's far column 3.5 px out, where the 4 px
#: cut-out of a 0.9 px-wide Airy core ended: those stars erred by 30 mpx and the ePSF fit's rms at SNR 300 was
#: 2.7x the bound (1.3x with the margin; ./dev bench psf)
EPSF_EDGE_MARGIN_PX = 1
#: stars brighter than this (Gaussian-fit SNR) build the ePSF
EPSF_SNR_MIN = 30.0
#: fewer than this: no ePSF (the frame has too few bright stars)
EPSF_STARS_MIN = 8
#: the brightest this many build it (more cost time and add little)
EPSF_STARS_MAX = 80


@dataclass(frozen=True, eq=False)
class EffectivePsf:
    """An ePSF: ``data`` (n, n) samples at 1 / ``oversampling`` px, centred, normalised so that a
    unit-flux star's pixels sum to 1; the stars it was built from and whether the builder converged."""

    data: np.ndarray
    oversampling: int
    n_stars: int
    converged: bool
    width_px: float  # rms width along an axis (px), from the samples
    n_frames: int = 1
    #: the ePSF's noise as a centroid error (u, v), px: by halves of the stars (build_epsf), or for a calibration
    #: of several exposures by halves of the exposures (measure/epsf_exposure_groups.py)
    model_sigma_px: tuple = (0.0, 0.0)
    #: the estimate by halves of the stars, kept when model_sigma_px is the exposures' (px); None: the same
    star_halves_sigma_px: tuple | None = None
    #: the uncertainty of the ePSF's zero (u, v), px: a shift common to every star it fits, like a principal-point
    #: error (measure/epsf_exposure_groups.py); None: not measured
    zero_sigma_px: tuple | None = None
    #: the error the halves do not see (what the spline cannot represent), px, by the repeatability of the
    #: centroids between exposures (measure/epsf_repeatability.py); None: not measured
    floor_px: tuple | None = None
    floor_residuals: int = 0
    #: the floor as measured, applied or not, and how many stars carried it (measure/epsf_repeatability.py)
    floor_measured_px: tuple | None = None
    floor_stars: float = 0.0
    #: the centroids' pixel-phase bias (dithered calibration exposures, measure/epsf_phase.py); None: not measured
    phase_bias: PhaseBias | None = None

    @property
    def half_px(self) -> float:
        return 0.5 * (self.data.shape[0] - 1) / self.oversampling

    def spline(self) -> RectBivariateSpline:
        n = self.data.shape[0]
        x = (np.arange(n) - 0.5 * (n - 1)) / self.oversampling
        return RectBivariateSpline(x, x, self.data, kx=3, ky=3)

    def record(self) -> dict:
        return {"method": f"effective PSF (Anderson & King, spline knots every 1/{self.oversampling} px) of "
                          f"{self.n_stars} stars in {self.n_frames} exposure(s)", "n_stars": self.n_stars,
                "n_frames": self.n_frames, "converged": self.converged, "width_px": self.width_px,
                "model_sigma_px": list(self.model_sigma_px),
                "star_halves_sigma_px": None if self.star_halves_sigma_px is None else list(self.star_halves_sigma_px),
                "zero_sigma_px": None if self.zero_sigma_px is None else list(self.zero_sigma_px),
                "repeatability_floor_px": None if self.floor_px is None else list(self.floor_px),
                "repeatability_residuals": self.floor_residuals,
                "repeatability_floor_measured_px": None if self.floor_measured_px is None else list(self.floor_measured_px),
                "repeatability_floor_stars": self.floor_stars,
                "phase_bias": None if self.phase_bias is None else self.phase_bias.record()}

    def centroid_sigma_px(self) -> np.ndarray:
        """The ePSF's whole error as a centroid error (u, v), px: its noise and its floor in quadrature.

        The floor is measured beyond what the half-ePSFs' star halves state, so it adds to the star halves'
        estimate; where the noise comes from halves of the exposures, which see part of what the floor sees,
        the larger of the two totals is the error (measure/epsf_exposure_groups.py)."""
        floor = np.zeros(2) if self.floor_px is None else np.asarray(self.floor_px, float)
        model = np.asarray(self.model_sigma_px, float)
        if self.star_halves_sigma_px is None:
            return np.hypot(model, floor)
        return np.maximum(model, np.hypot(np.asarray(self.star_halves_sigma_px, float), floor))


#: harmonics of the pixel-phase bias model (:class:`PhaseBias`)
PHASE_HARMONICS = 3


def phase_basis(phase_along_px, phase_across_px) -> np.ndarray:
    """The pixel-phase bias model's design (n, 2 PHASE_HARMONICS) for the bias along one axis: sin(2 pi k p) and
    sin(2 pi k p) cos(2 pi q), k = 1..PHASE_HARMONICS, p the phase along the axis and q across it (px, in
    [-1/2, 1/2]). For a PSF symmetric under a half turn the bias is odd in p and even in q, zero at whole and half
    pixels: these are the lowest terms of its Fourier series."""
    p = 2 * np.pi * np.asarray(phase_along_px, float)
    q = 2 * np.pi * np.asarray(phase_across_px, float)
    s = [np.sin(k * p) for k in range(1, PHASE_HARMONICS + 1)]
    return np.stack(s + [x * np.cos(q) for x in s], axis=-1)


@dataclass(frozen=True, eq=False)
class PhaseBias:
    """The pixel-phase bias of an ePSF's centroids, measured from dithered exposures (measure/epsf_phase.py):
    a centroid fitted with the ePSF is ``true + phase_basis(phases) @ coefficients`` per axis, so
    :func:`fit_epsf` subtracts it. ``coefficients_px`` (2, 2 PHASE_HARMONICS) per axis (u, v), zero where the
    bias was not significant; ``covariance_px2`` (2, 2 K, 2 K) their covariances; ``chi2`` and ``pvalue`` per
    axis the test of the coefficients against zero; ``residuals`` the displacements that measured them."""

    coefficients_px: tuple
    covariance_px2: tuple
    chi2: tuple
    pvalue: tuple
    residuals: int
    #: the test of what remains after the correction (a second round on corrected centroids); NaN: not run
    residual_pvalue: tuple = (float("nan"), float("nan"))

    def bias_px(self, u_px, v_px) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(bias along u, bias along v, variance of each from the coefficients' covariance) at positions (N,)."""
        pu = np.asarray(u_px, float) - np.rint(u_px)
        pv = np.asarray(v_px, float) - np.rint(v_px)
        Bu, Bv = phase_basis(pu, pv), phase_basis(pv, pu)
        cu, cv = (np.asarray(c, float) for c in self.coefficients_px)
        Cu, Cv = (np.asarray(c, float) for c in self.covariance_px2)
        applied = [np.any(cu != 0), np.any(cv != 0)]
        var_u = np.einsum("ni,ij,nj->n", Bu, Cu, Bu) if applied[0] else np.zeros(len(pu))
        var_v = np.einsum("ni,ij,nj->n", Bv, Cv, Bv) if applied[1] else np.zeros(len(pv))
        return Bu @ cu, Bv @ cv, np.stack([var_u, var_v], 1)

    def record(self) -> dict:
        return {"model": f"sin(2 pi k p) [1, cos(2 pi q)], k = 1..{PHASE_HARMONICS}, per axis",
                "coefficients_px": [list(map(float, c)) for c in self.coefficients_px],
                "sigma_px": [list(map(float, np.sqrt(np.diag(np.asarray(c))))) for c in self.covariance_px2],
                "chi2": list(self.chi2), "pvalue": list(self.pvalue), "residuals": self.residuals,
                "residual_pvalue": list(self.residual_pvalue),
                "applied": [bool(np.any(np.asarray(c) != 0)) for c in self.coefficients_px]}


@dataclass(frozen=True, eq=False)
class EpsfFrame:
    """One exposure's share of an ePSF: the image, its background and noise maps (H, W), e-/ADU, its
    detections' first centroids (a free-width Gaussian fit, :class:`~.centroid.Centroids`, N) and their
    detection flags (N,)."""

    image: np.ndarray
    background: np.ndarray
    rms: np.ndarray
    gain_e_per_adu: float | None
    centroids: Centroids
    flags: np.ndarray


def _bright_isolated(fr: EpsfFrame, half: int, snr_min: float, n_max: int) -> np.ndarray:
    """Indices of the frame's bright, isolated, unsaturated, well-fitted stars (brightest first)."""
    from scipy.spatial import cKDTree

    c = fr.centroids
    u, v = np.asarray(c.u_px, float), np.asarray(c.v_px, float)
    f = np.asarray(fr.flags)
    H, W = fr.image.shape
    inside = (u > half + 1) & (u < W - half - 2) & (v > half + 1) & (v < H - half - 2)
    xy = np.c_[u, v]
    nn = cKDTree(xy).query(xy, k=2)[0][:, 1] if len(xy) > 1 else np.full(len(xy), np.inf)
    sel = c.ok & inside & (c.snr >= snr_min) & ((f & (FLAG_SATURATED | FLAG_EDGE | FLAG_BLEND)) == 0) & (nn > 2 * half)
    idx = np.nonzero(sel)[0]
    return idx[np.argsort(-c.snr[idx])[:n_max]]


def build_epsf(frames, *, width_guess_px: float, snr_min: float = EPSF_SNR_MIN, n_min: int = EPSF_STARS_MIN,
               n_max: int = EPSF_STARS_MAX, iterations: int = EPSF_ITERATIONS) -> EffectivePsf | None:
    """The ePSF of a camera from the bright stars of one or more exposures (:class:`EpsfFrame`).

    Anderson & King's (2000) iteration: every pixel of every chosen star is a sample of the ePSF at its
    offset from the star, ``(pixel - B) / F``; the ePSF is the weighted least-squares cubic B-spline
    surface through all samples (knots every 1 / EPSF_OVERSAMPLING px, SciPy's ``LSQBivariateSpline``;
    weights from the background noise and the star's photon noise), recentred so that its centre of point
    symmetry is at zero (:func:`_symmetry_centred`); the stars are refitted with it (:func:`fit_epsf`) and the samples redrawn.
    Written here rather than taken from photutils' ``EPSFBuilder``: on these frames its smoothing
    kernels sharpened a defocused core by 10-25 % even at SNR 1000, and unsmoothed it left bright stars'
    centroids 1.5-3x their stated errors (docs/star-path.md "PSF").

    ``n_max`` stars per exposure at most; ``width_guess_px`` (a Gaussian width) sizes the cut-outs.
    None: fewer than ``n_min`` stars qualify.
    """
    from scipy.interpolate import LSQBivariateSpline

    # the cut-out reaches EPSF_EDGE_MARGIN_PX beyond what fit_epsf's window asks of it (3 widths + half a pixel)
    half = max(4, int(np.ceil(4.0 * width_guess_px))) + EPSF_EDGE_MARGIN_PX
    chosen = [(fr, _bright_isolated(fr, half, snr_min, n_max)) for fr in frames]
    n = sum(len(k) for _, k in chosen)
    if n < n_min:
        return None
    # per frame: the chosen stars' windows, fitted parameters (u, v, F, B) starting from the Gaussian fit
    wins, rmss, skies, stars = [], [], [], []
    for fr, k in chosen:
        c = fr.centroids
        u0, v0 = np.rint(c.u_px[k]).astype(np.int64), np.rint(c.v_px[k]).astype(np.int64)
        wins.append(extract_windows(fr.image, u0, v0, half))
        rmss.append(extract_windows(fr.rms, u0, v0, half, fill=np.inf))
        skies.append(extract_windows(fr.background, u0, v0, half, fill=0.0))
        stars.append(np.c_[c.u_px[k] - u0, c.v_px[k] - v0, c.flux[k], c.background[k]])
    off = np.arange(-half, half + 1, dtype=float)
    # interior knots inside the sampled square |dx|, |dy| < half - 1/2 (knots beyond the samples leave the
    # spline undetermined there); a single frame's few dozen stars get knots every 1/2 px
    reach = half - 0.5
    if n >= EPSF_FINE_KNOTS_MIN:
        # fine knots in the core, where the pixel-convolved profile bends sharply (knots every 1/3 px
        # overshot a defocused core by 3 % even on exact samples, every 1/4 px by 1 %), coarse in the wings
        # where the samples carry little signal and fine knots only fit noise
        core = np.arange(-EPSF_CORE_PX, EPSF_CORE_PX + 1e-9, 1.0 / EPSF_CORE_KNOTS_PER_PX)
        wing = np.arange(EPSF_CORE_PX + 0.5, reach - 1e-9, 0.5)
        knots = np.r_[-wing[::-1], core, wing]
    else:
        knots = np.arange(-reach + 0.5, reach - 1e-9, 0.5)
    g = np.arange(-half, half + 1e-9, 1.0 / EPSF_OVERSAMPLING)
    r = np.maximum(np.abs(g[None, :]), np.abs(g[:, None]))

    def surface(take) -> EffectivePsf:
        """The spline ePSF through the samples of the stars ``take`` (a boolean array per frame), recentred."""
        xs, ys, zs, ws = [], [], [], []
        for (fr, _k), win, rw, sky, p, t in zip(chosen, wins, rmss, skies, stars, take):
            win, rw, sky, p = win[t], rw[t], sky[t], p[t]
            gain = fr.gain_e_per_adu
            dx = np.broadcast_to(off[None, None, :] - p[:, 0, None, None], win.shape)
            dy = np.broadcast_to(off[None, :, None] - p[:, 1, None, None], win.shape)
            # the photon noise of the light above the sky (the fitted background also holds the halo beyond the
            # cut-out, which is photons too: measure/centroid.py fit_windows_lm)
            var = rw**2 + (np.maximum(win - sky, 0.0) / gain if gain else 0.0)
            ok = np.isfinite(win) & np.isfinite(var) & (var > 0) & (np.abs(dx) < reach) & (np.abs(dy) < reach)
            F = p[:, 2, None, None]
            xs.append(dx[ok]); ys.append(dy[ok])
            zs.append(np.broadcast_to((win - p[:, 3, None, None]) / F, win.shape)[ok])
            ws.append(np.broadcast_to(F / np.sqrt(np.where(var > 0, var, 1.0)), win.shape)[ok])
        x, y, z, w = (np.concatenate(a) for a in (xs, ys, zs, ws))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # FITPACK's rank warning: the cut's corners hold few samples
            spl = LSQBivariateSpline(y, x, z, knots, knots, w=w, kx=3, ky=3)
        e = _normalised(np.where(r <= reach, spl(g, g), 0.0), len(chosen))
        return _symmetry_centred(e, r <= reach, min(EPSF_CORE_PX + 0.5, reach))

    def refit(e: EffectivePsf) -> list:
        out = []
        for (fr, k), in zip(chosen):
            c = fr.centroids
            u0, v0 = np.rint(c.u_px[k]).astype(np.int64), np.rint(c.v_px[k]).astype(np.int64)
            cen = fit_epsf(fr.image, u0, v0, e, rms=fr.rms, background=fr.background, gain_e_per_adu=fr.gain_e_per_adu)
            out.append((np.c_[cen.u_px - u0, cen.v_px - v0, cen.flux, cen.background], cen.ok))
        return out

    def iterate(take) -> tuple[EffectivePsf, list]:
        """Build and refit ``iterations`` times from the stars ``take``, each star starting from its
        Gaussian-fit place (so the halves below are built independently)."""
        for st, s0 in zip(stars, start):
            st[:] = s0
        e = surface(take)
        for _ in range(iterations - 1):
            for st, (p, ok) in zip(stars, refit(e)):
                st[ok] = p[ok]
            e = surface(take)
        return e, refit(e)

    start = [st.copy() for st in stars]
    # the ePSF's own error, by halves: two ePSFs built independently from alternate stars; each half's
    # error has twice the variance of the whole's, so a star's centroid difference between them has four
    # times it
    model = np.zeros(2)
    if n >= 2 * n_min:
        parity = np.cumsum([0] + [len(k) for _, k in chosen])
        half_a = [((np.arange(len(k)) + parity[i]) % 2) == 0 for i, (_, k) in enumerate(chosen)]
        fa, fb = iterate(half_a)[1], iterate([~t for t in half_a])[1]
        d = np.concatenate([(pa - pb)[oka & okb, :2] for (pa, oka), (pb, okb) in zip(fa, fb)])
        if len(d) >= n_min:
            # robust: the median of d^2 over chi^2_1's median (0.4549), so that a star one half-ePSF fit
            # lost does not set every star's error
            model = np.sqrt(np.median(d**2, axis=0) / (2 * special.gammaincinv(0.5, 0.5)) / 4.0)
    epsf, _ = iterate([np.ones(len(k), bool) for _, k in chosen])
    return dataclasses.replace(epsf, n_stars=int(n), model_sigma_px=(float(model[0]), float(model[1])))


def _symmetry_centred(e: EffectivePsf, keep: np.ndarray, core_px: float) -> EffectivePsf:
    """The ePSF shifted so that its centre of point symmetry is at zero: the (du, dv) that minimise
    ``sum (E(d + x) - E(d - x))^2`` over the core |x|, |y| <= core_px (SciPy's ``least_squares``).

    The optical PSFs a stellar camera has (Airy, obstructed, defocused, jittered, smeared along a line) and
    the pixel's response are symmetric under a half turn, and a symmetric image's centre of symmetry is
    its centre of light: so this zero is the star's place. It rests on the steep core, which every sample
    of every star constrains; the centre of light of the samples rests on the noisy wings, and the mean
    offset from Gaussian fits on their phase-dependent biases (a common shift of every centroid, ~1e-3 px
    from 600 stars, that biases every attitude the calibration serves). A comatic PSF (asymmetric) would
    need the centre-of-light definition instead.
    """
    from scipy.optimize import least_squares

    g = (np.arange(e.data.shape[0]) - 0.5 * (e.data.shape[0] - 1)) / e.oversampling
    sp = RectBivariateSpline(g, g, e.data, kx=3, ky=3)
    x = g[np.abs(g) <= core_px]
    X, Y = np.meshgrid(x, x)
    X, Y = X.ravel(), Y.ravel()

    def odd(d):
        return sp.ev(d[1] + Y, d[0] + X) - sp.ev(d[1] - Y, d[0] - X)

    du, dv = least_squares(odd, np.zeros(2), x_scale=0.01, xtol=1e-12, ftol=1e-14).x
    return _normalised(np.where(keep, sp(g + dv, g + du), 0.0), e.n_frames)


def _normalised(data: np.ndarray, n_frames: int) -> EffectivePsf:
    """An ePSF record from samples: scaled so a unit star's pixels sum to 1, its rms width measured."""
    o = EPSF_OVERSAMPLING
    x = (np.arange(data.shape[0]) - 0.5 * (data.shape[0] - 1)) / o
    e = data / data.sum() * o * o
    m = e.sum(axis=0)
    width = float(np.sqrt(max((m * x * x).sum() / m.sum() - 1.0 / 12.0, 1e-6)))
    return EffectivePsf(e, o, 0, True, width, n_frames)


def fit_epsf(image: np.ndarray, u0, v0, epsf: EffectivePsf, *, rms: np.ndarray, background: np.ndarray,
             gain_e_per_adu: float | None = None, saturation_adu: float | None = None, max_iter: int = 30) -> Centroids:
    """Centroids of stars detected at integer pixels (u0, v0) (N,) fitted with the ePSF; ``Centroids`` as the
    Gaussian fit gives them (``sigma_psf_px`` holds the ePSF's rms width)."""
    u0 = np.asarray(u0, np.int64)
    v0 = np.asarray(v0, np.int64)
    n = u0.size
    half = int(min(max(3, np.ceil(3.0 * epsf.width_px)), np.floor(epsf.half_px) - 1))
    size = 2 * half + 1
    P = size * size
    win = extract_windows(image, u0, v0, half)
    bw = extract_windows(background, u0, v0, half, fill=0.0)
    rw = extract_windows(rms, u0, v0, half, fill=np.inf)
    bkg0 = bw[:, half, half]
    valid = np.isfinite(win)
    if saturation_adu is not None:
        valid &= win < saturation_adu
    var_b = rw**2
    data = np.where(valid, win, 0.0).reshape(n, P)
    wts_b = np.where(valid & np.isfinite(var_b), 1.0 / np.where(var_b > 0, var_b, np.inf), 0.0).reshape(n, P)
    hm = min(half, 2)
    core = np.where(valid, win, bkg0[:, None, None])[:, half - hm:half + hm + 1, half - hm:half + hm + 1]
    _, F, du, dv = moment_centre(core, bkg0[:, None, None], hm)
    p = np.stack([np.clip(np.nan_to_num(du), -1, 1), np.clip(np.nan_to_num(dv), -1, 1),
                  np.maximum(np.nan_to_num(F), 1e-3), bkg0], 1)
    spline = epsf.spline()
    off = np.arange(-half, half + 1, dtype=float)
    gx = np.broadcast_to(off[None, :], (size, size)).ravel()  # column offsets of the window's pixels
    gy = np.broadcast_to(off[:, None], (size, size)).ravel()

    def model_and_jac(p):
        k = len(p)
        x = (gx[None, :] - p[:, 0:1]).ravel()
        y = (gy[None, :] - p[:, 1:2]).ravel()
        # RectBivariateSpline's first axis is the data's rows (y), its second the columns (x)
        E = spline.ev(y, x).reshape(k, P)
        Ex = spline.ev(y, x, dy=1).reshape(k, P)
        Ey = spline.ev(y, x, dx=1).reshape(k, P)
        F_ = p[:, 2:3]
        m = F_ * E + p[:, 3:4]
        J = np.empty((k, 4, P))
        J[:, 0] = -F_ * Ex
        J[:, 1] = -F_ * Ey
        J[:, 2] = E
        J[:, 3] = 1.0
        return m, J

    def clip(pn):
        pn[:, 0:2] = np.clip(pn[:, 0:2], -half, half)

    # the photon noise of all the light above the frame's sky, the halo the fitted background takes included
    p, cov, good = fit_windows_lm(data, wts_b, p, model_and_jac, clip, 4, gain_e_per_adu, max_iter, sky=bkg0)
    ok = good & (p[:, 2] > 0) & (np.abs(p[:, 0]) < half - 0.5) & (np.abs(p[:, 1]) < half - 0.5)
    flux = p[:, 2]
    snr = flux / np.sqrt(np.where(np.isfinite(cov[:, 2, 2]) & (cov[:, 2, 2] > 0), cov[:, 2, 2], np.inf))
    # the ePSF's own error adds to every centroid's (it is common to the stars, so the pixel noise's
    # covariance alone would overstate what a bright star's centroid is worth)
    cov_uv = cov[:, :2, :2] + np.diag(np.square(epsf.centroid_sigma_px()))[None]
    u, v = u0 + p[:, 0], v0 + p[:, 1]
    if epsf.phase_bias is not None:
        # the calibrated pixel-phase bias off, and the uncertainty of its coefficients on (common to the stars)
        bu, bv, var = epsf.phase_bias.bias_px(u, v)
        u, v = u - bu, v - bv
        cov_uv = cov_uv + var[:, :, None] * np.eye(2)[None]
    return Centroids(u, v, cov_uv, flux, snr, p[:, 3], np.full(n, epsf.width_px), ok)
