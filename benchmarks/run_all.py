"""Run the benchmarks: ``./dev bench [NAME ...] [OPTIONS]`` (default: all). Each prints its own table.

The options after the names go to every benchmark named (``./dev bench terrain --quick``,
``./dev bench centroid --smoke``; ``--smoke``: every benchmark's smallest sizes, the run the test suite makes
so that none can rot). Each run's printed tables are also written as JSON, with the machine (cores, CPU
model, memory), the package versions and the commit, to ``benchmarks/results/NAME-UTCSTAMP.json`` (or under
``$STELLARFRAME_BENCH_RESULTS``), so that a change in speed shows in the history. A benchmark that raises
is reported, the others still run, and the exit status is 1.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import importlib
import io
import json
import os
import platform
import subprocess
import sys
import time
import traceback
from pathlib import Path

from stellarframe.pipeline.provenance import package_versions

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
#: the packages whose versions a result records besides the product's own (pipeline/provenance.py)
PEERS = ("dask", "distributed", "tetra3rs", "galsim", "sep", "photutils", "pyceres")


def available() -> list[str]:
    return sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))


def machine() -> dict:
    """The machine a figure was measured on: cores (usable and online), CPU model, memory, OS, Python."""
    model = platform.processor() or ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    mem_gib = None
    with contextlib.suppress(OSError, ValueError):
        mem_gib = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cores_usable": usable, "cores_online": os.cpu_count(), "cpu_model": model, "memory_gib": mem_gib,
            "platform": platform.platform(), "python": platform.python_version()}


def commit() -> str:
    r = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty"], capture_output=True, text=True)
    return r.stdout.strip() if r.returncode == 0 else "unknown"


class _Tee(io.TextIOBase):
    """Writes to the terminal and keeps a copy: the benchmark's printed tables."""

    def __init__(self, stream):
        self.stream, self.buf = stream, io.StringIO()

    def write(self, s):
        self.stream.write(s)
        self.buf.write(s)
        return len(s)

    def flush(self):
        self.stream.flush()


def results_dir() -> Path:
    return Path(os.environ.get("STELLARFRAME_BENCH_RESULTS", HERE / "results"))


def write_result(name: str, options: list[str], text: str, rows, wall_s: float, error: str | None) -> Path:
    """The run's JSON record, written atomically (a temporary file renamed into place)."""
    stamp = dt.datetime.now(dt.timezone.utc)
    rec = {"benchmark": name, "options": options, "utc": stamp.isoformat(timespec="seconds"), "wall_s": round(wall_s, 3),
           "commit": commit(), "machine": machine(), "versions": package_versions(PEERS), "ok": error is None, "error": error,
           "table": text.splitlines(), "rows": rows}
    out = results_dir()
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}-{stamp.strftime('%Y%m%dT%H%M%SZ')}.json"
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(rec, indent=1, default=str) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def main(argv) -> int:
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    names = []
    while argv and not argv[0].startswith("-"):
        names.append(argv.pop(0))
    options = argv
    names = names or available()
    unknown = [n for n in names if n not in available()]
    if unknown:
        print(f"no benchmark {unknown[0]!r}; have: " + ", ".join(available()), file=sys.stderr)
        return 2
    failed = []
    for name in names:
        print(f"\n== {name} ==", flush=True)
        tee = _Tee(sys.stdout)
        t0 = time.perf_counter()
        rows, error = None, None
        try:
            # imported by name from its folder (not exec'd from a path), so that a process pool can pickle
            # the benchmark's functions: spawned workers inherit sys.path and import the same module
            mod = importlib.import_module(f"bench_{name}")
            with contextlib.redirect_stdout(tee):
                rows = mod.main(list(options))
        except SystemExit as exc:  # argparse's refusal of an option, or a benchmark's own exit
            if exc.code not in (0, None):
                error = f"exit {exc.code}"
        except Exception:  # report it, keep its traceback in the record, run the others
            error = traceback.format_exc()
            print(error, file=sys.stderr)
        path = write_result(name, options, tee.buf.getvalue(), rows, time.perf_counter() - t0, error)
        print(f"(table also in {path})")
        if error:
            failed.append(name)
    if failed:
        print("failed: " + ", ".join(failed), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
