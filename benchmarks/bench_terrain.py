"""Terrain-frame benchmarks (docs/targets.md, Terrain frames), side by side in one run:

1. Throughput of one 1024 x 1024 tile of the bundled gopss-terrain scene (every effect on) at spp
   1, 4 and 16, against Mitsuba's own ``perspective`` sensor rendering the same mesh and texture
   (no reseau, film or effects: the cost of stellarframe's frame sensor), Mpx/s and Mpx/s per
   core, and the Monte Carlo noise each spp leaves (rms of two seeds' difference / sqrt 2,
   relative to the mean) beside the film grain the scene adds.
2. Memory: a 16384 x 16384 frame rendered in 1024-px tiles into Zarr, in one process: peak RSS
   (the issue's bound: 2 GB) and wall time; ``--quick`` renders its first 16 tiles only.
3. Refraction: the ray-traced photogrammetric refraction against the Schmid / Saastamoinen closed
   formula (measure/refraction_correction.py) across the format: the residual refraction error.
4. A projection of the full 9 x 18 inch frame at 5 um (45,720 x 91,440 px) on this machine and on a
   Dask cluster.

    ./dev bench terrain [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "gopss-terrain.toml"


def _throughput(repeat: int, size: int = 1024, spps=(1, 4, 16)):
    from stellarframe.render.mitsuba_frame import _mesh, render_tile
    from stellarframe.scenes.loader import load_scene
    from stellarframe.scenes.terrain_frame import terrain_frame
    from stellarframe.render.tiles import grain_sigma

    scene = load_scene(SCENE, ["film.rms_granularity=0.0"])
    fr = terrain_frame(scene)
    win = (1800, 600, size, size)
    rows = []
    for spp in spps:
        render_tile(fr, win, spp=spp)  # compile
        times, setups, imgs = [], [], []
        for r in range(repeat):
            tm = {}
            img, variant = render_tile(fr, win, spp=spp, seed=r + 1, timings=tm)
            times.append(tm["render_s"])
            setups.append(tm["setup_s"])
            imgs.append(img.astype(float))
        noise = float(np.std(imgs[0] - imgs[1]) / math.sqrt(2) / np.mean(imgs[0]))
        rows.append(("stellarframe frame sensor", spp, statistics.median(times), noise, statistics.median(setups)))
    # Mitsuba's built-in perspective camera on the same mesh, from the camera position
    import mitsuba as mi

    fp = fr.footprint_deg(win, margin_m=800.0)
    mesh, _ = _mesh(fr, fp)
    g = fr.camera.geom
    centre = fr.ground_of_pixels([win[0] + size / 2], [win[1] + size / 2], scene.terrain.mean_height_m)[0]
    fov = math.degrees(2 * math.atan(0.5 * size * scene.camera.pixel_pitch_um * 1e-3 / scene.camera.focal_length_mm))
    for spp in spps:
        d = {"type": "scene", "integrator": {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0},
             "sensor": {"type": "perspective", "fov": fov, "far_clip": 1e7, "to_world": mi.ScalarTransform4f().look_at(
                 origin=g.camera_local_m.tolist(), target=centre.tolist(), up=[1.0, 0.0, 0.0]),
                 "film": {"type": "hdrfilm", "width": size, "height": size, "pixel_format": "luminance",
                          "rfilter": {"type": "box"}}, "sampler": {"type": "independent", "sample_count": spp}},
             "sun": {"type": "directional", "direction": (-g.sun_local).tolist(), "irradiance": math.pi},
             "terrain": mesh}
        sc = mi.load_dict(d)
        mi.render(sc, spp=spp)
        times, imgs = [], []
        for r in range(repeat):
            t0 = time.perf_counter()
            imgs.append(mi.render(sc, spp=spp, seed=r + 1).numpy().astype(float).reshape(size, size))
            times.append(time.perf_counter() - t0)
        noise = float(np.std(imgs[0] - imgs[1]) / math.sqrt(2) / np.mean(imgs[0]))
        rows.append(("Mitsuba perspective (peer)", spp, statistics.median(times), noise, float("nan")))
    return rows, variant, grain_sigma(load_scene(SCENE))


def _memory_child(quick: bool, smoke: bool = False):
    """Runs in a subprocess: a 16k x 16k frame in tiles; prints JSON (peak RSS, wall, tiles)."""
    import resource
    import tempfile

    from stellarframe.pipeline.terrain import render_terrain
    from stellarframe.scenes.loader import load_scene

    over = ["camera.width_px=16384", "camera.height_px=16384", "camera.pixel_pitch_um=14.0", "render.spp=1",
            "render.tile_px=1024", "terrain.landmarks=50"]
    if quick or smoke:
        over.append("render.window_px=[0, 0, 2048, 2048]" if smoke else "render.window_px=[0, 0, 4096, 4096]")
    scene = load_scene(SCENE, over)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = render_terrain(scene, Path(tmp) / "big", in_process=True)
        wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"peak_rss_mb": peak_mb, "wall_s": wall, "tiles": res["tiles"],
                      "mpx": res["window_px"][2] * res["window_px"][3] / 1e6}))


def _refraction_residual():
    from stellarframe.measure.refraction_correction import schmid_refraction_rad
    from stellarframe.scenes.loader import load_scene
    from stellarframe.scenes.terrain_frame import terrain_frame

    fr = terrain_frame(load_scene(SCENE, ["terrain.flat=true", "terrain.mean_height_m=0.0", "attitude.omega_deg=0",
                                          "attitude.phi_deg=0", "attitude.kappa_deg=0", "effects.aberration=false",
                                          "effects.distortion=false", "effects.film_deformation=false"]))
    cam, c = fr.camera, fr.scene.camera
    pitch = c.pixel_pitch_um * 1e-3
    rows = []
    H = float(np.linalg.norm(cam.cam_geo)) - cam.geom.r_surface_m
    for r_mm in (0.0, 50.0, 100.0, 150.0, 200.0, 228.6, 255.6):
        # along the format diagonal direction
        a = math.atan2(114.3, 228.6)
        u = (c.width_px - 1) / 2 + r_mm * math.cos(a) / pitch
        v = (c.height_px - 1) / 2 - r_mm * math.sin(a) / pitch
        p = fr.ground_of_pixels([u], [v], 0.0)
        d = cam.apparent_from_ground(p)
        gvec = (p - cam.geom.camera_local_m) / np.linalg.norm(p - cam.geom.camera_local_m)
        on = np.array(cam.plate_from_direction(d)).ravel()
        off = np.array(cam.plate_from_direction(gvec)).ravel()
        ray_um = float(np.hypot(*(on - off))) * 1e3
        alpha = float(np.arccos(-(gvec @ cam.up)).item())
        f = c.focal_length_mm
        sch_um = f / math.cos(alpha) ** 2 * float(schmid_refraction_rad(alpha, H, earth_radius_m=cam.geom.r_surface_m)) * 1e3
        rows.append((r_mm, math.degrees(alpha), ray_um, sch_um, ray_um - sch_um))
    return rows, H


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="memory test on 16 tiles (4096^2) instead of 256")
    ap.add_argument("--smoke", action="store_true", help="the smallest sizes (the test suite's run): 256 px tiles at "
                    "spp 1, the memory run on 4 tiles")
    args = ap.parse_args(argv)
    ncores = os.cpu_count() or 1
    size = 256 if args.smoke else 1024
    out: dict = {}

    rows, variant, grain = _throughput(max(args.repeat, 2), size, (1,) if args.smoke else (1, 4, 16))
    out["throughput"] = [dict(zip(("renderer", "spp", "render_s", "mc_noise", "setup_s"), r)) for r in rows]
    print(f"1. Throughput, one {size} x {size} tile, {variant}, {ncores} cores (median of {max(args.repeat, 2)})")
    print("   render = Mitsuba's render call; setup = film/scanner inversion grid, DEM and texture crop, mesh")
    print(f"{'renderer':30s} {'spp':>4s} {'render s':>8s} {'setup s':>7s} {'Mpx/s':>7s} {'Mpx/s/core':>10s} "
          f"{'MC noise':>9s}  render time vs peer")
    base = {spp: t for (name, spp, t, _, _) in rows if name.startswith("Mitsuba")}
    for name, spp, t, noise, setup in rows:
        total = t + (0.0 if math.isnan(setup) else setup)
        ratio = f"  {t / base[spp]:.2f}x" if not name.startswith("Mitsuba") else ""
        mpx = size * size / 1e6
        print(f"{name:30s} {spp:4d} {t:8.3f} {setup:7.3f} {mpx / total:7.3f} {mpx / total / ncores:10.3f} "
              f"{noise:9.4f}{ratio}")
    print(f"   film grain of the scene (rms_granularity 9 at 100 um): {grain:.4f} relative")

    res = subprocess.run([sys.executable, __file__, "--memory-child"] + (["--quick"] if args.quick else [])
                         + (["--smoke"] if args.smoke else []),
                         capture_output=True, text=True, env={**os.environ})
    if res.returncode != 0:
        print("memory run failed:\n" + res.stderr[-2000:])
        mem = None
    else:
        mem = out["memory"] = json.loads(res.stdout.strip().splitlines()[-1])
        print(f"\n2. Memory: {mem['mpx']:.0f} Mpx in {mem['tiles']} tiles of 1024 px (spp 1, in one process): "
              f"peak RSS {mem['peak_rss_mb']:.0f} MB (bound 2048 MB), {mem['wall_s']:.0f} s, "
              f"{mem['mpx'] / mem['wall_s']:.3f} Mpx/s")

    rr, H = _refraction_residual()
    out["refraction"] = [dict(zip(("r_mm", "alpha_deg", "ray_um", "formula_um", "residual_um"), r)) for r in rr]
    print(f"\n3. Photogrammetric refraction, H = {H / 1e3:.1f} km: ray trace vs Schmid K tan(z) (2.330 m, W = 1)")
    print(f"{'r mm':>7s} {'alpha deg':>9s} {'ray um':>8s} {'formula um':>10s} {'residual um':>11s}")
    for r in rr:
        print(f"{r[0]:7.1f} {r[1]:9.2f} {r[2]:8.3f} {r[3]:10.3f} {r[4]:11.3f}")

    # the projection uses a tile of the full-resolution scene itself (5 um: its ground per tile is 20x smaller)
    from stellarframe.render.mitsuba_frame import render_tile
    from stellarframe.scenes.loader import load_scene
    from stellarframe.scenes.terrain_frame import terrain_frame

    full = terrain_frame(load_scene(ROOT / "scenes" / "gopss-terrain-full.toml"))
    tile = 512 if args.smoke else 2048
    win = (40_000, 20_000, tile, tile)
    render_tile(full, win, spp=4)
    ts = []
    for r in range(1 if args.smoke else max(args.repeat, 2)):
        t0 = time.perf_counter()
        render_tile(full, win, spp=4, seed=r + 1)
        ts.append(time.perf_counter() - t0)
    t_tile = statistics.median(ts)
    full_mpx = 45_720 * 91_440 / 1e6
    n_tiles = math.ceil(45_720 / tile) * math.ceil(91_440 / tile)
    one_h = n_tiles * t_tile / 3600
    print(f"\n4. Projection, full 9 x 18 inch frame at 5 um ({full_mpx:.0f} Mpx, {n_tiles} tiles of {tile} px) at spp 4: "
          f"one tile of gopss-terrain-full.toml takes {t_tile:.2f} s here ({tile * tile / 1e6 / t_tile:.2f} Mpx/s on "
          f"{ncores} cores)")
    print(f"   this machine: {one_h:.1f} h; a Dask cluster of 100 workers x 16 cores (Mitsuba scales with cores; "
          f"90 % efficiency assumed, tiles are independent): {one_h * ncores / 1600 / 0.9 * 60:.1f} min "
          f"+ writing {full_mpx * 4 / 1e3:.1f} GB of float32")
    out["projection"] = {"tile_px": tile, "tile_s": t_tile, "tiles": n_tiles, "this_machine_h": one_h}
    return out


if __name__ == "__main__":
    if "--memory-child" in sys.argv:
        _memory_child("--quick" in sys.argv, "--smoke" in sys.argv)
    else:
        main(sys.argv[1:])
