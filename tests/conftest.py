"""Shared fixtures: paths to the bundled scenes and the real data carried in ``tests/data/real``."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
# The real images the tests use live in the repository (licence notes in its README.md), so that a
# clone with nothing beside it passes the suite.
REAL_DATA = ROOT / "tests" / "data" / "real"


def pytest_configure(config):
    """Caches the suite writes (catalogue .npz, lost-in-space database) go to a temporary folder, removed
    at the end, not into the user's ~/.cache (subprocesses inherit the variable)."""
    if "STELLARFRAME_CACHE" not in os.environ:
        config._stellarframe_cache = tempfile.mkdtemp(prefix="stellarframe-test-cache-")
        os.environ["STELLARFRAME_CACHE"] = config._stellarframe_cache


def _no_mitsuba_reason() -> str | None:
    """Why Mitsuba's vectorised variants cannot run here, or None when one can."""
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        return "mitsuba is not installed"
    from stellarframe.render.variant import choose_variant

    if choose_variant("auto").startswith("scalar"):
        return "no vectorised Mitsuba variant here (needs libLLVM >= 19, which ./dev installs, or a CUDA GPU)"
    return None


def pytest_runtest_setup(item):
    """Every ``mitsuba`` test skips for the same reason where Mitsuba cannot render."""
    if item.get_closest_marker("mitsuba") is not None:
        reason = _no_mitsuba_reason()
        if reason:
            pytest.skip(reason)


def pytest_unconfigure(config):
    tmp = getattr(config, "_stellarframe_cache", None)
    if tmp:
        os.environ.pop("STELLARFRAME_CACHE", None)
        shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture(scope="session")
def catalog():
    from stellarframe.scenes.catalog import load_hipparcos

    return load_hipparcos()


def real_data(*parts) -> Path:
    """Path of a file or folder of the bundled real data; a missing one is an error, not a skip."""
    p = REAL_DATA.joinpath(*parts)
    if not p.exists():
        raise FileNotFoundError(f"bundled real data missing: {p}")
    return p
