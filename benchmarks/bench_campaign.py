"""Campaign benchmarks (docs/targets.md, Campaigns): throughput (trials/s) on 1 and 2 local Dask workers, the scaling
efficiency and a projection for 100 workers; and predicted vs actual precision over >= 2000 trials
for qian-stellar and gopss-stellar (windowed read-out) and a shorter full-frame campaign.

    ./dev bench campaign [--trials 2000] [--frames-trials 60] [--throughput-frames 200] [--throughput-windows 400]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _campaign(scene, trials, mode, workers, batch, out):
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "stellarframe.pipeline", "campaign", str(ROOT / "scenes" / scene),
                        "--trials", str(trials), "--mode", mode, "--workers", str(workers), "--batch-size", str(batch),
                        "--out", str(out)], capture_output=True, text=True)
    if r.returncode not in (0, 4):  # 4: finished, a statistical test failed (the table shows which)
        raise SystemExit(r.stderr)
    wall = time.perf_counter() - t0
    return wall, json.loads((Path(out) / "campaign.json").read_text())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=2000)
    ap.add_argument("--frames-trials", type=int, default=60)
    ap.add_argument("--throughput-frames", type=int, default=200,
                    help="whole-frame trials per throughput run (enough that the cluster's start is a small part)")
    ap.add_argument("--throughput-windows", type=int, default=400, help="windowed trials per throughput run")
    ap.add_argument("--smoke", action="store_true", help="the smallest sizes (the test suite's run): one worker, "
                    "a few trials, no precision campaign")
    a = ap.parse_args(argv)
    sizes = {"windows": 4, "frames": 2} if a.smoke else {"windows": a.throughput_windows, "frames": a.throughput_frames}
    workers = (1,) if a.smoke else (1, 2)
    if a.smoke:
        a.trials = a.frames_trials = 0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        print("Throughput (qian-stellar, analytic renderer; wall time of the whole command incl. cluster start)")
        print(f"{'mode':8s} {'workers':>7s} {'trials':>6s} {'wall s':>8s} {'trials/s':>9s} {'in-worker s/trial':>18s} "
              f"{'worker peak MB':>14s}")
        rates = {}
        for mode, n in sizes.items():
            for w in workers:
                wall, s = _campaign("qian-stellar.toml", n, mode, w, max(1, n // (4 * w)), Path(tmp) / f"t-{mode}-{w}")
                per = s["points"][0]["time_trial_s_median"]
                peak = s["points"][0]["worker_peak_rss_mb_max"]
                rates[(mode, w)] = n / wall
                print(f"{mode:8s} {w:7d} {n:6d} {wall:8.2f} {n / wall:9.2f} {per:18.4f} {peak:14.0f}")
                rows.append({"mode": mode, "workers": w, "trials": n, "wall_s": wall, "trials_per_s": n / wall,
                             "in_worker_s_per_trial": per, "worker_peak_rss_mb_max": peak})
            if len(workers) < 2:
                continue
            eff = rates[(mode, 2)] / (2 * rates[(mode, 1)])
            print(f"{mode:8s} scaling 1 -> 2 workers: efficiency {eff:.2f}; 100 workers (at that efficiency, "
                  f"cluster start excluded) ~ {100 * eff * 1 / per:.0f} trials/s")
        print("\nPredicted vs actual (empirical / predicted a-priori sigma, 95 % band)")
        for scene, mode, n in (("qian-stellar.toml", "windows", a.trials), ("gopss-stellar.toml", "windows", a.trials),
                               ("qian-stellar.toml", "frames", a.frames_trials)):
            if n <= 0:
                continue
            wall, s = _campaign(scene, n, mode, 2, max(1, n // 20), Path(tmp) / f"p-{scene}-{mode}")
            p = s["points"][0]
            ang = p["angles"]
            rows.append({"scene": scene, "mode": mode, "trials": n, "angles": ang, "wall_s": wall,
                         "chi2_global_reject_rate_5pct": p["chi2_global_reject_rate_5pct"],
                         "chi2_reject_rate_5pct": p["chi2_reject_rate_5pct"], "centroids": p.get("centroids"),
                         "failed_tests": p["failed_tests"]})
            print(f"{scene:20s} {mode:8s} {n:5d} trials  " + "  ".join(
                f"{k} {v['empirical_over_predicted']:.3f} [{v['band95'][0]:.3f}, {v['band95'][1]:.3f}]" for k, v in ang.items())
                + f"  global chi2 rejects {100 * p['chi2_global_reject_rate_5pct']:.1f} % (after snooping "
                  f"{100 * p['chi2_reject_rate_5pct']:.1f} %)  ({wall:.0f} s)")
    return rows


if __name__ == "__main__":
    main()
