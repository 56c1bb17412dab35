"""`stellarframe budget`: GOPSS Table 3-3 by simulation (docs/targets.md, Reseau and error budget)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from stellarframe.pipeline.budget import TABLE_3_3_UM, spacing_study
from stellarframe.pipeline.cli import main
from stellarframe.scenes.loader import load_scene

from ..conftest import SCENES

SCENE = SCENES / "gopss-terrain.toml"
#: GOPSS 3.6: residual film distortion at a 1 cm reseau, um
GOPSS_FILM_UM = (1.0, 2.0)


@pytest.mark.mitsuba
@pytest.mark.slow
def test_budget_command(tmp_path, capsys):
    out = tmp_path / "b"
    assert main(["budget", str(SCENE), "--out", str(out), "--trials", "3", "--mensuration-trials", "1",
                 "--no-spacing"]) == 0
    b = json.loads((out / "budget.json").read_text())
    src = b["sources"]
    assert set(src) == {*TABLE_3_3_UM, "mensuration"}
    for k in TABLE_3_3_UM:
        s = src[k]
        assert s["residual_after_um"] < s["residual_before_um"], k
        assert s["table_3_3_um"] == TABLE_3_3_UM[k] and s["trials"] == 3
    # the reseau's marks were measured on a rendered frame
    assert b["reseau_measurement"]["found"] >= 0.99 * b["reseau_measurement"]["expected"] - 8
    assert GOPSS_FILM_UM[0] <= src["film_distortion"]["residual_after_um"] <= GOPSS_FILM_UM[1]
    assert src["refraction"]["residual_after_um"] < 0.1  # ray trace vs Schmid
    assert src["aberration"]["residual_after_um"] < 0.01  # exact vs first order
    rss = np.sqrt(sum(src[k]["residual_after_um"] ** 2 for k in TABLE_3_3_UM))
    assert abs(b["total_rss_um"] - rss) < 1e-9
    assert b["meets_spec"] == (b["total_with_mensuration_um"] <= 4.0)
    assert (out / "report.html").exists() and (out / "budget.png").exists()
    assert "total RSS" in capsys.readouterr().out
    # a campaign's report carries the budget chart when given the budget folder (docs/targets.md, Campaigns)
    camp = tmp_path / "camp"
    # four trials: whether the campaign's statistical tests pass (0) or not (4) is chance, not what is tested here
    assert main(["campaign", str(SCENES / "qian-stellar.toml"), "--trials", "4", "--mode", "windows", "--out", str(camp),
                 "--workers", "1", "--budget", str(out)]) in (0, 4)
    assert (camp / "budget.png").exists() and "Error budget" in (camp / "report.html").read_text()
    assert main(["campaign", str(SCENES / "qian-stellar.toml"), "--trials", "4", "--out", str(tmp_path / "c2"),
                 "--budget", str(tmp_path / "nothing")]) == 2


def test_spacing_study_grows_with_pitch():
    scene = load_scene(SCENE)
    sp = spacing_study(scene, sigma_mark_um=0.5, pitches_mm=(5.0, 10.0, 20.0, 40.0), correlations_mm=(10.0, 30.0),
                       trials=2)
    r10, r30 = np.array(sp["residual_um"]["10.0"]), np.array(sp["residual_um"]["30.0"])
    assert np.all(np.diff(r10) > 0)          # sparser reseau, larger residual
    assert np.all(r30 <= r10 + 0.05)          # smoother film, smaller residual
    assert r30[1] < 1.0 and r10[-1] > 1.5    # 1 cm suffices for a 30 mm field; 4 cm does not for 10 mm
    assert sp["knee_pitch_mm"] in sp["pitches_mm"]


def test_budget_refusals(tmp_path, capsys):
    assert main(["budget", str(SCENES / "qian-stellar.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "terrain" in capsys.readouterr().err
    assert main(["budget", str(SCENE), "--out", str(tmp_path / "o"), "--trials", "1"]) == 2
    assert "--trials" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
