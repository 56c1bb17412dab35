"""Centroiding benchmarks (docs/targets.md, Centroids and identification), side by side in one run with SEP and photutils:

1. Accuracy: rms / CRLB for SNR 10, 20, 50, 100, 300 and sigma 0.5, 0.7, 1.0, 1.5 px, random sub-pixel
   phases, --stars spots per cell (>= 200), sky 100 e-, read noise 5 e-, gain 1: stellarframe's
   gaussian-fit, windowed and moments, SEP ``winpos`` and photutils ``centroid_2dg``; plus the
   noise-free pixel-phase bias (S-curve amplitude) of each of ours.
2. Throughput on a 4096^2 image with 1000 Gaussian stars (sigma 1 px): stellarframe background +
   detection + gaussian-fit centroids against SEP background + extract + winpos (medians).

    ./dev bench centroid
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from peers import have, missing_note


def _sep_winpos(img_sub, u0, v0, sigma):
    import sep

    x, y, flag = sep.winpos(np.ascontiguousarray(img_sub, np.float64), u0.astype(float), v0.astype(float),
                            np.full(len(u0), np.sqrt(sigma**2 + 1 / 12)))
    return x, y


def _photutils_2dg(img_sub, u0, v0, sigma):
    import warnings

    from photutils.centroids import centroid_2dg

    h = max(3, int(np.ceil(3 * sigma)))
    uu, vv = np.empty(len(u0)), np.empty(len(u0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for k, (a, b) in enumerate(zip(u0, v0)):
            cut = img_sub[b - h:b + h + 1, a - h:a + h + 1]
            cx, cy = centroid_2dg(cut)
            uu[k], vv[k] = a - h + cx, b - h + cy
    return uu, vv


def accuracy(stars, sigmas=(0.5, 0.7, 1.0, 1.5), snrs=(10, 20, 50, 100, 300)):
    from stellarframe.pipeline.centroid_test import accuracy_cell, phase_bias

    extra = {}
    for name, fn, module in (("SEP winpos", _sep_winpos, "sep"), ("photutils 2dg", _photutils_2dg, "photutils")):
        if have(module):
            extra[name] = fn
        else:
            print(missing_note(module))
    names = ("gaussian-fit", "gaussian-fit-known-sigma", "windowed", "moments") + tuple(extra)
    rows = []
    print(f"Accuracy: rms / CRLB, {stars} spots per cell (ratio noise ~ {1 / np.sqrt(4 * stars):.3f}), "
          "sky 100 e-, read 5 e-; S-curve = noise-free phase bias (px)")
    print(f"{'sigma':>5s} {'SNR':>4s} " + " ".join(f"{n[:14]:>14s}" for n in names) + "  normalised std (gaussian-fit)")
    worst = 0.0
    for s in sigmas:
        for snr in snrs:
            cell = accuracy_cell(s, snr, stars, seed=int(100 * s) + snr, extra=extra)
            rows.append({"sigma_px": s, "snr": snr, "stars": stars, "rms_over_crlb": {n: cell[n]["ratio"] for n in names}})
            worst = max(worst, min(cell["gaussian-fit"]["ratio"], cell["gaussian-fit-known-sigma"]["ratio"]))
            print(f"{s:5.1f} {snr:4d} " + " ".join(f"{cell[n]['ratio']:14.3f}" for n in names)
                  + f"  {cell['gaussian-fit']['normalised_std']:.3f}")
        sc = {m: float(np.max(np.abs(phase_bias(s, m)[1]))) for m in ("gaussian-fit", "gaussian-fit-known-sigma",
                                                                       "windowed", "moments")}
        print(f"{s:5.1f}  S-curve " + " ".join(f"{m} {v:.1e}" for m, v in sc.items()))
    print(f"worst best-estimator rms/CRLB: {worst:.3f} (goal <= 1.05)")
    return rows


def throughput(repeat, N=1000, S=4096):
    from stellarframe.measure.centroid import measure_centroids
    from stellarframe.measure.detect import detect_stars
    from stellarframe.render.psf import splat_gaussian

    rng = np.random.default_rng(0)
    u = rng.uniform(20, S - 20, N)
    v = rng.uniform(20, S - 20, N)
    flux = 10 ** rng.uniform(3, 5, N)
    img = rng.poisson(splat_gaussian((S, S), u, v, flux, 1.0, out=np.full((S, S), 100.0))).astype(np.float32)
    img += rng.normal(0, 5, img.shape).astype(np.float32)

    def ours():
        d = detect_stars(img, psf_sigma_px=1.0, threshold_sigma=5.0)
        c = measure_centroids(img, d.u_px, d.v_px, rms=d.rms, background=d.background, psf_sigma_px=1.0,
                              gain_e_per_adu=1.0)
        return len(c.u_px)

    def theirs():
        import sep

        data = img.astype(np.float64)
        b = sep.Background(data)
        sub = data - b
        obj = sep.extract(sub, 5.0, err=b.globalrms)
        x, y, f = sep.winpos(sub, obj["x"], obj["y"], np.full(len(obj), 1.0))
        return len(obj)

    res = {}
    runs = [("stellarframe (bkg + detect + gaussian-fit)", ours)]
    if have("sep"):
        runs.append(("SEP (bkg + extract + winpos)", theirs))
    else:
        print(missing_note("sep"))
    for name, fn in runs:
        n = fn()
        ts = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        res[name] = (statistics.median(ts), n)
    print(f"\nThroughput: {S}^2, {N} stars, sigma 1 px; median of {repeat}")
    base = res.get("SEP (bkg + extract + winpos)", (float("nan"),))[0]
    for k, (t, n) in res.items():
        print(f"{k:44s} {t:7.3f} s  ({n} objects)  x SEP {t / base:.2f}")
    return [{"work": k, "median_s": t, "objects": n, "x_sep": t / base} for k, (t, n) in res.items()]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--stars", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--smoke", action="store_true", help="the smallest sizes (the test suite's run)")
    a = ap.parse_args(argv)
    if a.smoke:
        return {"accuracy": accuracy(20, (1.0,), (20,)), "throughput": throughput(1, 50, 512)}
    return {"accuracy": accuracy(a.stars), "throughput": throughput(a.repeat)}


if __name__ == "__main__":
    main()
