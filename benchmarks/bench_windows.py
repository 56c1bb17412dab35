"""A rendered terrain frame against the windowed read-out (render/terrain_windows.py), mark by mark: every
reseau cross and landmark target measured on the frame (cut out of ``frame.zarr``) and on a window rendered
on its own at the same place with the frame's sampler and sample count.

Film grain and sample places are functions of the scan pixel under the exposure's key (render/tiles.py
``noise_key``), so the window is the frame's pixels, noise and all, and each mark's two measured positions must
agree: per kind and axis the largest difference against docs/targets.md's 0.01 px, with the mean, its standard
error and z, the rms, and the rms over the two stated sigmas. The noise-free comparison of a window with a
larger render is tests/render/test_terrain_windows.py (< 0.01 px at 50 um and at 5 um).

    ./dev bench windows --frame DIR      # a frame rendered by `stellarframe render SCENE --out DIR`
    ./dev bench windows                  # renders a 4096^2 part of scenes/gopss-terrain-full.toml first
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: the bound on the difference between a mark's position measured on the frame and on its window
#: (docs/targets.md "Terrain frames")
MATCH_BOUND_PX = 0.01


def _render_part(out: Path, size: int, spp: int | None) -> Path:
    """A ``size``^2 part of the full-resolution frame centred on the middle of a reseau cell: its four crosses
    inside, and the landmarks that fall there."""
    from stellarframe.pipeline.terrain import render_terrain
    from stellarframe.scenes.loader import load_scene

    path = ROOT / "scenes" / "gopss-terrain-full.toml"
    base = load_scene(path)
    c, f = base.camera, base.film
    pitch = c.pixel_pitch_um * 1e-3
    # the cell right of and above the format's centre (the reseau's crosses lie on its nominal 10 mm grid)
    u = (c.width_px - 1) / 2 + 0.5 * f.reseau_pitch_mm / pitch
    v = (c.height_px - 1) / 2 - 0.5 * f.reseau_pitch_mm / pitch
    over = [f"render.window_px=[{int(u) - size // 2}, {int(v) - size // 2}, {size}, {size}]",
            f"render.tile_px={min(size, 2048)}"] + ([f"render.spp={spp}"] if spp else [])
    render_terrain(load_scene(path, over), out, workers=1, in_process=True)
    return out


def compare(frame_dir: Path, *, max_crosses: int | None = None) -> list[dict]:
    """Per kind (reseau, landmark) and axis: marks compared, mean difference (frame - window) px with its
    standard error and z, rms and max |difference| px, rms of difference over the combined stated sigma."""
    import zarr

    from stellarframe.measure.terrain_points import measure_cross, measure_target
    from stellarframe.pipeline.outputs import read_csv
    from stellarframe.render.terrain_windows import ScanWindow, render_window
    from stellarframe.scenes.loader import load_scene
    from stellarframe.scenes.terrain_frame import terrain_frame

    scene = load_scene(frame_dir / "scene.toml")
    frame = terrain_frame(scene)
    arr = zarr.open_array(str(frame_dir / "frame.zarr"), mode="r")
    fu, fv = arr.attrs["window_px"][:2]
    H, W = arr.shape
    truth = read_csv(frame_dir / "truth.csv")
    cam = scene.camera
    pitch = cam.pixel_pitch_um * 1e-3
    arm, half = scene.film.reseau_arm_mm / pitch, 0.5 * scene.film.reseau_line_um * 1e-3 / pitch
    search = int(math.ceil(0.3 / pitch))  # the film's shrinkage moves an edge cross by up to 0.16 mm
    cross_half = int(math.ceil(arm)) + 4 + search
    scale = float(frame.camera.geom.camera_local_m[2]) / cam.focal_length_mm * pitch
    rad = 0.5 * scene.terrain.landmark_size_m / scale
    target_half = int(math.ceil(1.6 * rad)) + 4
    cu, cv = (cam.width_px - 1) / 2.0, (cam.height_px - 1) / 2.0
    reseau = frame.camera.reseau
    # truth.csv lists the crosses first, in the reseau's order: the k-th is searched about its nominal scan place
    nominal = [] if reseau is None else [(cu + x / pitch, cv - y / pitch) for x, y in reseau.nominal_mm]
    diffs: dict = {"reseau": [], "landmark": []}
    n_cross = 0
    for k, (kind, u_t, v_t) in enumerate(zip(truth["kind"], truth["u_px"], truth["v_px"])):
        u_t, v_t = float(u_t), float(v_t)
        if kind == "reseau":
            if max_crosses is not None and n_cross >= max_crosses:
                continue
            un, vn = nominal[k]
            h, (pu, pv) = cross_half, (int(round(un)), int(round(vn)))
        else:
            h, (pu, pv) = target_half, (int(round(u_t)), int(round(v_t)))
        u0, v0 = pu - h, pv - h
        if u0 - fu < 0 or v0 - fv < 0 or u0 - fu + 2 * h + 1 > W or v0 - fv + 2 * h + 1 > H:
            continue  # not wholly inside the rendered part
        cut = ScanWindow(u0, v0, np.asarray(arr[v0 - fv:v0 - fv + 2 * h + 1, u0 - fu:u0 - fu + 2 * h + 1], np.float32))
        # the read-out with the frame's own sampler and sample count: its pixels are the frame's, noise and all
        win = render_window(frame, pu, pv, h, 50_000 + k, spp=scene.render.spp, sampler=scene.render.sampler)
        if kind == "reseau":
            a = measure_cross(cut, un, vn, arm, half, search_px=search)
            b = measure_cross(win, un, vn, arm, half, search_px=search)
            if not (a.ok and b.ok):
                continue
            n_cross += 1
            diffs[kind].append((a.u_px - b.u_px, a.v_px - b.v_px, math.hypot(a.sigma_u_px, b.sigma_u_px),
                                math.hypot(a.sigma_v_px, b.sigma_v_px)))
        else:
            a, b = measure_target(cut, rad), measure_target(win, rad)
            if not (a.ok and b.ok):
                continue
            s = math.hypot(a.sigma_px, b.sigma_px)
            diffs[kind].append((a.u_px - b.u_px, a.v_px - b.v_px, s, s))
    rows = []
    for kind, d in diffs.items():
        if len(d) < 2:
            continue
        d = np.array(d)
        for ax, name in ((0, "u"), (1, "v")):
            e, s = d[:, ax], d[:, 2 + ax]
            mean, se = float(np.mean(e)), float(np.std(e, ddof=1) / math.sqrt(len(e)))
            rows.append({"kind": kind, "axis": name, "n": len(e), "mean_px": mean, "se_px": se, "z": mean / se if se > 0 else 0.0,
                         "rms_px": float(np.sqrt(np.mean(e**2))), "max_abs_px": float(np.max(np.abs(e))),
                         "rms_normalised": float(np.sqrt(np.mean((e / s) ** 2)))})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frame", type=Path, help="a rendered terrain frame's folder (frame.zarr, truth.csv, scene.toml)")
    ap.add_argument("--size", type=int, default=4096, help="without --frame: the side of the part rendered (px)")
    ap.add_argument("--max-crosses", type=int, default=None, help="compare at most this many crosses")
    ap.add_argument("--smoke", action="store_true", help="the test suite's run: a 2400^2 part at spp 1 (one reseau "
                    "cell's four crosses)")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        d = a.frame or _render_part(Path(tmp) / "part", 2400 if a.smoke else a.size, 1 if a.smoke else None)
        rows = compare(d, max_crosses=a.max_crosses)
    print(f"frame {a.frame or 'part of gopss-terrain-full'} against its windowed read-out, {time.perf_counter() - t0:.0f} s")
    print(f"{'kind':9s} {'axis':4s} {'n':>5s} {'mean px':>9s} {'se px':>8s} {'z':>6s} {'rms px':>8s} {'max px':>8s} "
          f"{'rms diff/sigma':>14s}  max <= {MATCH_BOUND_PX} px")
    for r in rows:
        ok = r["max_abs_px"] <= MATCH_BOUND_PX
        print(f"{r['kind']:9s} {r['axis']:4s} {r['n']:5d} {r['mean_px']:9.4f} {r['se_px']:8.4f} {r['z']:6.2f} "
              f"{r['rms_px']:8.4f} {r['max_abs_px']:8.4f} {r['rms_normalised']:14.3f}  {'yes' if ok else 'NO'}")
    return rows


if __name__ == "__main__":
    main()
