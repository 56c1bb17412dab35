"""Campaigns: a real Dask scheduler with two worker processes (one killed mid-run), SIGKILL and
resume, determinism, and refusals."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import numpy as np
import pytest

from stellarframe.pipeline.cli import main

from ..conftest import SCENES

pytestmark = [pytest.mark.slow]

SCENE = str(SCENES / "qian-stellar.toml")
PY = sys.executable
#: two-sided false-alarm rate of this file's acceptance bands: the campaign's own tests use 95 % bands,
#: under which one of a campaign's three angles falls outside by chance in 14 % of seeds; a unit test
#: that is to fail only on a real inconsistency uses the chi-square band at 99.9 % computed from its
#: own trial count (a 1.2x optimistic covariance at 300 trials lies far outside it: 1.2 > 1.145)
TEST_FALSE_ALARM = 1e-3


def _ratio_band(n: int) -> tuple[float, float]:
    """The rms of n unit normal deviates lies in this band with probability 1 - TEST_FALSE_ALARM."""
    from scipy import stats

    return tuple(float(np.sqrt(stats.chi2.ppf(q, n) / n)) for q in (TEST_FALSE_ALARM / 2, 1 - TEST_FALSE_ALARM / 2))


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _trials(out):
    t = pq.read_table(Path(out) / "trials.parquet").to_pydict()
    return t


def _wait(pred, timeout):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if pred():
            return True
        time.sleep(0.2)
    return False


def _finished(code: int, out) -> dict:
    """A campaign that finished: exit 0 when every statistical test passed, else 4 (pipeline/cli.py), as its
    campaign.json says; returns that summary."""
    import json

    from stellarframe.pipeline.commands import EXIT_TESTS_FAILED

    summary = json.loads((out / "campaign.json").read_text())
    assert code == (0 if summary["all_tests_pass"] else EXIT_TESTS_FAILED), (code, summary["failed_tests"])
    return summary


def test_campaign_survives_a_killed_worker(tmp_path):
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    sched = subprocess.Popen([PY, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    workers = []
    try:
        for _ in range(2):
            workers.append(subprocess.Popen([PY, "-m", "distributed.cli.dask_worker", addr, "--nworkers", "1",
                                             "--nthreads", "1", "--no-dashboard"],
                                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env))
        from distributed import Client

        with Client(addr, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)  # raises TimeoutError when they do not come up
            assert len(c.scheduler_info()["workers"]) == 2
        out = tmp_path / "camp"
        run = subprocess.Popen([PY, "-m", "stellarframe.pipeline", "campaign", SCENE, "--trials", "20", "--mode", "windows",
                                "--batch-size", "2", "--out", str(out), "--scheduler", addr],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        # kill one worker as soon as the first batch is on disk
        assert _wait(lambda: any((out / "batches").glob("batch-*.parquet")) if (out / "batches").exists() else False, 120)
        workers[0].send_signal(signal.SIGKILL)
        stdout, stderr = run.communicate(timeout=240)
        assert run.returncode in (0, 4), stderr.decode()[-2000:]
        _finished(run.returncode, out)
        t = _trials(out)
        assert sorted(t["trial"]) == list(range(20))  # every trial, once
    finally:
        for p in workers + [sched]:
            p.kill()


def test_sigkill_then_resume_loses_and_duplicates_nothing(tmp_path):
    out = tmp_path / "camp"
    args = [PY, "-m", "stellarframe.pipeline", "campaign", SCENE, "--trials", "24", "--mode", "windows", "--batch-size", "2",
            "--workers", "1", "--out", str(out)]
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    assert _wait(lambda: len(list((out / "batches").glob("batch-*.parquet"))) >= 2 if (out / "batches").exists() else False, 120)
    os.killpg(p.pid, signal.SIGKILL)  # the driver and its local cluster, with no chance to clean up
    p.wait()
    before = {f.name for f in (out / "batches").glob("batch-*.parquet")}
    assert 2 <= len(before) < 12
    # a batch is written to a dot-named temporary and renamed: whatever the kill interrupted, every file
    # that carries a batch's name is a whole, readable Parquet table
    import pyarrow.parquet as pq

    for f in (out / "batches").glob("batch-*.parquet"):
        assert pq.read_table(f).num_rows > 0, f.name
    r = subprocess.run(args, capture_output=True, text=True, timeout=240)
    assert r.returncode in (0, 4), r.stderr[-2000:]
    _finished(r.returncode, out)
    t = _trials(out)
    assert sorted(t["trial"]) == list(range(24))


def test_same_command_twice_gives_identical_rows_apart_from_timings(tmp_path):
    outs = []
    for k in range(2):
        out = tmp_path / f"c{k}"
        _finished(main(["campaign", SCENE, "--trials", "6", "--mode", "windows", "--workers", "1", "--out", str(out),
                        "--sweep", "sky.magnitude_limit=6.5,7.0"]), out)
        outs.append(_trials(out))
    a, b = outs
    assert set(a) == set(b)
    for col in a:
        if not col.startswith(("time_", "resource_")):  # what the machine spent, not what was computed
            assert a[col] == b[col], col
    assert len(a["trial"]) == 12 and "sky_magnitude_limit" in a


def test_predicted_and_actual_precision_agree_in_a_short_campaign(tmp_path):

    out = tmp_path / "c"
    s = _finished(main(["campaign", SCENE, "--trials", "300", "--mode", "windows", "--workers", "1",
                        "--batch-size", "100", "--out", str(out)]), out)
    n = s["points"][0]["trials"]
    assert n == 300
    lo, hi = _ratio_band(n)
    for a, v in s["points"][0]["angles"].items():
        assert lo <= v["empirical_over_predicted"] <= hi, (a, v, (lo, hi))
        # the bias test is reported with its standard error (pass or fail is the campaign's finding)
        assert abs(v["bias_z"] - v["mean_error_arcsec"] / v["mean_error_standard_error_arcsec"]) < 1e-9
    p = s["points"][0]
    c = p["centroids"]
    clo, chi = _ratio_band(c["n"])
    assert c["n"] >= 300 * 2 and clo <= c["u"]["normalised_std"] <= chi and clo <= c["v"]["normalised_std"] <= chi, \
        (c, (clo, chi))
    # every test is recorded, and the failed list is exactly the tests that did not pass
    assert {t for t, r in p["tests"].items() if not r["passed"]} == {f.split(" outside ")[0].rsplit(" ", 1)[0]
                                                                      for f in p["failed_tests"]}
    assert s["all_tests_pass"] == (not s["failed_tests"])
    assert (out / "report.html").is_file() and (out / "precision.png").is_file()
    assert (out / "convergence.png").is_file() and "convergence.png" in (out / "report.html").read_text()


def test_running_ratio_is_the_ratio_of_the_first_k_trials_with_the_chi2_band():
    """The convergence plot's curve: at k = n it is the campaign's own ratio; the band is the chi-square
    quantiles' for k (closed form at k = 2: chi2_2 quantiles are -2 ln(1 - q))."""
    from stellarframe.pipeline.report import running_ratio

    rng = np.random.default_rng(7)
    s = rng.uniform(0.5, 2.0, 400)
    e = rng.standard_normal(400) * s * 1.3
    ratio, lo, hi = running_ratio(e, s)
    assert ratio[-1] == pytest.approx(np.sqrt(np.mean((e / s) ** 2)), rel=1e-12)
    assert ratio[0] == pytest.approx(abs(e[0] / s[0]))
    assert lo[1] == pytest.approx(np.sqrt(-2 * np.log(1 - 0.025) / 2))
    assert hi[1] == pytest.approx(np.sqrt(-2 * np.log(0.025) / 2))
    # a 1.3x optimistic covariance settles above its band, as the plot is meant to show
    assert ratio[-1] > hi[-1]


@pytest.mark.parametrize("extra,words", [
    (["--trials", "0"], "--trials"),
    (["--trials", "3", "--sweep", "sky.magnitude_limt=6,7"], "did you mean"),
    (["--trials", "3", "--sweep", "sky.magnitude_limit"], "--sweep"),
    (["--trials", "3", "--sweep", "attitude.dec_deg=10,95"], "[attitude] dec_deg"),
    (["--trials", "3", "--scheduler", "nonsense"], "--scheduler"),
    (["--trials", "3", "--scheduler", "tcp://127.0.0.1:1"], "cannot reach"),
    (["--trials", "3", "--batch-size", "0"], "--batch-size"),
    (["--trials", "3", "--set", "attitude.pointing_sigma_deg=[0.05, 0.05, 0.2]"], "[attitude] pointing_sigma_deg"),
])
def test_bad_campaign_input(tmp_path, capsys, extra, words):
    out = tmp_path / "c"
    code = main(["campaign", SCENE, "--out", str(out), "--mode", "windows", *extra])
    err = capsys.readouterr().err
    assert code == 2 and words in err, err
    assert not out.exists()  # nothing half-written


def test_a_trial_the_chain_cannot_solve_is_a_failed_test_not_an_abort(tmp_path):
    """Magnitude limit 0.5: too few stars for any trial; the campaign finishes, records each trial as failed
    with its reason, and fails its "trials the chain could not solve" test."""

    out = tmp_path / "c"
    code = main(["campaign", SCENE, "--trials", "3", "--mode", "windows", "--workers", "1", "--out", str(out),
                 "--set", "sky.magnitude_limit=0.5"])
    # the campaign ran: its failed tests are results (campaign.json, the report, the CLI) and its exit code, 4
    summary = _finished(code, out)
    assert code == 4
    (pt,) = summary["points"]
    assert pt["trials_failed"] == 3 and pt["failures"]
    assert any("could not solve" in t for t in summary["failed_tests"])
    assert all(_trials(out)["failed"])


def test_a_magnitude_sweep_with_a_point_that_cannot_solve_finishes_its_report(tmp_path):
    """A magnitude sweep one of whose points sees no star: that point's trials fail (a result), the other's
    solve, and the report with its Qian Fig. 3 is written from the points that solved (it raised on the NaN)."""
    import json

    out = tmp_path / "c"
    code = main(["campaign", SCENE, "--trials", "2", "--mode", "windows", "--workers", "1", "--out", str(out),
                 "--sweep", "sky.magnitude_limit=-1.5,7"])
    summary = _finished(code, out)
    assert code == 4  # the point that cannot solve fails its test
    failed = {json.dumps(p["parameters"]): p["trials_failed"] for p in summary["points"]}
    assert sorted(failed.values()) == [0, 2]
    assert (out / "report.html").is_file()


def test_pooled_running_ratio_ends_at_the_mission_campaigns_pooled_test(tmp_path):
    """The mission report's convergence curve over correlated landmarks: at k = n it is the pooled sigma
    ratio and band of the campaign's test (pipeline/mission_campaign.py), and the plot is written."""
    from stellarframe.pipeline.mission_campaign import _pooled
    from stellarframe.pipeline.mission_report import _convergence_plot
    from stellarframe.pipeline.report import pooled_running_ratio

    rng = np.random.default_rng(8)
    common = rng.standard_normal((60, 1))  # the orbit's error, shared by the landmarks of a trial
    z = 0.8 * common + 0.6 * rng.standard_normal((60, 5))
    k, ratio, lo, hi = pooled_running_ratio(np.mean(z**2, axis=1))
    rec = _pooled(z, "lm")["sigma_ratio"]
    assert k[-1] == 60 and ratio[-1] == pytest.approx(rec["value"], rel=1e-12)
    assert [lo[-1], hi[-1]] == pytest.approx(rec["band"], rel=1e-9)
    rows = [{"trial": t, **{f"lm{i}_{c}_error_m": float(z[t, i]) * 3.0 for i in range(5) for c in ("along", "cross", "up")},
             **{f"lm{i}_{c}_sigma_m": 3.0 for i in range(5) for c in ("along", "cross", "up")}} for t in range(60)]
    assert _convergence_plot(tmp_path / "convergence.png", rows) and (tmp_path / "convergence.png").is_file()
    assert not _convergence_plot(tmp_path / "none.png", rows[:2])


def test_a_campaign_worker_does_not_import_scipy_stats():
    """A worker's trials (whole frames and windows) run without ``scipy.stats``: importing it costs every worker
    process ~21 MB of the 500 MB budget (docs/architecture.md "Imports"), and the chain needs only the special
    functions its distributions call."""
    code = ("import sys\n"
            "from stellarframe.scenes.loader import load_scene\n"
            "from stellarframe.pipeline import campaign as C\n"
            f"base = load_scene({SCENE!r})\n"
            "for mode in ('frames', 'windows'):\n"
            "    rows = C.run_batch(base, [({}, 0, C.trial_seed(base.scene.seed, 0))], mode)\n"
            "    assert 'failed' not in rows[0] or not rows[0]['failed'], rows[0].get('failed')\n"
            "print('scipy.stats' in sys.modules)\n")
    r = subprocess.run([PY, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False"
