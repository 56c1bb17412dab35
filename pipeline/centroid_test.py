"""Centroiding accuracy against the Cramer-Rao bound (``stellarframe centroid-test``).

Spots of a pixel-integrated Gaussian PSF at random sub-pixel phases are rendered through the
project's analytic renderer and detector model (sky, Poisson and read noise, gain), then measured
by each estimator from the peak pixel, with the background and noise maps of
:mod:`stellarframe.measure.background`. Reported per (sigma, SNR, estimator): rms error per axis,
the CRLB at the same phases (:mod:`stellarframe.measure.crlb`), their ratio, the pixel-phase bias
(S-curve: the largest mean error over 8 phase bins, with its own noise), and the spread of the
normalised errors (error / stated sigma: 1 when the stated covariance is honest).
"""

from __future__ import annotations

import numpy as np

from stellarframe.measure.background import background_maps
from stellarframe.measure.centroid import measure_centroids
from stellarframe.measure.crlb import crlb_centroid
from stellarframe.render.detector import apply_detector
from stellarframe.render.psf import splat_gaussian
from stellarframe.scenes.model import Detector

__all__ = ["flux_for_snr", "spot_field", "accuracy_cell", "ESTIMATORS"]

ESTIMATORS = ("gaussian-fit", "gaussian-fit-known-sigma", "windowed", "moments")


def flux_for_snr(snr: float, sigma_px: float, background_e: float, read_noise_e: float) -> float:
    """F with F / sqrt(F + 4 pi sigma^2 (B + r^2)) = snr."""
    n = 4 * np.pi * sigma_px**2 * (background_e + read_noise_e**2)
    return float((snr**2 + np.sqrt(snr**4 + 4 * snr**2 * n)) / 2)


def spot_field(sigma_px, flux_e, n_stars, *, background_e=100.0, read_noise_e=5.0, gain=1.0, seed=0):
    """An image (ADU, float) of ``n_stars`` isolated spots on a grid, and their true positions."""
    rng = np.random.default_rng(seed)
    step = int(np.ceil(16 * sigma_px)) + 10
    k = int(np.ceil(np.sqrt(n_stars)))
    size = k * step + step
    g = (np.arange(k) + 1) * step
    uu, vv = np.meshgrid(g, g)
    u = uu.ravel()[:n_stars] + rng.uniform(-0.5, 0.5, n_stars)
    v = vv.ravel()[:n_stars] + rng.uniform(-0.5, 0.5, n_stars)
    expected = splat_gaussian((size, size), u, v, np.full(n_stars, flux_e), sigma_px, 8.0,
                              out=np.full((size, size), background_e))
    det = Detector(quantum_efficiency=1.0, gain_e_per_adu=gain, read_noise_e=read_noise_e, full_well_e=1e12,
                   bits=32, sky_e_per_px=background_e, bias_adu=100.0)
    adu = apply_detector(expected, det, rng).adu.astype(np.float64)
    return adu, u, v


def accuracy_cell(sigma_px, snr, n_stars=256, *, background_e=100.0, read_noise_e=5.0, gain=1.0, seed=0,
                  estimators=ESTIMATORS, extra=None):
    """One cell of the accuracy table. ``extra``: {name: fn(image_minus_bkg, u0, v0, sigma) -> (u, v)}
    for outside estimators (benchmarks); returns {estimator: metrics}."""
    F = flux_for_snr(snr, sigma_px, background_e, read_noise_e)
    img, u, v = spot_field(sigma_px, F, n_stars, background_e=background_e, read_noise_e=read_noise_e,
                           gain=gain, seed=seed)
    bkg, rms = background_maps(img)
    u0, v0 = np.rint(u).astype(int), np.rint(v).astype(int)
    cr = np.array([crlb_centroid(F, sigma_px, background_e, read_noise_e, a, b)
                   for a, b in zip(u - u0, v - v0)])
    crlb_u, crlb_v = np.sqrt(np.mean(cr[:, 0] ** 2)), np.sqrt(np.mean(cr[:, 1] ** 2))
    out = {}
    results = {}
    for name in estimators:
        c = measure_centroids(img, u0, v0, rms=rms, background=bkg, method=name.replace("-known-sigma", ""),
                              psf_sigma_px=sigma_px, gain_e_per_adu=gain, fit_sigma=not name.endswith("known-sigma"))
        results[name] = (c.u_px, c.v_px, c.sigma_u_px, c.sigma_v_px)
    for name, fn in (extra or {}).items():
        uu, vv = fn(img - bkg, u0, v0, sigma_px)
        results[name] = (uu, vv, None, None)
    phase = u - u0
    bins = np.clip(((phase + 0.5) * 8).astype(int), 0, 7)
    for name, (uu, vv, su, sv) in results.items():
        eu, ev = uu - u, vv - v
        good = np.isfinite(eu) & np.isfinite(ev) & (np.abs(eu) < 3) & (np.abs(ev) < 3)
        eu, ev = eu[good], ev[good]
        rms_u, rms_v = float(np.sqrt(np.mean(eu**2))), float(np.sqrt(np.mean(ev**2)))
        means = np.array([eu[bins[good] == b].mean() for b in range(8) if np.any(bins[good] == b)])
        rec = {"rms_u_px": rms_u, "rms_v_px": rms_v, "crlb_px": float(np.sqrt(0.5 * (crlb_u**2 + crlb_v**2))),
               "ratio": float(np.sqrt(0.5 * (rms_u**2 + rms_v**2)) / np.sqrt(0.5 * (crlb_u**2 + crlb_v**2))),
               "bias_px": float(np.max(np.abs(means))), "bias_noise_px": float(rms_u / np.sqrt(max(good.sum() / 8, 1))),
               "n": int(good.sum()), "failed": int((~good).sum()), "flux_e": F}
        if su is not None:
            z = np.concatenate([eu / su[good], ev / sv[good]])
            rec["normalised_std"] = float(np.std(z))
        out[name] = rec
    return out


def phase_bias(sigma_px, method, *, n_phases=41, flux_e=1e6, background_e=100.0):
    """Noise-free S-curve: the estimator's error against the sub-pixel phase (u), (phases, errors)."""
    phases = np.linspace(-0.5, 0.5, n_phases)
    step = int(np.ceil(16 * sigma_px)) + 10
    size = (n_phases + 1) * step
    u = (np.arange(n_phases) + 1) * step + phases
    v = np.full(n_phases, size / 2.0) + 0.0
    img = splat_gaussian((size, size), u, v, np.full(n_phases, flux_e), sigma_px, 8.0,
                         out=np.full((size, size), background_e))
    bkg = np.full(img.shape, background_e)
    rms = np.full(img.shape, np.sqrt(background_e))
    c = measure_centroids(img, np.rint(u).astype(int), np.rint(v).astype(int), rms=rms, background=bkg,
                          method=method.replace("-known-sigma", ""), psf_sigma_px=sigma_px, gain_e_per_adu=1.0,
                          fit_sigma=not method.endswith("known-sigma"))
    return phases, c.u_px - u


def run_centroid_test(stage, sigmas, snrs, estimators, n_stars, background_e, read_noise_e, gain, seed):
    """Write accuracy.csv, accuracy.json and centroid_test.png into ``stage``; returns the rows."""
    from .outputs import write_csv, write_json
    from .report import pyplot

    rows = []
    curves = {}
    for s in sigmas:
        for m in estimators:
            curves[(s, m)] = phase_bias(s, m)
        for k, snr in enumerate(snrs):
            cell = accuracy_cell(s, snr, n_stars, background_e=background_e, read_noise_e=read_noise_e, gain=gain,
                                 seed=seed + 1000 * k + int(s * 100), estimators=estimators)
            for m, r in cell.items():
                rows.append({"estimator": m, "sigma_px": s, "snr": snr, **r,
                             "phase_bias_noise_free_px": float(np.max(np.abs(curves[(s, m)][1])))})
    cols = {k: [r.get(k, np.nan) for r in rows] for k in rows[0]}
    write_csv(stage / "accuracy.csv", cols)
    write_json(stage / "accuracy.json", {"settings": {"background_e": background_e, "read_noise_e": read_noise_e,
                                                      "gain_e_per_adu": gain, "stars_per_cell": n_stars, "seed": seed},
                                         "rows": rows})
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    for s in sigmas:
        for m in estimators:
            rr = [r for r in rows if r["sigma_px"] == s and r["estimator"] == m]
            ax[0].plot([r["snr"] for r in rr], [r["ratio"] for r in rr], "o-", label=f"{m}, sigma {s} px")
            ph, e = curves[(s, m)]
            ax[1].plot(ph, e, "-", label=f"{m}, sigma {s} px")
    ax[0].axhline(1.0, color="k", lw=0.8); ax[0].set_xscale("log"); ax[0].set_yscale("log")
    ax[0].set_xlabel("SNR"); ax[0].set_ylabel("rms error / CRLB"); ax[0].legend(fontsize=6)
    ax[1].set_xlabel("sub-pixel phase (px)"); ax[1].set_ylabel("noise-free error (px)"); ax[1].set_title("S-curve")
    fig.tight_layout(); fig.savefig(stage / "centroid_test.png"); plt.close(fig)
    return rows
