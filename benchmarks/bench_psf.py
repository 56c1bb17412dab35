"""Realistic PSFs (docs/targets.md, Centroids and identification; docs/star-path.md "PSF"): centroid rms over
the true PSF's Cramer-Rao bound (numerical Fisher information of the rendered table), side by side in one
run with photutils' PSF photometry.

For a defocused PSF (0.6 waves on the Qian camera), a focused Airy pattern (lambda/D = 2.25 px), the
defocused PSF behind a central obstruction of 0.3 (a sub-pixel ring) and an undersampled Airy pattern
(lambda/D = 1.35 px), the
effective PSF is calibrated once from 32 exposures (the chain's ``measure.psf_calibration_frames``) of one
field of 144 stars dithered by up to 3 px
(measure/epsf_repeatability.py ``calibrated_epsf``, as the chain does: the ePSF, its pixel-phase bias from
the dithers, its floor);
then for SNR 20, 50, 100, 300 each cell holds --stars stars at random sub-pixel phases (sky 50 e-, read
noise 5 e-, gain 1), measured by

- stellarframe epsf-fit: the calibrated ePSF, weighted Levenberg-Marquardt (measure/epsf.py);
- photutils PSFPhotometry: the *same* ePSF as an ``ImagePSF`` (so the two differ in the fit only),
  started from the same detections;
- stellarframe gaussian-fit with a free width per star (what the chain did before the ePSF).

Printed per cell: rms / CRLB for each, and the normalised std (error / stated sigma) of the ePSF fit.

    ./dev bench psf    (or: python benchmarks/bench_psf.py [--stars N])
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
from peers import have, missing_note

ROOT = Path(__file__).resolve().parents[1]
SKY_E, READ_E = 50.0, 5.0
#: the calibration's dithered exposures of one field, and the dither (px, uniform in each axis)
CALIBRATION_EXPOSURES, DITHER_PX = 32, 3.0
PSFS = {"defocused 0.6 waves": ['optics.psf="airy"', "optics.defocus_waves=0.6"],
        "Airy lambda/D 2.25 px": ['optics.psf="airy"', "optics.aperture_mm=3.0"],
        # a sub-pixel ring (a star tracker's obstructed, defocused lens) and an undersampled Airy core
        "defocused 0.6, obscured 0.3": ['optics.psf="airy"', "optics.defocus_waves=0.6", "optics.obscuration=0.3"],
        "Airy lambda/D 1.35 px": ['optics.psf="airy"', "optics.aperture_mm=5.0"]}


def _flux_for_snr(snr, sigma_px):
    """F with F / sqrt(F + 4 pi s^2 (B + r^2)) = snr (the Gaussian-aperture SNR, measure/crlb.py)."""
    a = 4 * np.pi * sigma_px**2 * (SKY_E + READ_E**2)
    return 0.5 * (snr**2 + np.sqrt(snr**4 + 4 * snr**2 * a))


def _image(psf, u, v, flux, size, rng):
    from stellarframe.render.psf import splat_table

    expected = splat_table((size, size), u, v, flux, psf, np.zeros(len(u), int), out=np.full((size, size), SKY_E))
    return rng.poisson(expected) + rng.normal(0.0, READ_E, expected.shape)


def _grid(n, spacing, rng):
    k = int(np.ceil(np.sqrt(n)))
    g = np.arange(n)
    return (30 + (g % k) * spacing + rng.random(n), 30 + (g // k) * spacing + rng.random(n), k * spacing + 60)


def _photutils(img, u0, v0, epsf):
    from astropy.table import Table
    from photutils.psf import ImagePSF, PSFPhotometry

    # photutils normalises an oversampled ImagePSF so that its samples sum to oversampling^2, as ours do
    model = ImagePSF(epsf.data, oversampling=epsf.oversampling)
    phot = PSFPhotometry(model, fit_shape=(7, 7), aperture_radius=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = phot(img - SKY_E, init_params=Table({"x": u0.astype(float), "y": v0.astype(float)}))
    return np.asarray(t["x_fit"], float), np.asarray(t["y_fit"], float)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--stars", type=int, default=200)
    ap.add_argument("--calibration-exposures", type=int, default=CALIBRATION_EXPOSURES,
                    help="dithered exposures of the calibration field (default %(default)s)")
    ap.add_argument("--smoke", action="store_true", help="the smallest sizes (the test suite's run): one PSF, two "
                    "calibration exposures, SNR 50, 20 stars")
    args = ap.parse_args(argv)
    if args.calibration_exposures < 2:
        # the calibration's halves (its own error) and the pixel-phase bias's out-of-sample dithers need two
        ap.error(f"--calibration-exposures {args.calibration_exposures}: expected at least 2 exposures")
    if args.smoke:
        args.stars = 20
    psfs = dict(list(PSFS.items())[:1]) if args.smoke else PSFS
    use_photutils = have("photutils")
    if not use_photutils:
        print(missing_note("photutils"))
    rows = []
    sys.path.insert(0, str(ROOT))
    from stellarframe.measure.centroid import measure_centroids
    from stellarframe.measure.crlb import crlb_centroid_table
    from stellarframe.measure.detect import detect_stars
    from stellarframe.measure.epsf import EpsfFrame, fit_epsf
    from stellarframe.measure.epsf_repeatability import calibrated_epsf
    from stellarframe.scenes.loader import load_scene
    from stellarframe.scenes.psf_profile import psf_model

    names = ("stellarframe epsf-fit",) + (("photutils PSFPhotometry",) if use_photutils else ()) + ("gaussian-fit (free width)",)
    print(f"rms / CRLB of the true PSF, {args.stars} stars per cell, sky {SKY_E:g} e-, read {READ_E:g} e-")
    print(f"{'PSF':22s} {'SNR':>4s} " + " ".join(f"{n:>26s}" for n in names) + "   epsf-fit normalised std")
    for label, sets in psfs.items():
        psf = psf_model(load_scene(ROOT / "scenes" / "qian-stellar.toml", sets))
        sigma = float(np.sqrt(psf.tables[0].second_moment_px2()))
        rng = np.random.default_rng(1)
        frames = []
        # the calibration: one field of 144 stars of log-uniform flux, exposed at CALIBRATION_EXPOSURES pointings
        # dithered by up to DITHER_PX (new sub-pixel phases), as pipeline/psf_calibration.py does
        u, v, size = _grid(144, 40, rng)
        flux = np.exp(rng.uniform(np.log(300), np.log(30000), u.size))
        for _ in range(2 if args.smoke else args.calibration_exposures):
            du, dv = rng.uniform(-DITHER_PX, DITHER_PX, 2)
            img = _image(psf, u + du, v + dv, flux, size, rng)
            det = detect_stars(img, psf_sigma_px=0.8, threshold_sigma=5.0)
            free = measure_centroids(img, det.u_px, det.v_px, rms=det.rms, background=det.background, psf_sigma_px=0.8,
                                     gain_e_per_adu=1.0, fit_sigma=True)
            frames.append(EpsfFrame(img, det.background, det.rms, 1.0, free, det.flags))
        epsf = calibrated_epsf(frames, width_guess_px=float(np.median(frames[0].centroids.sigma_psf_px)))
        pb = epsf.phase_bias
        print(f"{label}: ePSF of {epsf.n_stars} stars; pixel-phase bias "
              + ("not measured" if pb is None else
                 f"p = {pb.pvalue[0]:.1e} / {pb.pvalue[1]:.1e} (u / v), "
                 + ("taken off" if any(np.any(np.asarray(c) != 0) for c in pb.coefficients_px) else "not significant"))
              + "; floor " + ("not measured" if epsf.floor_measured_px is None else
                              f"{1e3 * epsf.floor_measured_px[0]:.2f} / {1e3 * epsf.floor_measured_px[1]:.2f} mpx, "
                              f"{epsf.floor_stars:.1f} stars carry it, "
                              + ("applied" if epsf.floor_px is not None else "not applied")))
        for snr in (50,) if args.smoke else (20, 50, 100, 300):
            u, v, size = _grid(args.stars, 30, rng)
            F = _flux_for_snr(snr, max(sigma, 0.5))
            img = _image(psf, u, v, np.full(u.size, F), size, rng)
            u0, v0 = np.rint(u).astype(int), np.rint(v).astype(int)
            rms, bkg = np.full(img.shape, np.sqrt(SKY_E + READ_E**2)), np.full(img.shape, SKY_E)
            bound2 = np.array([np.square(crlb_centroid_table(F, psf, SKY_E, READ_E, a - np.rint(a), b - np.rint(b)))
                               for a, b in zip(u, v)])
            c = fit_epsf(img, u0, v0, epsf, rms=rms, background=bkg, gain_e_per_adu=1.0)
            fits = [(c.u_px - u, c.v_px - v, c.ok)]
            if use_photutils:
                pu, pv = _photutils(img, u0, v0, epsf)
                fits.append((pu - u, pv - v, np.isfinite(pu)))
            g = measure_centroids(img, u0, v0, rms=rms, background=bkg, psf_sigma_px=max(sigma, 0.5), gain_e_per_adu=1.0,
                                  fit_sigma=True)
            cells = []
            for eu, ev, ok in fits + [(g.u_px - u, g.v_px - v, g.ok)]:
                cells.append(np.sqrt((eu[ok] ** 2 + ev[ok] ** 2).sum() / bound2[ok].sum()))
            z = np.r_[(c.u_px - u)[c.ok] / c.sigma_u_px[c.ok], (c.v_px - v)[c.ok] / c.sigma_v_px[c.ok]]
            print(f"{label:22s} {snr:4d} " + " ".join(f"{x:26.3f}" for x in cells) + f"   {z.std():.3f}")
            rows.append({"psf": label, "snr": snr, "stars": args.stars, "rms_over_crlb": dict(zip(names, map(float, cells))),
                         "epsf_normalised_std": float(z.std())})
    return rows


if __name__ == "__main__":
    main()
