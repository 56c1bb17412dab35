"""Atomic output folders: everything is written to a staging folder and moved in at the end.

A command that fails (bad input, a bug, Ctrl-C) leaves the target folder as it was: new products
appear all together or not at all. Files are moved in with ``os.replace`` (atomic per file on POSIX);
a target that does not exist yet is created by renaming the whole staging folder.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from stellarframe.scenes.errors import StellarframeInputError
from stellarframe.scenes.tables import read_csv, write_csv

# write_csv and read_csv are scenes/tables.py's, named here too for the stages' callers
__all__ = ["OutputDir", "write_csv", "write_json", "write_parquet", "read_csv", "to_jsonable"]


class OutputDir:
    """Context manager: ``with OutputDir(path) as stage: write into stage``; committed on success."""

    def __init__(self, target: str | os.PathLike):
        if not str(target).strip():
            raise StellarframeInputError("--out: an empty path (give the output folder)")
        self.target = Path(target)
        if self.target.exists() and not self.target.is_dir():
            raise StellarframeInputError(f"--out {self.target}: exists and is not a folder")
        anchor = self.target.parent
        while not anchor.exists():
            anchor = anchor.parent
        if not os.access(anchor, os.W_OK):
            raise StellarframeInputError(f"--out {self.target}: {anchor} is not writable")
        self._anchor = anchor
        self.stage: Path | None = None

    def __enter__(self) -> Path:
        self.stage = Path(tempfile.mkdtemp(dir=self._anchor, prefix=f".{self.target.name}.staging-"))
        return self.stage

    def __exit__(self, exc_type, exc, tb) -> bool:
        try:
            if exc_type is None:
                self._commit()
        finally:
            if self.stage is not None and self.stage.exists():
                shutil.rmtree(self.stage, ignore_errors=True)
        return False

    def _commit(self) -> None:
        self.target.parent.mkdir(parents=True, exist_ok=True)
        if not self.target.exists():
            os.rename(self.stage, self.target)
            return
        for item in sorted(self.stage.iterdir()):
            dest = self.target / item.name
            if dest.is_dir() and not dest.is_symlink():
                shutil.rmtree(dest)
            os.replace(item, dest)


def to_jsonable(obj):
    """numpy scalars/arrays -> Python; NaN and infinities -> None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def write_json(path: Path, obj) -> None:
    Path(path).write_text(json.dumps(to_jsonable(obj), indent=2, sort_keys=True) + "\n", encoding="utf-8")


def write_parquet(path: Path, rows: list[dict]) -> None:
    """Rows (dicts with the same keys) as one Parquet table, atomically: a reader sees the whole file or
    nothing (a campaign's batches)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    cols = {k: [r[k] for r in rows] for k in rows[0]}
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        pq.write_table(pa.table(cols), tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
