"""Atomic output folders: everything is written to a staging folder and swapped in at the end.

A command that fails (bad input, a bug, Ctrl-C, SIGTERM: the command line turns it into an exit that
unwinds, pipeline/cli.py) leaves the target folder as it was and removes its staging folder: new
products appear all together or not at all. The target is checked before any work: its nearest existing
ancestor must be a folder this process can create entries in (a probe folder is made and removed).

- A new target: the staging folder is renamed to it (one rename).
- An existing target (the default, ``merge=False``): replaced as a whole. It is renamed aside, the
  staging folder renamed in, and the old one removed; if the second rename fails the old folder is
  renamed back and the command says why (exit 2), so the old results stay intact.
- ``merge=True`` (``adjust``, ``calibrate``: a file added to a measurement folder; ``mission``: its folder
  holds the campaign's resumable batches and manifest): each staged file
  replaces its namesake; every replaced file is kept aside until all are in, and put back if any move
  fails, so the folder holds all the new files or none of them.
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
    """Context manager: ``with OutputDir(path) as stage: write into stage``; committed on success.

    ``merge``: add the staged files to an existing folder instead of replacing it (module docstring).
    ``inputs``: the paths the command reads; one inside an existing target that would be replaced is
    refused before any work (the replacement would delete it).
    """

    def __init__(self, target: str | os.PathLike, *, merge: bool = False, inputs=()):
        if not str(target).strip():
            raise StellarframeInputError("--out: an empty path (give the output folder)")
        self.target = Path(target)
        self.merge = merge
        if self.target.exists() and not self.target.is_dir():
            raise StellarframeInputError(f"--out {self.target}: exists and is not a folder")
        if self.target.is_dir() and not merge:
            # replacing the folder would delete an input read from it (measure DIR/image.fits --out DIR)
            root = self.target.resolve()
            for p in inputs:
                q = Path(p).resolve()
                if q == root or root in q.parents:
                    raise StellarframeInputError(f"--out {self.target}: holds the input {p}, and the folder is replaced "
                                                 "as a whole; give another output folder")
        anchor = self.target.parent
        while not anchor.exists():
            if anchor.is_symlink():
                raise StellarframeInputError(f"--out {self.target}: {anchor} is a broken link")
            anchor = anchor.parent
        if not anchor.is_dir():
            raise StellarframeInputError(f"--out {self.target}: {anchor} is a file, not a folder")
        try:  # the test that counts: can this process create (and remove) a folder there
            probe = tempfile.mkdtemp(dir=anchor, prefix=f".{self.target.name}.probe-")
            os.rmdir(probe)
        except OSError as exc:
            raise StellarframeInputError(f"--out {self.target}: cannot write in {anchor} ({exc.strerror or exc})") from None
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
        assert self.stage is not None
        try:
            self.target.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StellarframeInputError(f"--out {self.target}: cannot create {self.target.parent} "
                                         f"({exc.strerror or exc}); nothing was written") from None
        if not self.target.exists():
            os.rename(self.stage, self.target)
            return
        if self.merge:
            self._merge()
            return
        old = Path(tempfile.mkdtemp(dir=self.target.parent, prefix=f".{self.target.name}.old-"))
        os.rmdir(old)
        try:
            os.rename(self.target, old)
        except OSError as exc:
            raise StellarframeInputError(f"--out {self.target}: the existing folder cannot be replaced "
                                         f"({exc.strerror or exc}); its old results are intact") from None
        try:
            os.rename(self.stage, self.target)
        except OSError as exc:
            os.rename(old, self.target)
            raise StellarframeInputError(f"--out {self.target}: the existing folder cannot be replaced "
                                         f"({exc.strerror or exc}); its old results are intact") from None
        shutil.rmtree(old, ignore_errors=True)

    def _merge(self) -> None:
        """Every staged file in, or none: replaced files wait in a side folder until all are in."""
        assert self.stage is not None
        aside = Path(tempfile.mkdtemp(dir=self.target, prefix=".replaced-"))
        done: list[tuple[Path, Path | None]] = []
        try:
            for item in sorted(self.stage.iterdir()):
                dest = self.target / item.name
                kept = None
                if dest.exists() or dest.is_symlink():
                    kept = aside / item.name
                    os.rename(dest, kept)
                done.append((dest, kept))
                os.replace(item, dest)
        except OSError as exc:
            for dest, kept in reversed(done):
                if dest.exists() and (kept is None or kept.exists()):
                    if dest.is_dir() and not dest.is_symlink():
                        shutil.rmtree(dest, ignore_errors=True)
                    else:
                        dest.unlink(missing_ok=True)
                if kept is not None and kept.exists():
                    os.rename(kept, dest)
            shutil.rmtree(aside, ignore_errors=True)
            raise StellarframeInputError(f"--out {self.target}: {exc.filename or 'a file'} cannot be replaced "
                                         f"({exc.strerror or exc}); the folder is as it was") from None
        shutil.rmtree(aside, ignore_errors=True)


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
