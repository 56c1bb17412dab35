"""Attitude adjustment benchmarks (docs/targets.md, Attitude and predicted precision): speed of one solve
and of 10^4 batched trials, and the
Monte Carlo consistency table (empirical / predicted sigma, chi-square rejection rate).

    ./dev bench attitude        (or: python benchmarks/bench_attitude.py [--trials N])
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=2000)
    ap.add_argument("--smoke", action="store_true", help="the smallest sizes (the test suite's run)")
    args = ap.parse_args(argv)
    if args.smoke:
        args.trials = 20
    from stellarframe.adjust import precision as P
    from stellarframe.adjust.attitude import solve_attitude
    from stellarframe.adjust.batch import solve_attitude_batch
    from stellarframe.adjust.montecarlo import consistency
    from stellarframe.scenes.rotations import R_cam_from_icrs_qian, rotvec_matrix

    f, d = 125.63, 125.63 / 6
    R = R_cam_from_icrs_qian(*np.radians([120.0, 25.0, 3.0]))
    rng = np.random.default_rng(0)
    xy = rng.uniform(-d, d, (25, 2))
    X = np.concatenate([xy / f, np.ones((25, 1))], 1)
    s = (X / np.linalg.norm(X, axis=1, keepdims=True)) @ R
    cov = np.tile(np.eye(2) * 25e-6, (25, 1, 1))
    R0 = rotvec_matrix([1e-3, -1e-3, 2e-3]) @ R
    for _ in range(20):
        solve_attitude(s, xy[:, 0], xy[:, 1], cov, f, R0)
    ts = []
    for _ in range(200):
        t0 = time.perf_counter()
        solve_attitude(s, xy[:, 0], xy[:, 1], cov, f, R0)
        ts.append(time.perf_counter() - t0)
    single = statistics.median(ts)
    T = 200 if args.smoke else 10_000
    obs = xy[None] + rng.normal(0, 5e-3, (T, 25, 2))
    R0b = rotvec_matrix(rng.normal(0, 1e-3, (T, 3))) @ R
    tb = []
    for _ in range(5):
        t0 = time.perf_counter()
        solve_attitude_batch(s, obs, 5e-3, f, R0b)
        tb.append(time.perf_counter() - t0)
    rows = [{"work": "one solve, 25 stars", "median_s": single},
            {"work": f"{T} trials x 25 stars, batched", "median_s": statistics.median(tb)}]
    print(f"{'speed':48s} {'median':>10s}  target")
    print(f"{'one solve, 25 stars, with covariance':48s} {single * 1e3:8.3f} ms  <= 1 ms")
    print(f"{f'{T} trials x 25 stars, batched, with covariance':48s} {statistics.median(tb):8.3f} s   <= 2 s for 10000")
    print()
    print(f"Monte Carlo consistency, {args.trials} trials per cell, m0 = 5 um, f = {f} mm, d = f/6")
    print(f"{'n':>3s} {'dec0':>5s} | {'a cos d':>7s} {'delta':>7s} {'kappa':>7s} (+- {1 / np.sqrt(2 * (args.trials - 1)):.3f})"
          f" | chi2 reject (5 %) | predicted a cos d, d, k (\")")
    for n in (5, 9, 25):
        for dec in (0.0, 25.0, 70.0, 89.9):
            lay = P.layout_grid(n, d) if n in (9, 25) else np.random.default_rng(n).uniform(-d, d, (n, 2))
            r = consistency(lay, f, np.radians(120.0), np.radians(dec), np.radians(3.0), 5.0, args.trials,
                            seed=n + int(dec * 10))
            q = r.ratio
            p = r.predicted_arcsec
            rows.append({"stars": n, "dec_deg": dec, "trials": args.trials, "ratio": dict(q),
                         "chi2_reject_rate": r.chi2_reject_rate, "predicted_arcsec": dict(p)})
            print(f"{n:3d} {dec:5.1f} | {q['ra_cosdec']:7.3f} {q['dec']:7.3f} {q['swing']:7.3f}          "
                  f" | {100 * r.chi2_reject_rate:5.2f} % +- {100 * r.chi2_reject_sigma:.2f}  "
                  f" | {p['ra_cosdec']:.3f} {p['dec']:.3f} {p['swing']:.2f}")
    return rows


if __name__ == "__main__":
    main()
