"""Real star fields (docs/targets.md, Centroids and identification): ``stellarframe solve`` against
tetra3rs alone, per image, one run.

For each of the 13 JPEGs in tests/data/real/starfields: the boresight separation from the
reference solution (astrometry.net + an independent solver) and the time, for (a) tetra3rs 0.14 with
its own centroid extraction and default settings, on its database built from our Hipparcos
catalogue, and (b) stellarframe solve (our detection and Gaussian-fit centroids, tetra3rs
lost-in-space, our identification of every field star and the plate least squares with focal
length and radial distortion). Both are timed from the decoded pixels (the JPEG's decoding, the same for
both, is shown apart) and each image is solved ``--repeats`` times by each, the median kept: a batch
of frames runs warm, and one cold run per image measured the first touch of new memory as much as the
solver.

    ./dev bench solve
"""

from __future__ import annotations

import csv
import statistics
import time
from pathlib import Path

import erfa
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    import argparse

    import tetra3rs

    from stellarframe.measure.image_io import read_image
    from stellarframe.measure.lost_in_space import solver_database
    from stellarframe.scenes.catalog import load_hipparcos
    from stellarframe.measure.kernel_threads import MAX_DEFAULT_THREADS, kernel_threads, usable_cores
    from stellarframe.pipeline.allocator import retain_freed_buffers
    from stellarframe.pipeline.solve import solve_image

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="the first two images only (the test suite's run)")
    ap.add_argument("--repeats", type=int, default=5, help="solutions of each image by each solver (median kept)")
    ap.add_argument("--threads", type=int, default=None,
                    help="stellarframe's kernel threads (default: the usable cores, as the solve command)")
    args = ap.parse_args(argv)
    # the solve command's process keeps its freed frame buffers (pipeline/allocator.py); tetra3rs runs in the
    # same process under the same allocator
    retained = retain_freed_buffers()
    repeats = 1 if args.smoke else max(1, args.repeats)
    d = ROOT / "tests" / "data" / "real" / "starfields"
    rows = list(csv.DictReader(open(d / "solutions.csv")))[: 2 if args.smoke else None]
    out = []
    db, cat = solver_database(), load_hipparcos()
    print("allocator: " + ("glibc keeps freed frame buffers for both solvers (pipeline/allocator.py, as the solve command)"
                           if retained else "not glibc, its defaults"))
    n_threads = args.threads or min(usable_cores(), MAX_DEFAULT_THREADS)
    print(f"threads: stellarframe's kernels {n_threads} (measure/kernel_threads.py, as the solve command); tetra3rs "
          f"its own")
    print(f"{'image':26s} {'decode ms':>9s} | {'tetra3rs sep':>12s} {'ms':>7s} | {'stellarframe sep':>16s} {'sigma':>6s} "
          f"{'stars':>5s} {'ms':>7s}")
    ok_t = ok_s = 0
    tt, ts = [], []
    with kernel_threads(args.threads) as threads:
        for r in rows:
            ref = np.radians([float(r["ra_deg"]), float(r["dec_deg"])])
            t0 = time.perf_counter()
            image = read_image(d / r["file"], keep_integer=True)
            t_read = (time.perf_counter() - t0) * 1e3
            img = image.data.astype(np.float32)
            times_t, times_s, stages = [], [], []
            for _ in range(repeats):
                t0 = time.perf_counter()
                ex = tetra3rs.extract_centroids(img)
                res = db.solve_from_centroids(ex.centroids, fov_estimate_deg=float(r["fov_h_deg"]), image_shape=img.shape)
                times_t.append((time.perf_counter() - t0) * 1e3)
                t0 = time.perf_counter()
                rec, _ = solve_image(d / r["file"], float(r["fov_h_deg"]), db=db, catalogue=cat, image=image,
                                     threads=threads)
                times_s.append((time.perf_counter() - t0) * 1e3)
                stages.append(rec["time_s"])
            t_t, t_s = statistics.median(times_t), statistics.median(times_s)
            sep_t = float(np.degrees(erfa.seps(np.radians(res.ra_deg), np.radians(res.dec_deg), *ref)) * 3600) if res else np.inf
            sep_s = float(np.degrees(erfa.seps(np.radians(rec["ra_deg"]), np.radians(rec["dec_deg"]), *ref)) * 3600)
            ok_t += sep_t <= 30
            ok_s += sep_s <= 30
            tt.append(t_t); ts.append(t_s)
            out.append({"file": r["file"], "decode_ms": t_read, "tetra3rs_sep_arcsec": sep_t, "tetra3rs_ms": t_t,
                        "stellarframe_sep_arcsec": sep_s, "stellarframe_sigma_arcsec": rec["sigma_arcsec"]["boresight"],
                        "stars": rec["n_stars"], "stellarframe_ms": t_s,
                        # each stage's median over the repeats (one repeat's stages are as noisy as its total)
                        "stellarframe_stage_ms": {k: statistics.median(st[k] for st in stages) * 1e3 for k in stages[0]}})
            print(f"{r['file']:26s} {t_read:9.1f} | {sep_t:11.1f}\" {t_t:7.1f} | {sep_s:15.1f}\" "
                  f"{rec['sigma_arcsec']['boresight']:5.1f}\" {rec['n_stars']:5d} {t_s:7.1f}")
    names = list(out[0]["stellarframe_stage_ms"])
    print("stellarframe stages, median over the images (ms): " + ", ".join(
        f"{k} {statistics.median(o['stellarframe_stage_ms'][k] for o in out):.1f}" for k in names))
    print(f"within 30\": tetra3rs {ok_t}/{len(rows)}, stellarframe {ok_s}/{len(rows)}; "
          f"median time tetra3rs {statistics.median(tt):.1f} ms, "
          f"stellarframe {statistics.median(ts):.1f} ms per image, ratio {statistics.median(ts) / statistics.median(tt):.1f}x "
          f"(both from the decoded pixels, centroid extraction included; median of {repeats} runs per image)")
    return out


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
