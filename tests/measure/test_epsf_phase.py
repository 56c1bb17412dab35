"""The pixel-phase bias of an ePSF's centroids from dithered exposures (measure/epsf_phase.py): recovered on
synthetic centroid sets that carry a known bias, not invented where there is none, and removed from a
defocused ePSF's centroids end to end (the calibration the chain runs, measure/epsf_repeatability.py)."""

import numpy as np

from stellarframe.measure.centroid import Centroids
from stellarframe.measure.epsf import PHASE_HARMONICS, phase_basis
from stellarframe.measure.epsf_phase import PHASE_TEST_ALPHA, corrected, measure_phase_bias

#: stars per exposure, exposures per group, groups: a calibration sequence's halves
N_STARS, N_FRAMES, N_GROUPS = 150, 4, 2
#: the injected bias (px): along u, 4 mpx in the first harmonic and 2 mpx in the second (a defocused ring's
#: Gaussian-start bias measured 4 and 2 mpx); along v none
BIAS_U_PX = np.array([0.004, 0.002, 0.0, 0.0, 0.0, 0.0])
#: each recovered coefficient within this many of its stated sigmas (two-sided 99.9 %)
Z_BAND = 3.29
#: draws for the false-alarm rate with no bias: the test of each axis is at PHASE_TEST_ALPHA (1e-3), so 40
#: draws x 2 axes may raise at most 2 false alarms (binomial p of 3 or more ~ 1e-4)
DRAWS, FALSE_ALARMS_MAX = 40, 2


def _groups(seed, bias_u):
    rng = np.random.default_rng(seed)
    truth = rng.uniform(100, 2000, (N_STARS, 2))
    sigma = np.where(rng.uniform(size=N_STARS) < 0.3, 0.002, rng.uniform(0.01, 0.03, N_STARS))
    groups = []
    for _ in range(N_GROUPS):
        g = []
        for _ in range(N_FRAMES):
            p = truth + rng.uniform(-3, 3, 2) + 1e-8 * (truth - 1000.0) ** 2  # a dither and a distortion change
            ph = p - np.rint(p)
            p = p + np.c_[phase_basis(ph[:, 0], ph[:, 1]) @ bias_u, np.zeros(N_STARS)]
            p = p + rng.normal(0, 1, p.shape) * sigma[:, None]
            cov = np.zeros((N_STARS, 2, 2))
            cov[:, 0, 0] = cov[:, 1, 1] = sigma**2
            n = N_STARS
            g.append((Centroids(p[:, 0], p[:, 1], cov, np.ones(n), np.ones(n), np.zeros(n), np.ones(n),
                                np.ones(n, bool)), np.ones(n, bool)))
        groups.append(g)
    return groups


def test_a_known_bias_is_recovered_within_its_sigmas():
    b = measure_phase_bias(_groups(1, BIAS_U_PX))
    assert b is not None and b.pvalue[0] < PHASE_TEST_ALPHA
    cu = np.asarray(b.coefficients_px[0])
    su = np.sqrt(np.diag(np.asarray(b.covariance_px2[0])))
    assert cu.shape == (2 * PHASE_HARMONICS,)
    assert np.all(np.abs(cu - BIAS_U_PX) <= Z_BAND * su), (cu, su)
    assert np.all(np.asarray(b.coefficients_px[1]) == 0.0) or b.pvalue[1] < PHASE_TEST_ALPHA
    # taking it off leaves no significant bias
    again = measure_phase_bias([[(corrected(c, b), ok) for c, ok in g] for g in _groups(1, BIAS_U_PX)])
    assert again.pvalue[0] > PHASE_TEST_ALPHA


def test_no_bias_is_rarely_claimed():
    alarms = sum(p < PHASE_TEST_ALPHA for k in range(DRAWS) for p in measure_phase_bias(_groups(100 + k, 0 * BIAS_U_PX)).pvalue)
    assert alarms <= FALSE_ALARMS_MAX


def test_a_defocused_epsf_calibrated_from_dithers_loses_its_phase_bias():
    """The chain's calibration (8 dithered exposures of 144 stars) on a defocused ring: the dithers find the
    bias the Gaussian start leaves in the ePSF and the fits are corrected; on noise-free stars at a grid of
    phases the systematic centroid error falls well below the uncorrected ePSF's."""
    from stellarframe.measure.centroid import measure_centroids
    from stellarframe.measure.detect import detect_stars
    from stellarframe.measure.epsf import EpsfFrame, fit_epsf
    from stellarframe.measure.epsf_repeatability import calibrated_epsf
    from stellarframe.render.psf import splat_table
    from stellarframe.scenes.loader import load_scene
    from stellarframe.scenes.psf_profile import psf_model

    from ..conftest import SCENES

    psf = psf_model(load_scene(SCENES / "qian-stellar.toml", ['optics.psf="airy"', "optics.defocus_waves=0.6"]))
    rng = np.random.default_rng(1)
    k = 12
    g = np.arange(k * k)
    u, v, size = 30 + (g % k) * 40 + rng.random(g.size), 30 + (g // k) * 40 + rng.random(g.size), k * 40 + 60
    flux = np.exp(rng.uniform(np.log(300), np.log(30000), g.size))
    frames = []
    for _ in range(8):
        du, dv = rng.uniform(-3, 3, 2)
        expected = splat_table((size, size), u + du, v + dv, flux, psf, np.zeros(g.size, int),
                               out=np.full((size, size), 50.0))
        img = rng.poisson(expected) + rng.normal(0.0, 5.0, expected.shape)
        det = detect_stars(img, psf_sigma_px=0.8, threshold_sigma=5.0)
        free = measure_centroids(img, det.u_px, det.v_px, rms=det.rms, background=det.background, psf_sigma_px=0.8,
                                 gain_e_per_adu=1.0, fit_sigma=True)
        frames.append(EpsfFrame(img, det.background, det.rms, 1.0, free, det.flags))
    epsf = calibrated_epsf(frames, width_guess_px=float(np.median(frames[0].centroids.sigma_psf_px)))
    assert epsf.phase_bias is not None and min(epsf.phase_bias.pvalue) < PHASE_TEST_ALPHA
    # noise-free targets at a 10 x 10 grid of phases
    ph = np.linspace(-0.5, 0.5, 11)[:-1]
    pu, pv = (a.ravel() for a in np.meshgrid(ph, ph))
    tu, tv = 30 + (np.arange(100) % 10) * 30 + pu, 30 + (np.arange(100) // 10) * 30 + pv
    img = splat_table((360, 360), tu, tv, np.full(100, 1e6), psf, np.zeros(100, int), out=np.full((360, 360), 50.0))
    ones, sky = np.ones(img.shape), np.full(img.shape, 50.0)
    import dataclasses

    rms_mpx = []
    for e in (dataclasses.replace(epsf, phase_bias=None), epsf):
        c = fit_epsf(img, np.rint(tu).astype(int), np.rint(tv).astype(int), e, rms=ones, background=sky)
        rms_mpx.append(1e3 * np.sqrt(np.mean((c.u_px - tu) ** 2 + (c.v_px - tv) ** 2) / 2))
    before, after = rms_mpx
    # measured: 3.9 mpx before, 1.6 after (what is left is the ePSF's noise from 8 x 144 stars)
    assert after < 0.5 * before, rms_mpx
