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


def _product_modules():
    import ast

    for folder in PRODUCT:
        for f in sorted((ROOT / folder).glob("*.py")):
            yield f"{folder}/{f.name}", ast.parse(f.read_text())


def test_no_module_level_mutable_state():
    """No module holds a list, dict, set, counter or other mutable object at its top level (caches are
    objects their callers own; constant tables are tuples or MappingProxyType)."""
    import ast

    mutable_calls = {"dict", "list", "set", "defaultdict", "OrderedDict", "Counter", "count", "deque", "bytearray"}
    bad = []
    for name, tree in _product_modules():
        for node in tree.body:
            if isinstance(node, ast.Global):
                bad.append(f"{name}:{node.lineno} global")
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
            value = getattr(node, "value", None)
            if not targets or value is None or any(getattr(t, "id", "") == "__all__" for t in targets):
                continue
            call = value.func.attr if isinstance(value, ast.Call) and isinstance(value.func, ast.Attribute) else \
                value.func.id if isinstance(value, ast.Call) and isinstance(value.func, ast.Name) else None
            if isinstance(value, (ast.List, ast.Dict, ast.Set, ast.ListComp, ast.DictComp, ast.SetComp)) \
                    or call in mutable_calls:
                bad.append(f"{name}:{node.lineno}")
        for node in ast.walk(tree):
            if isinstance(node, ast.Global):
                bad.append(f"{name}:{node.lineno} global")
    assert not bad, bad


def test_no_private_name_reached_across_modules():
    """``from stellarframe.x import _name`` and ``module._name`` of another stellarframe module are absent."""
    import ast

    bad = []
    for name, tree in _product_modules():
        mods = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(("stellarframe", "")) and (
                    node.level > 0 or (node.module or "").startswith("stellarframe")):
                for a in node.names:
                    if a.name.startswith("_") and not a.name.startswith("__"):
                        bad.append(f"{name}:{node.lineno} imports {a.name}")
                    mods.add(a.asname or a.name)
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__") \
                    and isinstance(node.value, ast.Name) and node.value.id in mods:
                bad.append(f"{name}:{node.lineno} {node.value.id}.{node.attr}")
    assert not bad, bad


def test_every_command_and_option_is_explained():
    """Every subcommand has a description and every option and argument a help line (`stellarframe CMD -h`)."""
    import argparse

    from stellarframe.pipeline.cli import build_parser

    p = build_parser()
    subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    assert len(subs) == 1
    missing = []
    for name, sp in subs[0].choices.items():
        if not sp.description:
            missing.append(f"{name}: no description")
        for act in sp._actions:
            if isinstance(act, argparse._HelpAction):
                continue
            if not act.help or act.help == argparse.SUPPRESS:
                missing.append(f"{name} {'/'.join(act.option_strings) or act.dest}: no help")
    assert not missing, missing


def test_python_dash_m_runs_the_command_line():
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "stellarframe", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("stellarframe ")
