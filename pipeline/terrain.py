"""``stellarframe render`` for terrain scenes: a tiled, resumable, Dask-parallel frame render.

Layout of the output folder (docs/conventions.md "Public interface"): ``frame.zarr`` (the scanned frame, chunked
by tile; float32 relative exposure for film, ADU for a digital back), ``truth.csv`` (every reseau
cross: true plate, film and scan positions; every landmark: the same plus ECEF and geodetic
place), ``reseau_calibration.csv`` (the calibrated cross coordinates measure/ is given),
``scene.toml``, ``provenance.json``.

Resume: the render works in ``.<name>.partial-<scene hash>`` beside the target; finished tiles
are marked in its ``tiles/`` folder after their pixels are written. Rerunning the same command
renders only the unmarked tiles; when all are done the products are moved into the target
together (nothing half-written there). A different scene (another hash) never resumes another's
partial render.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np

from stellarframe.render.tiles import frame_for, render_tile_into, tile_grid
from stellarframe.scenes.errors import StellarframeInputError, IncompleteRunError
from stellarframe.scenes.loader import scene_hash, scene_to_toml
from stellarframe.scenes.model import Scene
from .outputs import OutputDir, write_csv, write_json
from .provenance import provenance
from .scheduling import peak_rss_mb, progress_bar, run_on_dask

__all__ = ["render_terrain", "terrain_truth", "reseau_calibration_table"]


def terrain_truth(frame) -> dict:
    """Columns of ``truth.csv`` for a terrain frame (reseau crosses, then landmarks)."""
    cam = frame.camera
    cols: dict[str, list] = {k: [] for k in ("id", "kind", "u_px", "v_px", "x_mm", "y_mm", "plate_x_mm",
                                              "plate_y_mm", "x_m", "y_m", "z_m", "lat_deg", "lon_deg", "h_m")}

    def add(ids, kind, px, py, ecef=None, lat=None, lon=None, h=None):
        fx, fy = cam.film_from_plate(px, py)
        u, v = cam.pixel_from_plate(px, py)
        n = len(ids)
        cols["id"] += list(ids)
        cols["kind"] += [kind] * n
        for k, a in (("u_px", u), ("v_px", v), ("x_mm", fx), ("y_mm", fy), ("plate_x_mm", px), ("plate_y_mm", py)):
            cols[k] += list(np.asarray(a, float))
        nan = [float("nan")] * n
        for k, a in (("x_m", None if ecef is None else ecef[:, 0]), ("y_m", None if ecef is None else ecef[:, 1]),
                     ("z_m", None if ecef is None else ecef[:, 2]), ("lat_deg", lat), ("lon_deg", lon), ("h_m", h)):
            cols[k] += nan if a is None else list(np.asarray(a, float))

    r = cam.reseau
    if r is not None:
        add(r.ids(), "reseau", r.true_mm[:, 0], r.true_mm[:, 1])
    lm = frame.landmarks
    if len(lm.ids):
        px, py = cam.plate_from_ground(lm.local_m)
        add(lm.ids, "landmark", px, py, lm.ecef_m, lm.lat_deg, lm.lon_deg, lm.h_m)
    return {k: np.array(v, dtype=object if k in ("id", "kind") else float) for k, v in cols.items()}


def reseau_calibration_table(frame) -> dict:
    """``reseau_calibration.csv``: the calibrated (stated) plate coordinates of every cross."""
    r = frame.camera.reseau
    return {"row": r.rows, "col": r.cols, "x_mm": r.calibrated_mm[:, 0], "y_mm": r.calibrated_mm[:, 1],
            "nominal_x_mm": r.nominal_mm[:, 0], "nominal_y_mm": r.nominal_mm[:, 1],
            "sigma_um": np.full(len(r.rows), frame.scene.film.reseau_calibration_um)}


def _tile_task(*args) -> dict:
    """One tile on a worker (render/tiles.py ``render_tile_into``), its timings with the worker's peak memory."""
    return {**render_tile_into(*args), "peak_rss_mb": peak_rss_mb()}


def render_terrain(scene: Scene, out: Path, *, scheduler: str | None = None, workers: int = 1,
                   in_process: bool = False) -> dict:
    """Render a terrain scene into ``out`` (see the module docstring); returns a summary."""
    import zarr

    out = Path(out)
    target = OutputDir(out)  # checks the target before any work
    key = scene_hash(scene)
    partial = out.parent / f".{out.name}.partial-{key[:16]}"
    frames: dict = {}  # this process's frame, reused by the tiles rendered in-process
    frame = frame_for(scene, key, frames)  # validates files and geometry before anything is written
    window, tiles = tile_grid(scene)
    u0, v0, w, h = window
    store = partial / "frame.zarr"
    done_dir = partial / "tiles"
    resumed = partial.exists() and store.exists()
    if not resumed:
        if partial.exists():
            shutil.rmtree(partial)
        partial.mkdir(parents=True)
        done_dir.mkdir()
        dtype = np.float32 if scene.film.medium == "film" else np.dtype(f"uint{16 if scene.detector.bits <= 16 else 32}")
        t = scene.render.tile_px
        arr = zarr.create_array(store=str(store), shape=(h, w), chunks=(t, t), dtype=dtype, fill_value=0)
        arr.attrs.update({"window_px": list(window), "scene_hash": key, "seed": scene.scene.seed,
                          "units": "relative exposure (1 = albedo 1, zenith Sun)" if scene.film.medium == "film"
                          else "ADU", "pixel_convention": "(u, v) = (column, row), (0, 0) the centre of the top-left "
                          "pixel of the full frame; this array starts at window_px[0:2]"})
        (partial / "scene.toml").write_text(scene_to_toml(scene))
    todo = [(i, j, win) for (i, j, win) in tiles if not (done_dir / f"{i}_{j}").exists()]
    t0 = time.perf_counter()
    timings = []
    progress_bar(len(tiles) - len(todo), len(tiles), "tiles")
    if todo and (in_process or (workers <= 1 and scheduler is None and len(todo) == 1)):
        for k, (i, j, win) in enumerate(todo):
            timings.append(_tile_task(scene, key, i, j, win, window, str(store), str(done_dir), frames))
            progress_bar(len(tiles) - len(todo) + k + 1, len(tiles), "tiles")
    elif todo:
        def on_result(_tile, timing):
            timings.append(timing)
            progress_bar(len(tiles) - len(todo) + len(timings), len(tiles), "tiles")

        try:
            run_on_dask(scheduler, workers,
                        lambda client, _: {client.submit(_tile_task, scene, key, i, j, win, window, str(store),
                                                         str(done_dir), key=f"tile-{key[:12]}-{i}-{j}", retries=2,
                                                         pure=False): (i, j) for (i, j, win) in todo}, on_result)
        except StellarframeInputError:
            if not resumed and not timings:  # nothing rendered: leave nothing behind (a resumable partial stays)
                shutil.rmtree(partial, ignore_errors=True)
            raise
    wall = time.perf_counter() - t0
    missing = [(i, j) for (i, j, _) in tiles if not (done_dir / f"{i}_{j}").exists()]
    if missing:
        raise IncompleteRunError(f"{out}: {len(missing)} of {len(tiles)} tiles did not finish (kept in {partial}); "
                                 "rerun the command to resume")
    variant = next(iter(sorted({p.read_text() for p in done_dir.iterdir()})), "unknown")
    # the largest resident memory of a worker (or this process) over the tiles rendered by this run
    peak_mb = max((t["peak_rss_mb"] for t in timings), default=float("nan"))
    write_csv(partial / "truth.csv", terrain_truth(frame))
    if frame.camera.reseau is not None:
        write_csv(partial / "reseau_calibration.csv", reseau_calibration_table(frame))
    write_json(partial / "provenance.json", provenance(scene, command="render", renderer="mitsuba", variant=variant,
                                                       inputs={"window_px": list(window), "tiles": len(tiles),
                                                               "tile_px": scene.render.tile_px,
                                                               "worker_peak_rss_mb_max": peak_mb, "wall_s": wall}))
    shutil.rmtree(done_dir)
    # move everything in at once (OutputDir's commit semantics, from the partial folder)
    with target as stage:
        for item in partial.iterdir():
            os.replace(item, stage / item.name)
    shutil.rmtree(partial, ignore_errors=True)
    return {"tiles": len(tiles), "rendered": len(todo), "resumed": resumed, "wall_s": wall, "variant": variant,
            "window_px": window, "timings": timings, "frame": frame, "worker_peak_rss_mb_max": peak_mb}
