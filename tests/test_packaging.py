"""Packaging: one version string, ``python -m stellarframe``, imports a static reader can follow."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from importlib import metadata

import stellarframe

from .conftest import ROOT

PRODUCT = ("scenes", "render", "measure", "adjust", "pipeline", "stellarframe")


def test_one_version_string():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert metadata.version("stellarframe") == stellarframe.__version__


def test_python_dash_m_stellarframe():
    r = subprocess.run([sys.executable, "-m", "stellarframe", "--version"], capture_output=True, text=True,
                       timeout=120, cwd="/")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"stellarframe {stellarframe.__version__}"


def test_no_import_climbs_above_its_folder():
    """``from ..x`` inside a top-level folder resolves only through the installed mapping; product code
    imports the other stages as ``stellarframe.<stage>`` (the links in ``stellarframe/``)."""
    bad = []
    for folder in PRODUCT:
        for f in (ROOT / folder).glob("*.py"):
            for n, line in enumerate(f.read_text().splitlines(), 1):
                if re.match(r"\s*from\s+\.\.", line):
                    bad.append(f"{folder}/{f.name}:{n}")
    assert not bad, bad
    for sub in PRODUCT[:-1]:
        link = ROOT / "stellarframe" / sub
        assert link.is_symlink() and link.resolve() == (ROOT / sub).resolve(), sub
