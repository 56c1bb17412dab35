"""Monte Carlo campaigns on Dask (``stellarframe campaign``).

A campaign is N trials at each point of an optional sweep (the cartesian product of ``--sweep
key=v1,v2,...``). Trial t's seed is derived from the scene seed and t alone (``SeedSequence``), so
every sweep point sees the same noise draws (common random numbers) and the same command gives the
same rows. Trials run in batches on a Dask cluster: a ``LocalCluster`` of processes by default, or
any scheduler address. Each finished batch is written at once, atomically, to
``DIR/batches/batch-NNNNN.parquet``; a rerun of the same command skips the batches on disk, so a
campaign killed with SIGKILL loses no finished trial and duplicates none, and a worker that dies
is survived by Dask's task retries. At the end the batches are merged into ``DIR/trials.parquet``
and summarised (empirical / predicted sigma per angle with 95 % confidence bands, chi-square
rejection rate) in ``DIR/campaign.json`` and ``DIR/report.html``.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import tempfile
import time
from pathlib import Path
from types import MappingProxyType

import numpy as np

from stellarframe.adjust.consistency import TAIL_P, TAIL_Z, TestResult, bias_test, rate_test, sigma_ratio_test
from stellarframe.scenes.errors import SceneError, StellarframeInputError
from stellarframe.scenes.loader import apply_overrides, parse_override, parse_scene, scene_hash, scene_to_dict
from stellarframe.scenes.model import Scene

from .outputs import write_parquet
from .report import CAMPAIGN_ANGLES
from .scheduling import peak_rss_mb, progress_bar, run_on_dask

__all__ = ["parse_sweeps", "trial_seed", "run_campaign", "run_batch", "summarise", "psf_zero_sigma_arcsec", "ANGLES"]

ANGLES = ("ra", "dec", "swing")
#: the batches' columns' version: a folder of another version's batches is refused, not mixed (2: the workers'
#: peak memory column; 3: the ePSF zero's share of each angle's sigma)
_CAMPAIGN_VERSION = 3
#: the angles whose share of the PSF calibration's zero a row carries (``sigma_psf_zero_{angle}_arcsec``)
_ZERO_ANGLES = ("ra", "dec", "swing", "ra_cosdec")


def parse_sweeps(texts: list[str]) -> list[tuple[str, list]]:
    """``key=v1,v2,...`` strings -> [(key, [values])]; each value a TOML value."""
    out = []
    for t in texts:
        if "=" not in t:
            raise SceneError(f"sweep {t!r} is not of the form table.key=v1,v2,...", file="--sweep")
        key, vals = t.split("=", 1)
        items = [x.strip() for x in vals.split(",") if x.strip()]
        if not items:
            raise SceneError(f"sweep {t!r} lists no values", file="--sweep")
        parsed = [parse_override(f"{key}={x}", source="--sweep")[1] for x in items]
        out.append((key.strip(), parsed))
    keys = [k for k, _ in out]
    if len(set(keys)) != len(keys):
        raise SceneError("a key is swept twice", file="--sweep")
    return out


def trial_seed(scene_seed: int, trial: int) -> int:
    """The seed of trial ``trial``: a function of the scene seed and the trial index only."""
    return int(np.random.SeedSequence([int(scene_seed) % 2**63, int(trial)]).generate_state(2, np.uint64)[0] >> 1)


def _scene_for(base: Scene, point: dict, seed: int) -> Scene:
    raw = scene_to_dict(base)
    raw = apply_overrides(raw, [f"{k}={json.dumps(v) if isinstance(v, str) else _toml_value(v)}" for k, v in point.items()],
                          source="--sweep")
    origins = {(k.rsplit(".", 1)[0], k.rsplit(".", 1)[1]): "--sweep" for k in point}
    sc = parse_scene(raw, source=base.source, origins=origins)
    from .stellar import pointing_scene

    sc = dataclasses.replace(sc, scene=dataclasses.replace(sc.scene, seed=seed))
    return pointing_scene(sc) if sc.scene.kind == "stellar" else sc


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def psf_zero_sigma_arcsec(rec: dict, epsf, scene: Scene) -> dict:
    """Per angle (ra, dec, swing, ra cos dec) the attitude's sigma, arcsec, from the uncertainty of the PSF
    calibration's zero (``EffectivePsf.zero_sigma_px``, measure/epsf_exposure_groups.py): a shift (du, dv) px
    common to every star is a rotation of (dv, du) pitch / f about the camera's x and y axes (to first order
    at the field's centre), carried to the angles by their analytic Jacobian (adjust/attitude.py
    ``euler_jacobian``). Zero where the frame was not measured with a calibrated zero (no such error stated)."""
    if epsf is None or getattr(epsf, "zero_sigma_px", None) is None:
        return {a: 0.0 for a in _ZERO_ANGLES}
    from stellarframe.adjust.attitude import euler_jacobian
    from stellarframe.scenes.units import ARCSEC_PER_RAD

    rad_per_px = scene.camera.pixel_pitch_um * 1e-3 / scene.camera.focal_length_mm
    su, sv = (float(x) * rad_per_px for x in epsf.zero_sigma_px)
    J = euler_jacobian(np.asarray(rec["R_cam_from_icrs"], float))
    sig = np.sqrt(np.diag(J @ np.diag([sv * sv, su * su, 0.0]) @ J.T)) * ARCSEC_PER_RAD
    return {"ra": float(sig[0]), "dec": float(sig[1]), "swing": float(sig[2]),
            "ra_cosdec": float(sig[0] * np.cos(np.radians(rec["dec_deg"])))}


def _row(rec: dict, trial: int, seed: int, point: dict, timings: dict, zero_sigma_arcsec: dict) -> dict:
    """A solved trial's row; ``timings``: its ``time_*`` columns; ``zero_sigma_arcsec``: the PSF calibration
    zero's share per angle (:func:`psf_zero_sigma_arcsec`)."""
    tr = rec["truth"]
    row = {"trial": trial, "seed": seed}
    for k, v in point.items():
        row[k.replace(".", "_")] = v
    dec = np.radians(rec["dec_deg"])
    for a in ANGLES:
        row[f"error_{a}_arcsec"] = tr["error_arcsec"][a]
        row[f"sigma_{a}_arcsec"] = rec["sigma_arcsec"][a]
        row[f"sigma_apriori_{a}_arcsec"] = rec["sigma_apriori_arcsec"][a]
    row["error_ra_cosdec_arcsec"] = tr["error_arcsec"]["ra"] * np.cos(dec)
    row["sigma_apriori_ra_cosdec_arcsec"] = rec["sigma_apriori_arcsec"]["ra"] * np.cos(dec)
    row.update(ra_deg=rec["ra_deg"], dec_deg=rec["dec_deg"], swing_deg=rec["swing_deg"], m0_um=rec["m0_um"],
               n_stars=rec["n_stars"], redundancy=rec["redundancy"], chi2=rec["chi2"], chi2_pvalue=rec["chi2_pvalue"],
               chi2_global_pvalue=rec.get("chi2_global_pvalue", float("nan")),
               n_rejected=len(rec.get("rejected", [])))
    c = tr.get("centroids", {})
    row.update({f"centroid_{k}": c.get(k, 0) for k in ("n", "sumsq_u", "sumsq_v", "beyond_u", "beyond_v")})
    row.update(timings)
    row.update({f"sigma_psf_zero_{a}_arcsec": v for a, v in zero_sigma_arcsec.items()})
    row["failed"] = ""
    return row


#: the timing columns of a trial row, per mode (a failed trial's row carries them too, as NaN)
TIMING_KEYS = MappingProxyType({"frames": ("time_render_s", "time_measure_s", "time_adjust_s", "time_trial_s"),
                                "windows": ("time_trial_s",)})


def _failed_row(trial: int, seed: int, point: dict, mode: str, reason: str) -> dict:
    """The row of a trial the chain could not solve (too few stars identified, a degenerate adjustment):
    every figure NaN, ``failed`` the reason; the summary counts it as a failure."""
    nan = float("nan")
    row = {"trial": trial, "seed": seed}
    for k, v in point.items():
        row[k.replace(".", "_")] = v
    for a in ANGLES:
        row.update({f"error_{a}_arcsec": nan, f"sigma_{a}_arcsec": nan, f"sigma_apriori_{a}_arcsec": nan})
    row.update(error_ra_cosdec_arcsec=nan, sigma_apriori_ra_cosdec_arcsec=nan, ra_deg=nan, dec_deg=nan, swing_deg=nan,
               m0_um=nan, n_stars=0, redundancy=0, chi2=nan, chi2_pvalue=nan, chi2_global_pvalue=nan, n_rejected=0)
    row.update({f"centroid_{k}": 0 for k in ("n", "sumsq_u", "sumsq_v", "beyond_u", "beyond_v")})
    row.update({f"sigma_psf_zero_{a}_arcsec": nan for a in _ZERO_ANGLES})
    row.update({k: nan for k in TIMING_KEYS[mode]})
    row["failed"] = reason or "failed"
    return row


def _point_key(point: dict) -> str:
    return json.dumps(point, sort_keys=True, default=str)


def psf_calibrations(base: Scene, points: list[dict], mode: str) -> dict:
    """The team's PSF calibration per sweep point (pipeline/psf_calibration.py), drawn once per campaign:
    ``{point key: EffectivePsf or None}``, empty where no point fits an ePSF."""
    from .stellar import centroid_method

    out = {}
    if mode != "frames":
        return out
    for p in points:
        sc = _scene_for(base, p, base.scene.seed)
        if centroid_method(sc) == "epsf-fit" and sc.measure.psf_calibration_frames > 0:
            from stellarframe.scenes.catalog import load_hipparcos

            from .psf_calibration import calibrate_psf

            out[_point_key(p)] = calibrate_psf(sc, load_hipparcos())
    return out


def run_batch(base: Scene, specs: list, mode: str, epsfs: dict | None = None) -> list[dict]:
    """Run trials (point, trial, seed) on a worker; returns their rows. ``epsfs``: the campaign's PSF
    calibration per point (:func:`psf_calibrations`)."""
    from stellarframe.scenes.catalog import load_hipparcos

    cat = load_hipparcos()
    memo: dict = {}  # the windowed mode's per-scene geometry, shared by this batch's trials
    rows = []
    from stellarframe.adjust.attitude import AttitudeError
    from stellarframe.scenes.errors import StellarframeInputError

    for point, trial, seed in specs:
        t0 = time.perf_counter()
        sc = _scene_for(base, point, seed)
        try:
            if mode == "windows":
                from .windows import simulate_windows

                rec = simulate_windows(sc, cat, memo)
                timings = {"time_trial_s": time.perf_counter() - t0}
                zero = psf_zero_sigma_arcsec(rec, None, sc)
            else:
                from .stellar import simulate_stellar

                epsf = (epsfs or {}).get(_point_key(point))
                r = simulate_stellar(sc, cat, epsf=epsf)
                rec = r.record
                timings = {**r.timings, "time_trial_s": time.perf_counter() - t0}
                zero = psf_zero_sigma_arcsec(rec, epsf, sc)
                # the frame, its maps and detections (~200 MB at 4096^2) go now, not when the next trial's result
                # replaces them: held through the next trial they doubled a worker's peak memory
                del r
        except (StellarframeInputError, AttitudeError) as exc:
            # a frame the chain cannot solve is a result of the campaign, not the end of it
            rows.append({**_failed_row(trial, seed, point, mode, str(exc).splitlines()[0][:300]),
                         "resource_peak_rss_mb": peak_rss_mb()})
            continue
        rows.append({**_row(rec, trial, seed, point, timings, zero), "resource_peak_rss_mb": peak_rss_mb()})
    return rows


def _write_json_atomic(path: Path, obj) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(obj, fh, indent=2, sort_keys=True, default=float)
    os.replace(tmp, path)


def run_campaign(base: Scene, out: Path, trials: int, sweeps: list, *, scheduler: str | None = None,
                 batch_size: int = 20, mode: str = "frames", workers: int | None = None) -> dict:
    """Run (or resume) a campaign into ``out``; returns the summary."""
    if trials < 1:
        raise StellarframeInputError(f"--trials must be >= 1, got {trials}")
    if mode not in ("frames", "windows"):
        raise StellarframeInputError(f"--mode must be frames or windows, got {mode!r}")
    points = [dict(zip([k for k, _ in sweeps], combo)) for combo in itertools.product(*[v for _, v in sweeps])] or [{}]
    for p in points:  # validate every sweep point before any work
        sc = _scene_for(base, p, base.scene.seed)
        if mode == "windows":
            from .windows import check_windowed

            check_windowed(sc)
    specs = [(p, t, trial_seed(base.scene.seed, t)) for p in points for t in range(trials)]
    batches = [specs[i:i + batch_size] for i in range(0, len(specs), batch_size)]
    manifest = {"version": _CAMPAIGN_VERSION, "scene_hash": scene_hash(base), "trials": trials,
                "sweeps": [[k, v] for k, v in sweeps], "batch_size": batch_size, "mode": mode}
    out = Path(out)
    bdir = out / "batches"
    mpath = out / "campaign-manifest.json"
    if mpath.is_file():
        old = json.loads(mpath.read_text())
        if old != manifest:
            raise StellarframeInputError(f"{out}: holds a different campaign (scene, trials, sweeps, batch size, "
                                         "mode or the batches' version differ); choose another --out")
    todo = [i for i in range(len(batches)) if not (bdir / f"batch-{i:05d}.parquet").is_file()]
    done_trials = len(specs) - sum(len(batches[i]) for i in todo)
    t0 = time.perf_counter()
    if todo:
        def prepare(client):
            # after the connection (or the local cluster's start): a bad address leaves no folder
            bdir.mkdir(parents=True, exist_ok=True)
            if not mpath.is_file():
                _write_json_atomic(mpath, manifest)
            epsfs = psf_calibrations(base, points, mode)
            if epsfs:
                _write_json_atomic(out / "psf-calibration.json",
                                   {k: (e.record() if e is not None else None) for k, e in epsfs.items()})
            # one future for the scene, one for the whole dict of calibrations
            return client.scatter(base, broadcast=True), client.scatter([epsfs], broadcast=True)[0]

        def submit(client, prepared):
            base_f, epsfs_f = prepared
            tag = manifest["scene_hash"][:8]
            return {client.submit(run_batch, base_f, batches[i], mode, epsfs_f, key=f"stellarframe-batch-{tag}-{i}",
                                  retries=3, pure=False): i for i in todo}

        def on_result(i, rows):
            nonlocal done_trials
            write_parquet(bdir / f"batch-{i:05d}.parquet", rows)
            done_trials += len(rows)
            progress_bar(done_trials, len(specs))

        run_on_dask(scheduler, workers or min(2, os.cpu_count() or 1), submit, on_result, prepare=prepare)
    wall = time.perf_counter() - t0
    keys = [k.replace(".", "_") for k, _ in sweeps]
    return summarise(out, base, len(specs), keys, wall_s=wall, ran=sum(len(batches[i]) for i in todo))


def summarise(out: Path, base: Scene, expected: int, keys: list[str], *, wall_s: float = float("nan"),
              ran: int = 0) -> dict:
    """Merge the batches into trials.parquet and write campaign.json and report.html."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from scipy import stats

    files = sorted((out / "batches").glob("batch-*.parquet"))
    table = pa.concat_tables([pq.read_table(f) for f in files])
    rows = table.to_pylist()
    rows.sort(key=lambda r: (tuple(str(r[k]) for k in keys), r["trial"]))
    if len(rows) != expected:
        raise RuntimeError(f"{out}: {len(rows)} trials on disk, expected {expected}")
    cols = {k: [r[k] for r in rows] for k in table.column_names}
    fd, tmp = tempfile.mkstemp(dir=out, suffix=".parquet.tmp")
    os.close(fd)
    pq.write_table(pa.table(cols), tmp)
    os.replace(tmp, out / "trials.parquet")
    groups = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    cam = base.camera
    summary = {"scene": base.source, "scene_hash": scene_hash(base), "trials_total": len(rows),
               "trials_run_now": ran, "wall_s": wall_s, "points": [],
               "camera": {"focal_length_mm": cam.focal_length_mm, "dec_deg": base.attitude.dec_deg,
                          "half_field_mm": 0.5 * min(cam.width_px, cam.height_px) * cam.pixel_pitch_um * 1e-3}}
    for g, all_rs in groups.items():
        failed = [r for r in all_rs if r.get("failed")]
        rs = [r for r in all_rs if not r.get("failed")]
        n = len(rs)
        pt = {"parameters": dict(zip(keys, g)), "trials": len(all_rs), "trials_failed": len(failed),
              "failures": sorted({r["failed"] for r in failed})[:10], "angles": {}}
        # every trial should be solved: one that is not is a failed test of the chain, not a skipped trial
        tests: list[TestResult] = [TestResult("trials the chain could not solve", float(len(failed)), (0.0, 0.0),
                                              len(all_rs), not failed)]
        if n < 2:  # nothing to compare: every figure NaN, the failure test says why
            nan = float("nan")
            pt["angles"] = {a: {"empirical_over_predicted": nan, "band95": [nan, nan], "empirical_arcsec": nan,
                                "predicted_arcsec": nan, "mean_error_arcsec": nan, "mean_error_standard_error_arcsec": nan,
                                "bias_z": nan, "bias_z_max": 3.0} for a in ("ra_cosdec", "dec", "swing")}
            pt.update(chi2_reject_rate_5pct=nan, chi2_global_reject_rate_5pct=nan, chi2_reject_band=[nan, nan],
                      n_stars_median=nan, m0_um_median=nan, time_trial_s_median=nan)
            pt["tests"] = {t.name: t.record() for t in tests}
            pt["failed_tests"] = [t.describe() for t in tests if not t.passed]
            summary["points"].append(pt)
            continue
        for a, err_key, sig_key in CAMPAIGN_ANGLES:
            e = np.array([r[err_key] for r in rs])
            s = np.array([r[sig_key] for r in rs])
            # the rms of the normalised errors (they should have zero mean: the bias test says so)
            ratio = sigma_ratio_test(e / s, f"{a}: empirical / predicted sigma")
            # the PSF calibration is drawn once per campaign: its zero's error is one draw that every trial shares,
            # so the mean error's null distribution holds its stated variance too (adjust/consistency.py)
            zs = np.array([r.get(f"sigma_psf_zero_{a}_arcsec", np.nan) for r in rs], float)
            common = float(np.sqrt(np.mean(zs[np.isfinite(zs)] ** 2))) if np.isfinite(zs).any() else 0.0  # old rows: none
            name = f"{a}: bias z (mean error / standard error" + (
                ", the PSF calibration's zero included)" if common > 0 else ")")
            bias, mean, se = bias_test(e, name, common_sigma=common)
            pt["angles"][a] = {"empirical_over_predicted": ratio.value, "band95": list(ratio.band),
                               "empirical_arcsec": float(np.sqrt(np.mean(e**2))),
                               "predicted_arcsec": float(np.sqrt(np.mean(s**2))),
                               "mean_error_arcsec": mean, "mean_error_standard_error_arcsec": se,
                               "psf_zero_sigma_arcsec": common,
                               "bias_z_trials_alone": mean / se if se > 0 else float("nan"),
                               "bias_z": bias.value, "bias_z_max": bias.band[1]}
            tests += [ratio, bias]
        p = np.array([r["chi2_pvalue"] for r in rs])
        pt["chi2_reject_rate_5pct"] = float(np.mean(p < 0.05))  # after data snooping (biased low by it)
        # the test of the stated sigmas: Baarda's global test, on every star before snooping
        pg = np.array([r.get("chi2_global_pvalue", np.nan) for r in rs])
        pt["chi2_global_reject_rate_5pct"] = float(np.mean(pg < 0.05))
        chi2 = rate_test(int(np.sum(pg < 0.05)), n, 0.05, "global chi-square test rejection rate at alpha 5 %")
        pt["chi2_reject_band"] = list(chi2.band)
        tests.append(chi2)
        # the centroids of the stars given to the adjustment, pooled over the trials
        nc = int(sum(r.get("centroid_n", 0) for r in rs))
        if nc > 1:
            pt["centroids"] = {"n": nc}
            for ax in ("u", "v"):
                std = float(np.sqrt(sum(r[f"centroid_sumsq_{ax}"] for r in rs) / nc))
                lo, hi = (float(np.sqrt(stats.chi2.ppf(q, nc) / nc)) for q in (0.025, 0.975))
                t_std = TestResult(f"centroids {ax}: std of the normalised errors", std, (lo, hi), nc, lo <= std <= hi)
                t_tail = rate_test(int(sum(r[f"centroid_beyond_{ax}"] for r in rs)), nc, TAIL_P,
                                   f"centroids {ax}: fraction beyond {TAIL_Z} sigma")
                pt["centroids"][ax] = {"normalised_std": std, "band95": [lo, hi],
                                       "fraction_beyond_3p29": t_tail.value, "fraction_band": list(t_tail.band),
                                       "fraction_expected": TAIL_P}
                tests += [t_std, t_tail]
        pt["tests"] = {t.name: t.record() for t in tests}
        pt["failed_tests"] = [t.describe() for t in tests if not t.passed]
        pt["n_stars_median"] = float(np.median([r["n_stars"] for r in rs]))
        pt["m0_um_median"] = float(np.median([r["m0_um"] for r in rs]))
        times = [r["time_trial_s"] for r in rs]
        pt["time_trial_s_median"] = float(np.median(times))
        # the most a worker held (rows of a campaign resumed from an older version may lack the column)
        rss = [float(v) for v in (r.get("resource_peak_rss_mb") for r in all_rs) if v is not None and v == v]
        pt["worker_peak_rss_mb_max"] = max(rss) if rss else float("nan")
        summary["points"].append(pt)
    summary["failed_tests"] = [f"{', '.join(f'{k}={v}' for k, v in p['parameters'].items()) or 'nominal'}: {t}"
                               for p in summary["points"] for t in p["failed_tests"]]
    summary["all_tests_pass"] = not summary["failed_tests"]
    if ran and wall_s == wall_s:
        summary["trials_per_s"] = ran / wall_s
    from .outputs import write_json
    from .report import write_campaign_report

    write_json(out / "campaign.json", summary)
    write_campaign_report(out, summary)
    return summary
