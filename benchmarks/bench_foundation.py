"""Foundation benchmarks (docs/targets.md, Foundation): catalogue load, cone search, forward-model throughput, and the
wall time of ``stellarframe run scenes/qian-stellar.toml``. Prints a table of medians.

    ./dev bench foundation        (or: python benchmarks/bench_foundation.py [--repeat N])
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _median_time(fn, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), ts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--smoke", action="store_true", help="the smallest sizes (the test suite's run)")
    args = ap.parse_args(argv)
    if args.smoke:
        args.repeat = 1
    from stellarframe.scenes.catalog import load_hipparcos
    from stellarframe.scenes.forward import ForwardModel
    from stellarframe.scenes.loader import load_scene
    from stellarframe.scenes.timescales import parse_epoch_utc

    rows = []
    with tempfile.TemporaryDirectory() as cache:
        os.environ["STELLARFRAME_CACHE"] = cache
        cold, _ = _median_time(lambda: load_hipparcos(use_cache=False), args.repeat)
        load_hipparcos()  # writes the cache
        warm, _ = _median_time(load_hipparcos, max(args.repeat, 10))
    rows.append(("catalogue load, parse hip2.dat (117,955 stars)", f"{cold * 1e3:.0f} ms", "median"))
    rows.append(("catalogue load, binary cache", f"{warm * 1e3:.1f} ms", "target < 500 ms"))
    cat = load_hipparcos()
    epoch = parse_epoch_utc("2026-06-01T00:00:00")
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(200, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    it = iter(centres)
    cone, _ = _median_time(lambda: cat.cone(next(it), np.radians(10.0), epoch, 7.0), 10 if args.smoke else 100)
    rows.append(("cone search, 10 deg radius, Hp <= 7, with pmsafe", f"{cone * 1e3:.2f} ms",
                 f"median of {10 if args.smoke else 100}"))
    scene = load_scene(ROOT / "scenes" / "qian-stellar.toml")
    fm = ForwardModel(scene)
    n = 10_000 if args.smoke else 1_000_000
    stars = cat.by_hip(cat.hip[:n], epoch)
    k = len(stars)
    t_app, _ = _median_time(lambda: fm.apparent(stars), args.repeat)
    p = fm.apparent(stars)
    t_proj, _ = _median_time(lambda: fm.project(p), args.repeat)
    t_inv, _ = _median_time(lambda: fm.pixel_to_direction(rng.uniform(0, 4095, k), rng.uniform(0, 4095, k)), args.repeat)
    rows.append((f"forward model: apparent directions ({k} stars)", f"{k / t_app / 1e6:.2f} M points/s",
                 "parallax + deflection + aberration"))
    rows.append(("forward model: camera + distortion -> pixel", f"{k / t_proj / 1e6:.2f} M points/s", ""))
    rows.append(("inverse: pixel -> direction (Newton undistortion)", f"{k / t_inv / 1e6:.2f} M points/s", ""))
    walls, mems = [], []
    for i in range(1 if args.smoke else max(3, args.repeat // 2)):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "stellarframe.pipeline", "run", str(ROOT / "scenes" / "qian-stellar.toml"),
                                "--out", str(Path(out) / "o")], capture_output=True, text=True)
            walls.append(time.perf_counter() - t0)
            if r.returncode:
                raise SystemExit(r.stderr)
        mems.append(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)
    rows.append(("stellarframe run scenes/qian-stellar.toml (4096^2)", f"{statistics.median(walls):.2f} s",
                 f"median of {len(walls)}; peak RSS {max(mems):.0f} MB"))
    w = max(len(r[0]) for r in rows)
    print(f"{'benchmark':{w}s}  {'result':>20s}  notes")
    for a, b, c in rows:
        print(f"{a:{w}s}  {b:>20s}  {c}")
    return [{"benchmark": a, "result": b, "notes": c} for a, b, c in rows]


if __name__ == "__main__":
    main()
