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

__all__ = ["OutputDir", "write_csv", "write_json", "read_csv", "to_jsonable"]


class OutputDir:
    """Context manager: ``with OutputDir(path) as stage: write into stage``; committed on success."""

    def __init__(self, target: str | os.PathLike):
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


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(float(v)) else repr(float(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if v is None:
        return ""
    return str(v)


def write_csv(path: Path, columns: dict) -> None:
    """Write equal-length columns as CSV (floats in shortest round-trip form)."""
    import csv

    names = list(columns)
    n = len(next(iter(columns.values()))) if names else 0
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(names)
        cols = [columns[k] for k in names]
        for i in range(n):
            w.writerow([_fmt(c[i]) for c in cols])


def read_csv(path: Path) -> dict[str, list[str]]:
    """Read a CSV into columns of strings; raises StellarframeInputError naming the file."""
    import csv

    p = Path(path)
    if not p.is_file():
        raise StellarframeInputError(f"{p}: file not found")
    try:
        with open(p, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise StellarframeInputError(f"{p}: not a readable CSV file ({exc})") from None
    if not rows:
        raise StellarframeInputError(f"{p}: empty file (expected a header row)")
    header = rows[0]
    for k, r in enumerate(rows[1:], start=2):
        if len(r) != len(header):
            raise StellarframeInputError(f"{p}: line {k} has {len(r)} fields, the header has {len(header)}")
    return {h: [r[i] for r in rows[1:]] for i, h in enumerate(header)}
