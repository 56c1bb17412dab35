"""`stellarframe triangulate` on the bundled GOPSS cases (docs/targets.md, GOPSS combined adjustment)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stellarframe.pipeline.cli import main
from stellarframe.pipeline.outputs import read_csv

from ..conftest import SCENES

#: GOPSS 3.4.2's headline landmark accuracy for the three-photo model, feet
GOPSS_CROSS_FT, GOPSS_ALONG_FT = 39.0, 42.0


@pytest.mark.parametrize("case", ["resection", "three-photo", "strip"])
def test_triangulate_cases(tmp_path, capsys, case):
    out = tmp_path / case
    assert main(["triangulate", str(SCENES / f"gopss-{case}.toml"), "--out", str(out)]) == 0
    sol = json.loads((out / "solution.json").read_text())
    lm = read_csv(out / "landmarks.csv")
    assert {"id", "x_m", "y_m", "z_m", "sigma_cross_m", "sigma_along_m", "sigma_up_m"} <= set(lm)
    assert 0.0 < sol["chi2_pvalue"] < 1.0 and sol["redundancy"] > 0
    assert len(sol["frames"]) == {"resection": 1, "three-photo": 3, "strip": 9}[case]
    err = np.array([[float(lm[f"error_{k}_m"][i]) for k in ("along", "cross", "up")] for i in range(len(lm["id"]))])
    sig = np.array([[float(lm[f"sigma_{k}_m"][i]) for k in ("along", "cross", "up")] for i in range(len(lm["id"]))])
    assert np.all(np.abs(err) < 5 * sig)  # errors consistent with the stated covariance
    if case == "three-photo":
        ft = 0.3048
        assert 0.7 * GOPSS_CROSS_FT < sol["landmark_sigma_m"]["cross"] / ft < 1.3 * GOPSS_CROSS_FT
        assert 0.7 * GOPSS_ALONG_FT < sol["landmark_sigma_m"]["along"] / ft < 1.3 * GOPSS_ALONG_FT
    assert "landmark sigma" in capsys.readouterr().out or case == "resection"


def test_triangulate_refusals(tmp_path, capsys):
    assert main(["triangulate", str(SCENES / "qian-stellar.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "terrain" in capsys.readouterr().err
    assert main(["triangulate", str(SCENES / "gopss-three-photo.toml"), "--out", str(tmp_path / "o"), "--trials", "1"]) == 2
    assert "--trials" in capsys.readouterr().err
    assert main(["triangulate", str(SCENES / "gopss-resection.toml"), "--out", str(tmp_path / "o"),
                 "--set", "adjustment.control_points=0"]) == 2
    assert "no ground points" in capsys.readouterr().err
    assert main(["triangulate", str(SCENES / "gopss-three-photo.toml"), "--out", str(tmp_path / "o"),
                 "--set", "adjustment.frames=4"]) == 2
    assert "[adjustment] frames" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
