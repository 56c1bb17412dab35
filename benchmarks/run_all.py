"""Run the benchmarks: ``./dev bench [NAME ...]`` (default: all). Each prints its own table."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv):
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    names = argv or sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))
    for name in names:
        path = HERE / f"bench_{name}.py"
        if not path.is_file():
            raise SystemExit(f"no benchmark {name!r}; have: " + ", ".join(p.stem[6:] for p in HERE.glob("bench_*.py")))
        print(f"\n== {name} ==")
        # imported by name from its folder (not exec'd from a path), so that a process pool can pickle
        # the benchmark's functions: spawned workers inherit sys.path and import the same module
        mod = importlib.import_module(f"bench_{name}")
        mod.main([])


if __name__ == "__main__":
    main(sys.argv[1:])
