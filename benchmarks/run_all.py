"""Run the benchmarks: ``./dev bench [NAME ...]`` (default: all). Each prints its own table."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv):
    names = argv or sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))
    for name in names:
        path = HERE / f"bench_{name}.py"
        if not path.is_file():
            raise SystemExit(f"no benchmark {name!r}; have: " + ", ".join(p.stem[6:] for p in HERE.glob("bench_*.py")))
        print(f"\n== {name} ==")
        spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        mod.main([])


if __name__ == "__main__":
    main(sys.argv[1:])
