"""CSV tables, read and written in one place for every stage (``stars.csv``, ``truth.csv``,
``reseau.csv``, ``reseau_calibration.csv``, ``landmarks.csv`` ...): floats in shortest round-trip form,
empty cells for missing values; a bad file is refused with one line naming it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .errors import StellarframeInputError

__all__ = ["write_csv", "read_csv", "format_cell", "float_column"]


def format_cell(v) -> str:
    """One CSV cell: booleans as true/false, floats in shortest round-trip form, NaN and None empty."""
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
            w.writerow([format_cell(c[i]) for c in cols])


def read_csv(path: Path, *, what: str = "file", comments: bool = False) -> dict[str, list[str]]:
    """Read a CSV into columns of strings; raises StellarframeInputError naming the file (``what`` says
    which file it is meant to be; ``comments``: lines starting with ``#`` are skipped)."""
    import csv

    p = Path(path)
    if not p.is_file():
        raise StellarframeInputError(f"{p}: {what} not found")
    try:
        with open(p, newline="", encoding="utf-8-sig") as fh:  # a byte-order mark is not part of the header
            rows = [r for r in csv.reader(line for line in fh if not (comments and line.startswith("#")))]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise StellarframeInputError(f"{p}: not a readable CSV file ({exc})") from None
    if not rows:
        raise StellarframeInputError(f"{p}: empty file (expected a header row)")
    header = rows[0]
    for k, r in enumerate(rows[1:], start=2):
        if len(r) != len(header):
            raise StellarframeInputError(f"{p}: line {k} has {len(r)} fields, the header has {len(header)}")
    return {h: [r[i] for r in rows[1:]] for i, h in enumerate(header)}


def float_column(cols: dict[str, list[str]], name: str, path, *, default: float | None = None) -> np.ndarray:
    """Column ``name`` of a :func:`read_csv` result as floats (empty cells NaN). A missing column is
    ``default`` everywhere, or refused when there is no default; a cell that is not a number is refused,
    naming the file, the column and the line."""
    from .errors import DataError

    if name not in cols:
        if default is None:
            raise DataError(f"{path}: missing column {name}")
        n = len(next(iter(cols.values()))) if cols else 0
        return np.full(n, default)
    out = np.empty(len(cols[name]))
    for k, x in enumerate(cols[name]):
        try:
            out[k] = float(x) if x != "" else np.nan
        except ValueError:
            raise DataError(f"{path}: column {name}, line {k + 2}: {x!r} is not a number") from None
    return out
