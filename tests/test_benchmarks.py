"""Every benchmark runs (``./dev bench NAME --smoke``: its smallest sizes) and writes its JSON record, so that none
can rot between the runs that measure (benchmarks/run_all.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
NAMES = sorted(p.stem.removeprefix("bench_") for p in BENCH.glob("bench_*.py"))
#: a smoke run's wall-time bound (s): the slowest (campaign: two Dask campaigns) takes ~40 s on 2 busy cores
SMOKE_TIMEOUT_S = 600


def _run(args, results: Path):
    env = {**os.environ, "STELLARFRAME_BENCH_RESULTS": str(results)}
    return subprocess.run([sys.executable, str(BENCH / "run_all.py"), *args], capture_output=True, text=True, env=env,
                          cwd=ROOT, timeout=SMOKE_TIMEOUT_S)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_benchmark_smoke_run_writes_its_record(tmp_path, name):
    r = _run([name, "--smoke"], tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    files = list(tmp_path.glob(f"{name}-*.json"))
    assert len(files) == 1
    rec = json.loads(files[0].read_text())
    assert rec["ok"] and rec["error"] is None
    assert rec["benchmark"] == name and rec["options"] == ["--smoke"]
    assert rec["machine"]["cores_usable"] >= 1 and rec["machine"]["cpu_model"]
    assert rec["versions"]["numpy"] != "not installed" and rec["versions"]["mitsuba"] != "not installed"
    assert "pyceres" in rec["versions"]  # a peer's version, or that it is not installed
    assert len(rec["table"]) >= 3  # the printed table: a title, a header and at least one row
    assert rec["rows"]  # and the same figures as structured rows


def test_unknown_benchmark_and_failing_benchmark(tmp_path):
    r = _run(["no-such"], tmp_path)
    assert r.returncode == 2 and "no benchmark 'no-such'" in r.stderr
    assert not list(tmp_path.iterdir())
    # an option the benchmark refuses: the run fails (exit 1) and its record says so
    r = _run(["attitude", "--no-such-option"], tmp_path)
    assert r.returncode == 1
    rec = json.loads(next(tmp_path.glob("attitude-*.json")).read_text())
    assert not rec["ok"] and rec["error"] == "exit 2"
