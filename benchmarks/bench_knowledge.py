"""What the missing knowledge costs (docs/architecture.md "Knowledge boundary"): one frames campaign of a
stellar scene swept over ``measure.oracle`` (the study mode handed the truth, and the default chain that
knows only what an instrument team knows), printed side by side: per angle the predicted and the actual
(empirical) sigma, their ratio, and the bias z; with the global chi-square rejection rate.

    ./dev bench knowledge [--scene scenes/gopss-stellar.toml] [--trials 200] [--set table.key=value ...]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ANGLES = ("ra_cosdec", "dec", "swing")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "gopss-stellar.toml"))
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--smoke", action="store_true", help="the smallest sizes (the test suite's run): 3 frames")
    args = ap.parse_args(argv)
    if args.smoke:
        args.trials = 3
    from stellarframe.pipeline.campaign import parse_sweeps, run_campaign
    from stellarframe.scenes.loader import load_scene

    scene = load_scene(args.scene, args.set)
    with tempfile.TemporaryDirectory() as tmp:
        run_campaign(scene, Path(tmp) / "c", args.trials, parse_sweeps(["measure.oracle=true,false"]))
        summary = json.loads((Path(tmp) / "c" / "campaign.json").read_text())
    by = {bool(p["parameters"]["measure_oracle"]): p for p in summary["points"]}
    print(f"{Path(args.scene).name}, {args.trials} frames per chain " + " ".join(args.set))
    print(f"{'angle':10s} | {'oracle: predicted':>17s} {'actual':>8s} {'ratio':>6s} {'bias z':>6s} | "
          f"{'default: predicted':>18s} {'actual':>8s} {'ratio':>6s} {'bias z':>6s}")
    for a in ANGLES:
        cells = []
        for oracle in (True, False):
            g = by[oracle]["angles"][a]
            cells.append(f"{g['predicted_arcsec']:16.4f}\" {g['empirical_arcsec']:7.4f}\" "
                         f"{g['empirical_over_predicted']:6.3f} {g['bias_z']:+6.2f}")
        print(f"{a:10s} | {cells[0]} | {' ' * 1}{cells[1]}")
    for oracle in (True, False):
        p = by[oracle]
        rate = 100 * p["chi2_global_reject_rate_5pct"]
        verdict = "all tests pass" if not p["failed_tests"] else "FAILED: " + "; ".join(p["failed_tests"])
        print(f"{'oracle' if oracle else 'default'}: global chi-square rejects {rate:.1f} % of frames at alpha 5 %; {verdict}")
    return [{"chain": "oracle" if o else "default", "angles": by[o]["angles"], "failed_tests": by[o]["failed_tests"]}
            for o in (True, False)]


if __name__ == "__main__":
    main()
