"""The effective PSF (measure/epsf.py) and the numerical Cramer-Rao bound of a PSF table (measure/crlb.py):
the bound against the Gaussian closed form, and the ePSF fit of a defocused and of an Airy PSF, built from
calibration exposures, against the bound and its own stated errors (bands from the number of stars).

The chain's calibration (measure/epsf_repeatability.py ``calibrated_epsf``: 32 exposures of one field
dithered by a few px, so the ePSF's pixel-phase bias can be seen and taken off, measure/epsf_phase.py) is
checked on those two and on the two that the halves alone did not meet (docs/star-path.md "PSF"): the
defocused image behind a central obstruction of 0.3 (a sub-pixel ring: mean z^2 1.83 before) and an
undersampled Airy pattern of lambda/D = 1.35 px (mean z^2 1.41 before)."""

import numpy as np
import pytest
from scipy import stats

from stellarframe.scenes.loader import load_scene

from ..conftest import SCENES

#: the numerical Fisher bound of a Gaussian table against the closed form: the table's 1/8 px cells
#: change the pixel values by ~3e-3 of the peak, the bound by ~0.1 %
FISHER_REL_TOL = 5e-3
#: docs/targets.md: the ePSF estimator's centroid rms within 1.10x the true PSF's bound at SNR >= 20
RMS_OVER_CRLB_MAX = 1.10
SNR_MIN = 20.0
#: two-sided 99.9 % bands for the normalised errors' variance and mean, from the number of stars
ALPHA = 1e-3

SKY_E = 50.0
READ_E = 5.0


def _psf(*extra):
    from stellarframe.scenes.psf_profile import psf_model

    sc = load_scene(SCENES / "qian-stellar.toml", ['optics.psf="airy"', *extra])
    return psf_model(sc)


def _frame(psf, seed, n_side=12, spacing=40):
    """A synthetic exposure: n_side^2 stars on a jittered grid, fluxes log-uniform 300-30000 e-."""
    from stellarframe.render.psf import splat_table

    rng = np.random.default_rng(seed)
    n = n_side * n_side
    size = n_side * spacing + 40
    g = np.arange(n)
    u = 20 + (g % n_side) * spacing + rng.uniform(0, 1, n) + spacing / 2
    v = 20 + (g // n_side) * spacing + rng.uniform(0, 1, n) + spacing / 2
    flux = np.exp(rng.uniform(np.log(300), np.log(30000), n))
    expected = splat_table((size, size), u, v, flux, psf, np.zeros(n, int), out=np.full((size, size), SKY_E))
    img = rng.poisson(expected) + rng.normal(0.0, READ_E, expected.shape)
    return img, u, v, flux


def _measure(img):
    from stellarframe.measure.centroid import measure_centroids
    from stellarframe.measure.detect import detect_stars

    det = detect_stars(img, psf_sigma_px=0.8, threshold_sigma=5.0)
    free = measure_centroids(img, det.u_px, det.v_px, rms=det.rms, background=det.background, psf_sigma_px=0.8,
                             gain_e_per_adu=1.0, fit_sigma=True)
    return det, free


def test_numerical_fisher_matches_the_gaussian_closed_form():
    from stellarframe.measure.crlb import crlb_centroid, crlb_centroid_table
    from stellarframe.scenes.psf_profile import PsfModel, gaussian_table

    psf = PsfModel((gaussian_table(1.3),), 1.0, 1.0, "Gaussian")
    for uf, vf in ((0.0, 0.0), (0.23, -0.31), (-0.41, 0.12)):
        a = crlb_centroid(5000, 1.3, SKY_E, READ_E, uf, vf, half_px=9)
        b = crlb_centroid_table(5000, psf, SKY_E, READ_E, uf, vf)
        assert b == pytest.approx(a, rel=FISHER_REL_TOL)


#: the PSFs the ePSF fit is checked on: a star tracker's defocused lens (0.6 waves on the Qian camera, a
#: 2.8 px disk) and a well-sampled focused Airy pattern (lambda/D = 2.25 px: a 3 mm aperture)
PSFS = {"defocused": ["optics.defocus_waves=0.6"], "airy": ["optics.defocus_waves=0.0", "optics.aperture_mm=3.0"]}


@pytest.fixture(scope="module", params=sorted(PSFS))
def calibrated_fit(request):
    """Normalised centroid errors of every star of three fresh exposures fitted with the ePSF calibrated from
    four others, and the squared errors and true-PSF bounds of those with SNR >= SNR_MIN."""
    from stellarframe.measure.epsf import EPSF_FINE_KNOTS_MIN, EpsfFrame, build_epsf

    psf = _psf(*PSFS[request.param])
    frames = []
    for seed in range(4):  # the calibration exposures
        img = _frame(psf, 100 + seed)[0]
        det, free = _measure(img)
        frames.append(EpsfFrame(img, det.background, det.rms, 1.0, free, det.flags))
    epsf = build_epsf(frames, width_guess_px=float(np.median(free.sigma_psf_px[free.ok])))
    assert epsf is not None and epsf.n_stars >= EPSF_FINE_KNOTS_MIN
    return _scored_on_fresh_exposures(psf, epsf)


def _scored_on_fresh_exposures(psf, epsf):
    """Three fresh exposures (seeds 0-2) fitted with ``epsf``: every matched star's normalised errors, and the
    squared errors and true-PSF bounds of those with SNR >= SNR_MIN."""
    from stellarframe.measure.crlb import crlb_centroid_table
    from stellarframe.measure.epsf import fit_epsf
    from stellarframe.measure.identify import match_nearest

    z, err2, bound2 = [], [], []
    for seed in range(3):
        img, u, v, flux = _frame(psf, seed)
        det, _ = _measure(img)
        c = fit_epsf(img, det.u_px, det.v_px, epsf, rms=det.rms, background=det.background, gain_e_per_adu=1.0)
        m = match_nearest(c.u_px, c.v_px, u, v, 1.5)
        d, t = m.det[c.ok[m.det]], m.cat[c.ok[m.det]]
        z += [(c.u_px[d] - u[t]) / c.sigma_u_px[d], (c.v_px[d] - v[t]) / c.sigma_v_px[d]]
        bright = c.snr[d] >= SNR_MIN
        for k, tk in zip(d[bright], t[bright]):
            bu, bv = crlb_centroid_table(flux[tk], psf, SKY_E, READ_E, u[tk] - np.rint(u[tk]), v[tk] - np.rint(v[tk]))
            err2 += [(c.u_px[k] - u[tk]) ** 2, (c.v_px[k] - v[tk]) ** 2]
            bound2 += [bu**2, bv**2]
    return np.concatenate(z), np.array(err2), np.array(bound2)


def _assert_near_bound(err2, bound2):
    rms_over_crlb = np.sqrt(err2.sum() / bound2.sum())
    assert rms_over_crlb <= RMS_OVER_CRLB_MAX, rms_over_crlb


def _assert_unbiased(z):
    assert abs(z.mean()) <= stats.norm.ppf(1 - ALPHA / 2) * z.std() / np.sqrt(z.size)


def _assert_states_errors(z):
    lo, hi = stats.chi2.ppf([ALPHA / 2, 1 - ALPHA / 2], z.size) / z.size
    assert lo <= np.mean(z**2) <= hi, (np.mean(z**2), lo, hi, z.size)


@pytest.mark.slow
def test_calibrated_epsf_fit_is_near_the_true_psf_bound(calibrated_fit):
    _assert_near_bound(*calibrated_fit[1:])


@pytest.mark.slow
def test_calibrated_epsf_fit_errors_are_unbiased(calibrated_fit):
    _assert_unbiased(calibrated_fit[0])


@pytest.mark.slow
def test_calibrated_epsf_fit_states_its_errors(calibrated_fit):
    _assert_states_errors(calibrated_fit[0])


#: the chain's calibration is checked on four PSFs: the two above, the defocused one behind a central
#: obstruction of 0.3 (a sub-pixel ring) and an undersampled Airy core (lambda/D = 1.35 px: a 5 mm aperture)
DITHERED_PSFS = {**PSFS, "obscured ring": ["optics.defocus_waves=0.6", "optics.obscuration=0.3"],
                 "undersampled airy": ["optics.defocus_waves=0.0", "optics.aperture_mm=5.0"]}
#: the calibration: exposures of one field (the chain's default, measure.psf_calibration_frames: with 8 the obscured
#: ring's rms was 1.100x the bound, its ePSF's noise), dithered uniformly by up to this many px per axis
DITHERED_EXPOSURES, DITHER_PX = 32, 3.0


@pytest.fixture(scope="module", params=sorted(DITHERED_PSFS))
def dithered_fit(request):
    """As :func:`calibrated_fit`, with the chain's calibration: the ePSF of 32 dithered exposures of one
    field, its pixel-phase bias taken off and its floor measured (``calibrated_epsf``)."""
    from stellarframe.measure.epsf import EpsfFrame
    from stellarframe.measure.epsf_repeatability import calibrated_epsf
    from stellarframe.render.psf import splat_table

    psf = _psf(*DITHERED_PSFS[request.param])
    _, u, v, flux = _frame(psf, 100)
    size = int(u.max() + 40)
    rng = np.random.default_rng(7)
    frames = []
    for _ in range(DITHERED_EXPOSURES):
        du, dv = rng.uniform(-DITHER_PX, DITHER_PX, 2)
        expected = splat_table((size, size), u + du, v + dv, flux, psf, np.zeros(u.size, int),
                               out=np.full((size, size), SKY_E))
        img = rng.poisson(expected) + rng.normal(0.0, READ_E, expected.shape)
        det, free = _measure(img)
        frames.append(EpsfFrame(img, det.background, det.rms, 1.0, free, det.flags))
    epsf = calibrated_epsf(frames, width_guess_px=float(np.median(frames[0].centroids.sigma_psf_px)))
    assert epsf is not None and epsf.phase_bias is not None and epsf.floor_measured_px is not None
    assert epsf.zero_sigma_px is not None
    # scored at the bright stars' flux, one of the two at which the zero's sigma is stated (the larger of the two)
    zero_z = _true_zero_px(psf, epsf, float(np.quantile(flux, 0.9))) / np.asarray(epsf.zero_sigma_px)
    return (*_scored_on_fresh_exposures(psf, epsf), zero_z)  # fresh exposures of other fields


#: phases per axis of the true PSF's noise-free stars that score the calibrated ePSF's zero
ZERO_SCORE_PHASES = 12


def _true_zero_px(psf, epsf, flux_e):
    """The calibrated ePSF's zero error (u, v), px: its fits' mean offset from noise-free stars of the true PSF
    at ZERO_SCORE_PHASES^2 phases (a scoring step that reads the truth)."""
    from stellarframe.measure.epsf import fit_epsf
    from stellarframe.render.psf import splat_table

    step, n = 30, ZERO_SCORE_PHASES
    ph = (np.arange(n) + 0.5) / n - 0.5
    pu, pv = (a.ravel() for a in np.meshgrid(ph, ph))
    u = step + (np.arange(pu.size) % n) * step + pu
    v = step + (np.arange(pu.size) // n) * step + pv
    size = (n + 1) * step
    img = splat_table((size, size), u, v, np.full(u.size, flux_e), psf, np.zeros(u.size, int),
                      out=np.full((size, size), SKY_E))
    c = fit_epsf(img, np.rint(u), np.rint(v), epsf, rms=np.full((size, size), READ_E),
                 background=np.full((size, size), SKY_E), gain_e_per_adu=1.0)
    assert c.ok.all()
    return np.array([np.mean(c.u_px - u), np.mean(c.v_px - v)])


@pytest.mark.slow
def test_dithered_calibration_fit_is_near_the_true_psf_bound(dithered_fit):
    _assert_near_bound(*dithered_fit[1:3])


@pytest.mark.slow
def test_dithered_calibration_fit_is_unbiased_and_states_its_errors(dithered_fit):
    _assert_unbiased(dithered_fit[0])
    _assert_states_errors(dithered_fit[0])


@pytest.mark.slow
def test_dithered_calibration_states_the_uncertainty_of_its_zero(dithered_fit):
    """The zero's true error over its stated sigma (measure/epsf_exposure_groups.py ``zero_sigma``) is a unit
    normal per axis: within the two-sided 1 - ALPHA quantile (3.29). Over six independent calibrations each of
    the defocused and the Airy PSF (docs/star-path.md "PSF") the mean z^2 was 0.68 and 0.87."""
    assert np.all(np.abs(dithered_fit[3]) <= stats.norm.ppf(1 - ALPHA / 2)), dithered_fit[3]


#: the halo test: a focused Airy pattern (lambda/D = 2.25 px, whose 1/r^3 halo holds ~1 % of the peak beyond the
#: ePSF's cut-out) at SNR ~ 900, where the fitted background's halo level (~280 e-) is 3.7x the sky's variance
#: (75 e^2), as on the Qian Airy campaign's brightest stars (3.1x); N_HALO_STARS x 2 normalised errors
HALO_FLUX_E, N_HALO_STARS = 1.0e6, 400


def _edge_levelled_epsf(psf):
    """The true PSF as the ePSF builder leaves it: pixel-integrated, sampled every 1 / EPSF_OVERSAMPLING px
    out to the builder's cut-out, with the level at the cut-out's edge taken off (the builder's samples are
    taken above each star's fitted local background, which holds the halo beyond the cut). No error of its
    own: what remains in a fit is the noise model's."""
    import dataclasses

    from stellarframe.measure.epsf import EPSF_OVERSAMPLING, _normalised
    from stellarframe.scenes.psf_profile import table_stamps

    o, half = EPSF_OVERSAMPLING, 5
    n = 2 * half * o + 1
    data = np.empty((n, n))
    c = 100
    for a in range(o):
        for b in range(o):
            # a star at c - a/o, c - b/o puts the pixel c + i at offset i + a/o (and the same along v)
            st, c0, r0 = table_stamps(psf.tables[0], np.array([c - a / o]), np.array([c - b / o]), 1.0)
            cols = np.arange(-half, half + 1) + c - c0[0]
            rows = np.arange(-half, half + 1) + c - r0[0]
            block = st[0][np.ix_(rows, cols)]
            ia, ib = np.arange(a, n, o), np.arange(b, n, o)
            data[np.ix_(ib, ia)] = block[: len(ib), : len(ia)]
    g = (np.arange(n) - half * o) / o
    edge = np.maximum(np.abs(g)[None, :], np.abs(g)[:, None]) >= half - 1e-9
    e = _normalised(np.clip(data - data[edge].mean(), 0.0, None), 1)
    return dataclasses.replace(e, n_stars=1)


def test_a_bright_stars_halo_is_photon_noise_in_the_stated_errors():
    """The fitted local background of an ePSF fit holds the halo beyond the cut-out (~1 % of an Airy peak);
    its photons are noise like the star's. With the photon noise taken above the fitted background instead of
    the sky, the normalised errors' mean square was 1.37 here (band 0.84-1.17), 1.05 with it above the sky
    (docs/star-path.md "PSF")."""
    from stellarframe.measure.epsf import fit_epsf
    from stellarframe.render.psf import splat_table

    psf = _psf("optics.defocus_waves=0.0", "optics.aperture_mm=3.0")
    epsf = _edge_levelled_epsf(psf)
    rng = np.random.default_rng(11)
    n_side, spacing = 20, 60
    size = n_side * spacing + 60
    g = np.arange(N_HALO_STARS)
    u = 30 + (g % n_side) * spacing + rng.uniform(0, 1, g.size)
    v = 30 + (g // n_side) * spacing + rng.uniform(0, 1, g.size)
    expected = splat_table((size, size), u, v, np.full(g.size, HALO_FLUX_E), psf, np.zeros(g.size, int),
                           out=np.full((size, size), SKY_E))
    img = rng.poisson(expected) + rng.normal(0.0, READ_E, expected.shape)
    rms, sky = np.full(img.shape, np.hypot(np.sqrt(SKY_E), READ_E)), np.full(img.shape, SKY_E)
    c = fit_epsf(img, np.rint(u), np.rint(v), epsf, rms=rms, background=sky, gain_e_per_adu=1.0)
    assert c.ok.all() and np.median(c.snr) > 600
    z = np.r_[(c.u_px - u) / c.sigma_u_px, (c.v_px - v) / c.sigma_v_px]
    _assert_states_errors(z)
