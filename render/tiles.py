"""Tiles of a terrain frame: the tile grid, one tile's finished pixels, and the worker-side task.

A tile is a chunk of the output Zarr array (``tile_px`` square, the last row and column of tiles
cut to the frame), so each finished tile is written as whole chunks and never shares a chunk with
another: tiles can run in any order on any worker. Its film grain and its render's sample places are
functions of the scan pixel under the exposure's key (:func:`noise_key`; a digital frame's detector noise
comes from the tile's own stream: scene seed, tile row, tile column): a frame is the same whether it was
rendered in one process or on many, in one run or resumed, and a window of it is the same pixels.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from stellarframe.scenes.film import exposure_key, stream
from stellarframe.scenes.pixel_hash import hash_normal
from stellarframe.scenes.streams import stream_seed
from stellarframe.scenes.model import Scene
from stellarframe.scenes.terrain_frame import TerrainFrame, terrain_frame
from .detector import apply_detector

__all__ = ["tile_grid", "finish_tile", "render_tile_into", "grain_sigma", "frame_for", "worker_frames", "noise_key"]

def worker_frames() -> dict:
    """The frame cache of the Dask worker this runs on (an attribute of the worker, one frame at a time),
    or a new empty dict outside a worker."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        return {}
    frames = getattr(worker, "stellarframe_frames", None)
    if frames is None:
        frames = {}
        worker.stellarframe_frames = frames
    return frames


def frame_for(scene: Scene, key: str, frames: dict | None = None) -> TerrainFrame:
    """The :class:`TerrainFrame` of a scene, from ``frames`` (a dict the caller keeps, keyed by the scene's
    hash, holding one frame) when it is there; the worker's cache when ``frames`` is None."""
    frames = worker_frames() if frames is None else frames
    if key not in frames:
        frames.clear()
        frames[key] = terrain_frame(scene)
    return frames[key]


def tile_grid(scene: Scene) -> tuple[tuple, list[tuple]]:
    """(window (u0, v0, w, h), tiles [(row, col, (u0, v0, w, h)) ...]) of a terrain scene."""
    cam, r = scene.camera, scene.render
    win = tuple(int(x) for x in r.window_px) if r.window_px is not None else (0, 0, cam.width_px, cam.height_px)
    u0, v0, w, h = win
    t = r.tile_px
    tiles = []
    for i in range(math.ceil(h / t)):
        for j in range(math.ceil(w / t)):
            tiles.append((i, j, (u0 + j * t, v0 + i * t, min(t, w - j * t), min(t, h - i * t))))
    return win, tiles


def grain_sigma(scene: Scene) -> float:
    """Relative rms of film grain per scan pixel: ln(10) * sigma_D(48 um) * 48 um / pitch (Selwyn's
    law, granularity ~ 1 / sqrt(area)), sigma_D = rms_granularity / 1000 (Kodak's diffuse RMS
    granularity at density 1)."""
    return math.log(10.0) * scene.film.rms_granularity * 1e-3 * 48.0 / scene.camera.pixel_pitch_um


def noise_key(scene: Scene) -> int:
    """The 32-bit key of a terrain exposure's pixel-addressed random numbers (its film grain here, its render's
    sample places in render/mitsuba_frame.py): one per scene seed and exposure (scenes/film.py
    ``exposure_key``), so that every tile and every window of one exposure draws the same numbers for the same
    scan pixel (scenes/pixel_hash.py) and another exposure of the sequence its own."""
    return stream_seed(scene.scene.seed, "noise", *exposure_key(scene, "noise"))


#: the grain's salt in the pixel hash (scenes/pixel_hash.py)
GRAIN_SALT = 1
#: rows of grain drawn at a time (bounds the hash's 64-bit temporaries to a few MB)
GRAIN_BLOCK_ROWS = 128


def finish_tile(scene: Scene, exposure: np.ndarray, origin: tuple[int, int], stream_index: tuple[int, ...], *,
                noise: bool = True) -> np.ndarray:
    """Film grain (float32 relative exposure) or detector noise (ADU) on the exposure of the scan pixels whose
    top-left one is ``origin`` (u0, v0).

    The grain of each scan pixel is its own normal deviate under the exposure's :func:`noise_key`: a tile and a
    window of the same exposure carry the same grain where they overlap. A digital frame's detector noise is
    drawn from the stream ``noise`` of ``stream_index`` (a tile's row and column): statistically, not pixel for
    pixel, the same in a window."""
    if scene.film.medium == "digital":
        rng = stream(scene, "noise", *stream_index)
        return apply_detector(exposure * scene.film.white_e, scene.detector, rng, noise=noise).adu
    if not noise or scene.film.rms_granularity == 0:
        return exposure.astype(np.float32)
    s = grain_sigma(scene)
    key = noise_key(scene)
    h, w = exposure.shape
    u0, v0 = (int(x) for x in origin)
    cols = np.arange(u0, u0 + w, dtype=np.int64)[None, :]
    out = np.empty((h, w), np.float32)
    for i in range(0, h, GRAIN_BLOCK_ROWS):
        rows = np.arange(v0 + i, v0 + min(i + GRAIN_BLOCK_ROWS, h), dtype=np.int64)[:, None]
        g = hash_normal(rows, cols, GRAIN_SALT, key)
        out[i:i + len(rows)] = exposure[i:i + len(rows)] * (1.0 + s * g)
    return out


def render_tile_into(scene: Scene, key: str, row: int, col: int, window: tuple, frame_window: tuple,
                     store: str, done_dir: str, frames: dict | None = None) -> dict:
    """Render one tile, write it into the Zarr array at ``store`` and mark it done; returns timings.

    Runs on a Dask worker (or in-process). The marker is written after the pixels (atomically, by
    rename), so a tile killed midway has no marker and is rendered again on resume.
    """
    import time

    import zarr

    from .mitsuba_frame import render_tile

    t0 = time.perf_counter()
    frame = frame_for(scene, key, frames)
    t1 = time.perf_counter()
    exposure, variant = render_tile(frame, window, seed=noise_key(scene))
    t2 = time.perf_counter()
    pixels = finish_tile(scene, exposure, window[:2], (row, col))
    arr = zarr.open_array(store, mode="r+")
    u0, v0, w, h = window
    fu, fv = frame_window[0], frame_window[1]
    arr[v0 - fv:v0 - fv + h, u0 - fu:u0 - fu + w] = pixels
    marker = Path(done_dir) / f"{row}_{col}"
    tmp = marker.with_suffix(".tmp")
    tmp.write_text(variant)
    os.replace(tmp, marker)
    return {"row": row, "col": col, "time_setup_s": t1 - t0, "time_render_s": t2 - t1,
            "time_write_s": time.perf_counter() - t2, "variant": variant}
