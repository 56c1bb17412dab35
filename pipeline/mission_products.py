"""What a mission's measuring and adjusting stage receives (docs/mission.md "The team's knowledge"), in memory
and on disk.

:class:`MissionProducts` holds no truth: the mission scene (the design and the measurement settings), the
team's knowledge (the ephemeris and its covariance, the exposure times, the pre-flight calibration, the nominal
stellar mounts, the reseau calibration, the targets' names and the frames each was transferred to, the control
survey), the stellar frames (image and the frame's a-priori knowledge), the in-flight calibration frame and
each terrain frame's windows. :func:`write_products` puts them in a folder (``knowledge.json``, ``arrays.npz``,
one scene file per stellar frame) and :func:`read_products` reads them back, so that the measuring stage can
run where the truth never was (tests/pipeline/test_mission.py deletes it).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stellarframe.measure.image_io import MeasuredImage
from stellarframe.render.terrain_windows import ScanWindow
from stellarframe.scenes.errors import DataError
from stellarframe.scenes.loader import load_scene, scene_to_toml
from stellarframe.scenes.model import Scene

__all__ = ["StellarFrame", "TerrainScans", "MissionProducts", "write_products", "read_products"]

_VERSION = 1


@dataclass(frozen=True, eq=False)
class StellarFrame:
    """A stellar frame as the team receives it: the image (ADU, with the detector's gain and saturation) and
    what the team knows before it is solved (the frame's scene with its a-priori attitude and the calibrated
    camera: pipeline/stellar.py ``team_scene``)."""

    image: MeasuredImage
    team: Scene


@dataclass(frozen=True, eq=False)
class TerrainScans:
    """One terrain frame's windowed read-out: the targets' windows by landmark index, the crosses' by
    (row, column) of the reseau."""

    targets: dict
    crosses: dict


@dataclass(frozen=True, eq=False)
class MissionProducts:
    """Everything the measuring and adjusting stage receives (module docstring); ``stellar`` holds per exposure
    a tuple of :class:`StellarFrame` per stellar camera, ``scans`` per exposure a :class:`TerrainScans`."""

    scene: Scene
    knowledge: dict
    stellar: tuple
    calibration: StellarFrame | None
    scans: tuple


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return {"__array__": obj.tolist(), "dtype": str(obj.dtype)}
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _from_json(obj):
    if isinstance(obj, dict):
        if "__array__" in obj:
            return np.asarray(obj["__array__"], dtype=obj["dtype"])
        return {k: _from_json(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_from_json(v) for v in obj]
    return obj


def _compact(data: np.ndarray) -> np.ndarray:
    """An image as float32 where that is exact (ADU counts below 2^24 are), else as it is."""
    a = np.asarray(data)
    f = a.astype(np.float32)
    return f if np.array_equal(f, a) else a


def _frame_meta(f: StellarFrame) -> dict:
    return {"gain_e_per_adu": f.image.gain_e_per_adu, "saturation_adu": f.image.saturation_adu}


def write_products(folder: Path, products: MissionProducts) -> None:
    """The products into ``folder`` (created; a new folder is filled in a staging folder beside it and renamed
    into place, so a reader sees all of it or none)."""
    folder = Path(folder)
    if folder.exists():
        raise DataError(f"{folder}: exists; the products go into a new folder")
    folder.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.staging-"))
    try:
        _fill(stage, products)
        os.rename(stage, folder)
    finally:  # nothing half-written: the staging folder goes whatever happened
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)


def _fill(stage: Path, products: MissionProducts) -> None:
    arrays: dict = {}
    meta: dict = {"version": _VERSION, "stellar": [], "scans": []}
    (stage / "scene.toml").write_text(scene_to_toml(products.scene), encoding="utf-8")
    for j, frames in enumerate(products.stellar):
        row = []
        for s, f in enumerate(frames):
            name = f"stellar_{j}_{s}"
            arrays[name] = _compact(f.image.data)
            (stage / f"{name}.toml").write_text(scene_to_toml(f.team), encoding="utf-8")
            row.append({"name": name, **_frame_meta(f)})
        meta["stellar"].append(row)
    if products.calibration is not None:
        arrays["calibration"] = _compact(products.calibration.image.data)
        (stage / "calibration.toml").write_text(scene_to_toml(products.calibration.team), encoding="utf-8")
        meta["calibration"] = _frame_meta(products.calibration)
    for j, sc in enumerate(products.scans):
        entry = {"targets": [], "crosses": []}
        for i, w in sc.targets.items():
            arrays[f"target_{j}_{i}"] = w.pixels
            entry["targets"].append([int(i), w.u0, w.v0])
        for (r, c), w in sc.crosses.items():
            arrays[f"cross_{j}_{r}_{c}"] = w.pixels
            entry["crosses"].append([int(r), int(c), w.u0, w.v0])
        meta["scans"].append(entry)
    meta["knowledge"] = _jsonable(products.knowledge)
    np.savez(stage / "arrays.npz", **arrays)
    (stage / "products.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")


def read_products(folder: Path) -> MissionProducts:
    """The products of :func:`write_products` (a missing or corrupt file raises :class:`DataError` naming it)."""
    folder = Path(folder)
    try:
        meta = json.loads((folder / "products.json").read_text(encoding="utf-8"))
        arrays = np.load(folder / "arrays.npz")
    except (OSError, ValueError) as exc:
        raise DataError(f"{folder}: not a mission products folder ({exc})") from None
    if meta.get("version") != _VERSION:
        raise DataError(f"{folder / 'products.json'}: version {meta.get('version')!r}, expected {_VERSION}")
    scene = load_scene(folder / "scene.toml")
    try:
        return _assemble(folder, meta, arrays, scene)
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{folder}: an incomplete mission products folder (products.json names "
                        f"{exc.__class__.__name__}: {exc}, which arrays.npz or the folder lacks)") from None


def _assemble(folder: Path, meta: dict, arrays, scene: Scene) -> MissionProducts:
    def frame(data, m, toml: Path) -> StellarFrame:
        return StellarFrame(MeasuredImage(np.asarray(data, np.float64), m["gain_e_per_adu"], m["saturation_adu"], {}),
                            load_scene(toml))

    stellar = tuple(tuple(frame(arrays[f["name"]], f, folder / f"{f['name']}.toml") for f in row)
                    for row in meta["stellar"])
    calibration = (frame(arrays["calibration"], meta["calibration"], folder / "calibration.toml")
                   if "calibration" in meta else None)
    scans = []
    for j, entry in enumerate(meta["scans"]):
        targets = {i: ScanWindow(u0, v0, arrays[f"target_{j}_{i}"]) for i, u0, v0 in entry["targets"]}
        crosses = {(r, c): ScanWindow(u0, v0, arrays[f"cross_{j}_{r}_{c}"]) for r, c, u0, v0 in entry["crosses"]}
        scans.append(TerrainScans(targets, crosses))
    return MissionProducts(scene, _from_json(meta["knowledge"]), stellar, calibration, tuple(scans))
