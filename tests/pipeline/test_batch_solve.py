"""``stellarframe solve`` over many images (pipeline/batch_solve.py): one table, a row per image, failures that say
why, the same answers in one process and on a Dask cluster."""

import csv
import shutil

import erfa
import numpy as np
import pyarrow.parquet as pq
import pytest

from stellarframe.pipeline.batch_solve import COLUMNS, expand_images
from stellarframe.pipeline.cli import main
from stellarframe.scenes.errors import StellarframeInputError

from ..conftest import real_data

#: the two frames of one camera (tests/data/real/starfields, horizontal field 10.95 deg) and the reference
#: solutions' tolerance of tests/pipeline/test_solve_real.py (two solvers agreeing to a few arcsec)
FRAMES = ("jan1_g90_e100ms.jpg", "jan1_g90_e50ms.jpg")
FOV_DEG = 10.95
BORESIGHT_TOL_ARCSEC = 30.0


@pytest.fixture
def folder(tmp_path):
    src = real_data("starfields")
    d = tmp_path / "frames"
    d.mkdir()
    for f in FRAMES:
        shutil.copy(src / f, d / f)
    (d / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4)  # a PNG header, then garbage
    (d / "notes.txt").write_text("not an image")
    refs = {r["file"]: r for r in csv.DictReader(open(src / "solutions.csv"))}
    return d, refs


def test_expand_images(folder, tmp_path):
    d, _ = folder
    got = expand_images([str(d), str(d / FRAMES[0]), str(d / "*.jpg")])
    assert [p.name for p in got] == ["broken.png"] + list(FRAMES)  # sorted, each once, the .txt left out
    with pytest.raises(StellarframeInputError, match="no such file"):
        expand_images([str(d / "missing.fits")])
    with pytest.raises(StellarframeInputError, match="matches no file"):
        expand_images([str(d / "*.fits")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(StellarframeInputError, match="holds no image"):
        expand_images([str(tmp_path / "empty")])


def _rows(out):
    table = pq.read_table(out / "solutions.parquet").to_pylist()
    with open(out / "solutions.csv") as fh:
        assert [r["file"] for r in csv.DictReader(fh)] == [r["file"] for r in table]
    return table


@pytest.mark.slow
@pytest.mark.real_data
def test_batch_solve_one_table_with_the_failures(folder, tmp_path, capsys):
    d, refs = folder
    out = tmp_path / "o"
    assert main(["solve", str(d), "--fov-deg", str(FOV_DEG), "--out", str(out), "--workers", "1"]) == 0
    rows = _rows(out)
    assert list(rows[0]) == list(COLUMNS)
    assert [r["ok"] for r in rows] == [False, True, True]
    assert "not a readable image" in rows[0]["reason"] and "broken.png" in capsys.readouterr().out
    for r in rows[1:]:
        ref = refs[r["file"].rsplit("/", 1)[-1]]
        sep = np.degrees(erfa.seps(*np.radians([r["ra_deg"], r["dec_deg"], float(ref["ra_deg"]), float(ref["dec_deg"])])))
        assert sep * 3600 < BORESIGHT_TOL_ARCSEC
        assert r["stars"] >= 20 and 0 < r["sigma_boresight_arcsec"] < 10 and r["time_s"] > 0
    # the same images on a local Dask cluster: the same answers, in the same order
    out2 = tmp_path / "o2"
    assert main(["solve", str(d / "*.jpg"), str(d / "broken.png"), "--fov-deg", str(FOV_DEG), "--out", str(out2),
                 "--workers", "2"]) == 0
    rows2 = _rows(out2)
    assert [r["file"].rsplit("/", 1)[-1] for r in rows2] == list(FRAMES) + ["broken.png"]
    for a, b in zip(rows[1:], rows2[:2]):
        assert a["ra_deg"] == b["ra_deg"] and a["dec_deg"] == b["dec_deg"] and a["stars"] == b["stars"]


def test_batch_refusals(folder, tmp_path, capsys):
    d, _ = folder
    assert main(["solve", str(d), "--fov-deg", str(FOV_DEG)]) == 2  # a batch needs --out
    assert "needs --out" in capsys.readouterr().err
    assert main(["solve", str(d / "*.fits"), "--fov-deg", str(FOV_DEG), "--out", str(tmp_path / "o")]) == 2
    assert main(["solve", str(d), "--fov-deg", str(FOV_DEG), "--out", str(tmp_path / "o"), "--workers", "0"]) == 2
    assert not (tmp_path / "o").exists()
