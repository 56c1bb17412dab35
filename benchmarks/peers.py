"""The benchmark-only peers (``pip install -e '.[bench]'``): which are installed, and the line a benchmark prints
for one that is not (its column is then left out; the smoke run of a fresh clone has none of them)."""

from __future__ import annotations

import importlib.util


def have(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def missing_note(module: str) -> str:
    return f"({module} not installed: pip install -e '.[bench]'; its column is left out)"
