"""The GOPSS combined adjustment (docs/targets.md, GOPSS combined adjustment), side by side in one run:

1. Speed: the three-photo model (3 frames, 5 landmarks, full covariance) and a nine-frame strip with
   ~100 points: median wall time of the whole adjustment (linearisation, iterations, covariance).
2. Independent check: Ceres (pyceres, a benchmark-only dependency) builds the same least-squares
   problem (whitened photo residuals and priors, the same Jacobians at the solution) and computes
   its covariance with its own sparse algebra; our Schur-complement covariance (GOPSS eq. 3.58-3.65)
   of the camera constants, the orbit, each frame's attitude and each landmark against it.
3. GOPSS comparison: landmark sigmas of the three-photo model at 160 nmi for a range of ephemeris and
   stellar-attitude accuracies, next to the report's +-39 ft cross-track, +-42 ft in-track.

    ./dev bench triangulate        (pip install -e '.[bench]' for pyceres)
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from peers import have, missing_note

ROOT = Path(__file__).resolve().parents[1]
FT = 0.3048


def _timed(scene_name, over, repeat):
    from stellarframe.adjust.frame_adjustment import build_and_solve, simulate_observations
    from stellarframe.adjust.gopss_cases import design_from_scene
    from stellarframe.scenes.loader import load_scene

    design = design_from_scene(load_scene(ROOT / "scenes" / scene_name, over))
    obs = simulate_observations(design, np.random.default_rng(1))
    build_and_solve(design, obs)
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        sol = build_and_solve(design, obs)
        ts.append(time.perf_counter() - t0)
    return design, obs, sol, statistics.median(ts)


def _ceres_check(design, obs, sol):
    import pyceres

    from stellarframe.adjust.frame_adjustment import assemble

    parts = assemble(design, obs)
    lin = parts["options"]["linearise"]
    ii, st, an = design.layout()
    x = sol.x_global.copy()
    X = sol.points.copy()
    evals = lin([b.l_obs for b in parts["blocks"]], x, X)
    # parameter blocks: interior, stations (orbit), each frame's angles, each point
    groups = [np.arange(ii.start, ii.stop), np.arange(st.start, st.stop)] + \
        [np.arange(an.start + 3 * j, an.start + 3 * j + 3) for j in range(design.n_frames)]
    # Ceres works in scaled units (each parameter over a typical size: metres of semi-major axis next
    # to radians of attitude would make its dense SVD call the problem rank deficient)
    sg = [np.sqrt(np.diag(sol.cov_global))[g] for g in groups]
    sp = [np.sqrt(np.diag(sol.cov_points[i])) for i in range(len(X))]
    gblocks = [x[g] / s_ for g, s_ in zip(groups, sg)]
    pblocks = [X[i] / sp[i] for i in range(len(X))]

    class Whitened(pyceres.CostFunction):
        """r = L^-1 (residual); Jacobians fixed at the solution (Ceres evaluates them there)."""

        def __init__(self, r, J_by_block, sizes):
            pyceres.CostFunction.__init__(self)
            self.r, self.J = r, J_by_block
            self.set_num_residuals(len(r))
            self.set_parameter_block_sizes(sizes)

        def Evaluate(self, parameters, residuals, jacobians):
            residuals[:] = self.r
            if jacobians is not None:
                for k, J in enumerate(self.J):
                    if jacobians[k] is not None:
                        jacobians[k][:] = J.ravel()
            return True

    prob = pyceres.Problem()
    fr = [v[0] for v in design.visible]
    for k, b in enumerate(parts["blocks"][:len(design.visible)]):
        F, A, B1, B2 = evals[k]
        Li = np.linalg.inv(np.linalg.cholesky(b.cov_l))
        j = fr[k]
        used = [0, 1, 2 + j]
        Js = [-(Li @ B1[:, groups[g]]) * sg[g] for g in used] + [-(Li @ B2) * sp[b.point]]
        cost = Whitened(Li @ F, Js, [len(groups[g]) for g in used] + [3])
        prob.add_residual_block(cost, None, [gblocks[g] for g in used] + [pblocks[b.point]])
    for p in parts["priors"]:
        Li = np.linalg.inv(np.linalg.cholesky(p.cov))
        if p.point is not None:
            cost = Whitened(Li @ (X[p.point] - p.mean), [Li * sp[p.point]], [3])
            prob.add_residual_block(cost, None, [pblocks[p.point]])
            continue
        # a prior spans one or several groups (the attitude prior spans all frames)
        gs = [g for g, idx in enumerate(groups) if np.isin(idx, p.index).any()]
        pos = {int(i): n for n, i in enumerate(p.index)}
        Js = []
        for g in gs:
            cols = [pos[int(i)] for i in groups[g]]
            Js.append(Li[:, cols] * sg[g])
        r = Li @ (x[p.index] - p.mean)
        prob.add_residual_block(Whitened(r, Js, [len(groups[g]) for g in gs]), None, [gblocks[g] for g in gs])
    opts = pyceres.CovarianceOptions()
    opts.algorithm_type = pyceres.CovarianceAlgorithmType.DENSE_SVD
    cov = pyceres.Covariance(opts)
    pairs = [(b, b) for b in gblocks] + [(b, b) for b in pblocks]
    t0 = time.perf_counter()
    assert cov.compute(pairs, prob)
    t_ceres = time.perf_counter() - t0
    worst = {}
    names = ["camera constants", "orbit elements"] + [f"frame {j} attitude" for j in range(design.n_frames)]
    for name, g, b, s_ in zip(names, groups, gblocks, sg):
        C = np.array(cov.get_covariance_block(b, b)) * np.outer(s_, s_)
        ours = sol.cov_global[np.ix_(g, g)]
        worst[name] = float(np.max(np.abs(C - ours)) / np.max(np.abs(ours)))
    worst["landmarks (worst)"] = max(float(np.max(np.abs(np.array(cov.get_covariance_block(b, b)) * np.outer(sp[i], sp[i])
                                                      - sol.cov_points[i])) / np.max(np.abs(sol.cov_points[i])))
                                     for i, b in enumerate(pblocks))
    return worst, t_ceres


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--smoke", action="store_true", help="the smallest sizes (the test suite's run)")
    args = ap.parse_args(argv)
    if args.smoke:
        args.repeat = 1
    out: dict = {}
    d3, o3, s3, t3 = _timed("gopss-three-photo.toml", [], args.repeat)
    d9, o9, s9, t9 = _timed("gopss-strip.toml", ["adjustment.landmarks=13"], 1 if args.smoke else max(3, args.repeat // 3))
    out["speed"] = [{"model": "three-photo", "median_s": t3, "iterations": s3.iterations},
                    {"model": "strip", "median_s": t9, "iterations": s9.iterations}]
    print("1. Speed (median, full covariance)")
    print(f"   three-photo: {d3.n_frames} frames, {len(d3.point_ids)} landmarks, {len(d3.visible)} images: "
          f"{t3 * 1e3:.1f} ms (target <= 50 ms), {s3.iterations} iterations")
    print(f"   strip: {d9.n_frames} frames, {len(d9.point_ids)} points, {len(d9.visible)} images: {t9:.3f} s "
          f"(target <= 1 s), {s9.iterations} iterations")
    if not have("pyceres"):
        print("\n2. " + missing_note("pyceres"))
    else:
        worst, tc = _ceres_check(d3, o3, s3)
        out["ceres"] = {"worst_relative_difference": worst, "ceres_covariance_s": tc}
        print("\n2. Covariance against Ceres (pyceres, DENSE_SVD), three-photo model: max |difference| / max |entry|")
        for k, v in worst.items():
            print(f"   {k:22s} {v:.2e}")
        print(f"   (Ceres covariance {tc * 1e3:.1f} ms)")
    from stellarframe.pipeline.triangulate import run_triangulation
    from stellarframe.scenes.loader import load_scene

    print("\n3. GOPSS 3.4.2 three-photo model at 160 nmi (image 4 um, calibration 5 um): landmark sigma, ft")
    print(f"   {'ephemeris m':>12s} {'stellar arcsec':>14s} {'along ft':>9s} {'cross ft':>9s} {'up ft':>7s}")
    out["gopss"] = []
    for so in (5.0,) if args.smoke else (5.0, 10.0, 20.0, 50.0):
        for ss in (1.0,) if args.smoke else (1.0, 2.0, 5.0):
            sc = load_scene(ROOT / "scenes" / "gopss-three-photo.toml",
                            [f"adjustment.sigma_orbit_position_m={so}", f"adjustment.sigma_orbit_velocity_m_s={so / 1000}",
                             f"adjustment.sigma_stellar_arcsec={ss}", f"adjustment.sigma_relative_arcsec={ss}"])
            ls = run_triangulation(sc)[3]["landmark_sigma_m"]
            print(f"   {so:12.0f} {ss:14.1f} {ls['along'] / FT:9.1f} {ls['cross'] / FT:9.1f} {ls['up'] / FT:7.1f}")
            out["gopss"].append({"ephemeris_m": so, "stellar_arcsec": ss,
                                 "landmark_sigma_ft": {k: v / FT for k, v in ls.items()}})
    print("   GOPSS: +-42 ft in-track, +-39 ft cross-track")
    return out


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
