"""Shared fixtures: paths to the bundled scenes and the real data beside the checkout."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
# ../shared beside the checkout (DESIGN.md); CI copies it there too
SHARED = Path(os.environ.get("STELLARFRAME_SHARED", ROOT.parent / "shared"))


@pytest.fixture(scope="session")
def catalog():
    from stellarframe.scenes.catalog import load_hipparcos

    return load_hipparcos()


def real_data(*parts) -> Path:
    p = SHARED.joinpath("data", "real", *parts)
    if not p.exists():
        pytest.skip(f"real data not found at {p} (set STELLARFRAME_SHARED)")
    return p
