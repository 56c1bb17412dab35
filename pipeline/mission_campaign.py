"""``stellarframe mission --trials N``: a Monte Carlo campaign of missions flown from pixels (pipeline/mission.py).

Trial t flies the mission with the seed ``SeedSequence([seed, t])`` (pipeline/campaign.py ``trial_seed``): new
ground, landmarks, film, reseau errors, grain, stellar noise, calibration, mounts and ephemeris. Trials run in
batches on Dask (a local cluster of processes or any scheduler); each finished batch is written atomically to
``DIR/batches/batch-NNNNN.parquet`` and a rerun of the same command skips the batches on disk. The summary
(``campaign.json``) tests, per landmark coordinate (along track, across, up) and per orientation angle, the
sigma ratio (rms of error / predicted sigma) and the bias (mean error over its standard error), each against
the band its trial count allows (adjust/consistency.py), and the chi-square rejection rate of the adjustment.

Pooled figures: the landmarks of one trial share the attitude and orbit errors, so they are not independent
samples. The pooled sigma ratio is sqrt(mean z^2) over trials and landmarks; its band comes from the
trial-to-trial spread of each trial's mean z^2 (the trials are independent), rescaled to the null hypothesis's
(:func:`_pooled`); the pooled bias is the t-test of each trial's mean z.

The single-model groups' errors add up to the whole (pipeline/single_model.py), and the groups are independent
(each is drawn from streams of its own: scenes/streams.py), so the whole's variance is the sum of the shares' and
every cross term ``2 e_g e_h`` between two groups is zero in expectation. :func:`_cross_terms` tests that, per
pair, coordinate and angle: each trial's mean of ``2 e_g e_h / s^2`` over the items (``s`` the whole's sigma, so
the term is a part of the pooled ratio's square) against zero with its standard error over the trials. A failure
says two groups share an error source the model books as independent; a pooled ratio whose excess sits in those
terms while every share and every cross term passes is consistent with chance among independent errors (more
trials decide: the strip's kappa looked so over 28 trials and failed again over 56, docs/mission.md).
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np
from scipy import stats

from stellarframe.adjust.consistency import TestResult, bias_test, rate_test, sigma_ratio_test
from stellarframe.scenes.errors import StellarframeInputError
from stellarframe.scenes.loader import scene_hash
from stellarframe.scenes.model import Scene

from .campaign import trial_seed
from .mission import fly, systematic_sigma_um, with_seed
from .outputs import write_json, write_parquet
from .scheduling import progress_bar, run_on_dask
from .drawn_parts import DRAWN_PARTS
from .single_model import SINGLE_MODEL_SOURCES

__all__ = ["run_mission_campaign", "summarise_rows", "trial_row", "COORDS", "ANGLES", "FT_PER_M"]

COORDS = ("along", "cross", "up")
#: the in-flight calibration's parameters in pipeline/mission.py ``in_flight_calibration``'s order (units: um
#: for the principal distance and point, y0 up; 1 for the radial distortion coefficients)
CALIBRATION_PARAMETERS = ("f_um", "x0_um", "y0_um", "k1", "k2")
#: the two-sided normal tail beyond 3 sigma: the rate of in-flight calibration errors beyond 3 of their sigmas
TAIL_3_SIGMA = float(2 * stats.norm.sf(3.0))
ANGLES = ("omega", "phi", "kappa")
FT_PER_M = 1.0 / 0.3048
#: the batches' columns' version: another version's folder is refused, not mixed (2: the single-model shares and
#: the distance along the track; 3: the groups' shares of the orientation; 4: the error sources' own draws; 5: the
#: data snooping's columns; 6: the photogrammetric share's drawn parts)
_VERSION = 6


def trial_row(run, trial: int, seed: int) -> dict:
    """One trial's row: per landmark and coordinate the error and predicted sigma (m), per frame and angle
    the same (arcsec), the camera constants' errors, the adjustment's test and timings."""
    c, rec = run.landmarks, run.record
    row: dict = {"trial": trial, "seed": seed, "ok": True, "reason": "", "chi2_pvalue": float(rec["chi2_pvalue"]),
                 "sigma0_sq": float(rec["sigma0_sq"]), "time_s": float(rec["timings"]["total_s"])}
    # the points located (not ground control), numbered in order
    groups = [g for g in SINGLE_MODEL_SOURCES if f"{g}_error_along_m" in c]
    for n, i in enumerate(np.nonzero(np.asarray(c["kind"]) == "landmark")[0]):
        row[f"lm{n}_along_track_km"] = float(c["along_track_km"][i])
        for k in COORDS:
            row[f"lm{n}_{k}_error_m"] = float(c[f"error_{k}_m"][i])
            row[f"lm{n}_{k}_sigma_m"] = float(c[f"sigma_{k}_m"][i])
            for g in groups:  # the single-model shares (pipeline/single_model.py)
                row[f"sm_{g}_lm{n}_{k}_error_m"] = float(c[f"{g}_error_{k}_m"][i])
                row[f"sm_{g}_lm{n}_{k}_sigma_m"] = float(c[f"{g}_sigma_{k}_m"][i])
            for part in DRAWN_PARTS:  # the photogrammetric share's drawn parts (pipeline/drawn_parts.py)
                if f"drawn_{part}_error_{k}_m" in c:
                    row[f"dp_{part}_lm{n}_{k}_error_m"] = float(c[f"drawn_{part}_error_{k}_m"][i])
                    row[f"dp_{part}_lm{n}_{k}_sigma_m"] = float(c[f"drawn_{part}_sigma_{k}_m"][i])
    for o in rec["orientation"]:
        for a in ANGLES:
            row[f"f{o['frame']}_{a}_error_arcsec"] = float(o["error_arcsec"][a])
            row[f"f{o['frame']}_{a}_sigma_arcsec"] = float(o["sigma_arcsec"][a])
            for g, v in o["single_model"].items():  # the groups' shares of the orientation
                row[f"sm_{g}_f{o['frame']}_{a}_error_arcsec"] = float(v["error"][a])
                row[f"sm_{g}_f{o['frame']}_{a}_sigma_arcsec"] = float(v["sigma"][a])
            for part, v in o.get("drawn_parts", {}).items():
                row[f"dp_{part}_f{o['frame']}_{a}_error_arcsec"] = float(v["error"][a])
                row[f"dp_{part}_f{o['frame']}_{a}_sigma_arcsec"] = float(v["sigma"][a])
    for name, e, s in zip(rec["camera"]["parameters"], rec["camera"]["error_um"], rec["camera"]["sigma_um"]):
        row[f"camera_{name}_error_um"] = float(e)
        row[f"camera_{name}_sigma_um"] = float(s)
    pts = [p for p in rec["points"] if "x_mm" in p]
    row["points_measured"] = len(pts)
    row["snooping_rejected"] = len(rec["data_snooping"]["rejected"])
    row["snooping_max_abs_w"] = float(rec["data_snooping"]["max_abs_w"])
    row["snooping_mean_w2"] = float(rec["data_snooping"]["mean_w2_before"])
    row["target_error_rms_px"] = float(np.sqrt(np.mean([p["error_u_px"] ** 2 + p["error_v_px"] ** 2 for p in pts]) / 2))
    cal = rec["team"].get("in_flight_calibration")
    if cal is not None:  # the in-flight calibration (GOPSS 3.2.3) against the true interior orientation
        for name, e, s in zip(CALIBRATION_PARAMETERS, cal["truth"]["error"], cal["sigma"]):
            row[f"in_flight_{name}_error"] = float(e)
            row[f"in_flight_{name}_sigma"] = float(s)
        row["in_flight_stars"] = int(cal["n_stars"])
        row["in_flight_chi2_pvalue"] = float(cal["chi2_pvalue"])
    for name, z in rec["draws"].items():  # the error sources' own draws, whitened (scoring: mission.normalised_draws)
        for i, v in enumerate(z):
            row[f"draw_{name}_{i}"] = float(v)
    cr = [x for x in rec["crosses"] if x["ok"]]
    row["cross_z_rms"] = float(np.sqrt(np.mean([(e / s) ** 2 for x in cr for e, s in zip(x["error_px"], x["sigma_px"])])))
    return row


def _run_batch(base: Scene, specs: list, sigma_sys_um: float, template: dict) -> list[dict]:
    """A batch of trials on a worker; a trial that fails is a row that says why (the campaign reports it).
    ``template``: the row of a trial flown already (the campaign's first, flown before the cluster starts): that
    trial is not flown again (same scene and seed, same row)."""
    from stellarframe.scenes.catalog import load_hipparcos

    catalog = load_hipparcos()
    rows = []
    for trial, seed in specs:
        if trial == template["trial"] and seed == template["seed"]:
            rows.append(dict(template))
            continue
        try:
            run = fly(with_seed(base, seed), catalog=catalog, sigma_systematic_um=sigma_sys_um)
            rows.append(trial_row(run, trial, seed))
        except StellarframeInputError as exc:
            row = {k: (math.nan if isinstance(v, float) else v) for k, v in template.items()}
            row.update({"trial": trial, "seed": seed, "ok": False, "reason": str(exc)[:500]})
            rows.append(row)
    return rows


def _pooled(z: np.ndarray, name: str) -> dict:
    """Pooled sigma ratio and bias of normalised errors z (trials, items) (module docstring).

    The band is the null hypothesis's (ratio 1): the spread of the trials' mean z^2 scales with the ratio's
    fourth power, so the observed spread is divided by the observed mean z^2 before it sets the band. Without
    that, a ratio below 1 shrinks its own band (a common draw per trial, 16 trials at 0.70 against a band of
    0.85-1.13, where the chi-square band of 16 draws is 0.66-1.34) and one above 1 widens it. The band is then
    the same for z and for any multiple of z (tests/pipeline/test_mission.py)."""
    n = z.shape[0]
    q = np.mean(z**2, axis=1)
    r2 = float(np.mean(q))
    se = float(np.std(q, ddof=1) / math.sqrt(n)) / r2 if n > 1 and r2 > 0 else math.nan
    t = stats.t.ppf(0.975, max(n - 1, 1))
    lo, hi = math.sqrt(max(1 - t * se, 0.0)), math.sqrt(1 + t * se)
    ratio = TestResult(f"{name} pooled sigma ratio", math.sqrt(r2), (lo, hi), n, bool(lo <= math.sqrt(r2) <= hi))
    bias, _, _ = bias_test(np.mean(z, axis=1), name=f"{name} pooled bias z")
    return {"sigma_ratio": ratio.record(), "bias_z": bias.record(), "items": int(z.shape[1])}


def _share(ok: list[dict], prefixes: list[str], unit: str, name: str, failures: list[str]) -> tuple[dict, float, float]:
    """One group's share over the trials: columns ``PREFIX_error_UNIT`` / ``PREFIX_sigma_UNIT`` per item, the
    pooled test (:func:`_pooled`, its failures appended to ``failures``), the empirical rms and predicted sigma."""
    e = np.array([[r[f"{p}_error_{unit}"] for p in prefixes] for r in ok])
    s = np.array([[r[f"{p}_sigma_{unit}"] for p in prefixes] for r in ok])
    pooled = _pooled(e / s, name)
    failures += [f"{name} {what} {v['value']:.4g} outside {v['band']}"
                 for what, v in (("pooled sigma ratio", pooled["sigma_ratio"]), ("pooled bias z", pooled["bias_z"]))
                 if not v["passed"]]
    return pooled, float(np.sqrt(np.mean(e**2))), float(np.sqrt(np.mean(s**2)))


def _cross_terms(ok: list[dict], groups: list[str], items: list[str], unit: str, name: str,
                 failures: list[str]) -> dict:
    """Per pair of ``groups``: the cross term of their errors in the whole's pooled ratio (module docstring),
    ``items`` the column stems (``lm0_along``, ``f0_kappa``, ...): each trial's mean over the items of
    ``2 e_g e_h / s^2`` (``sm_G_ITEM_error_UNIT``, the whole's ``ITEM_sigma_UNIT``), tested against zero (bias
    test over the trials); failures appended to ``failures``."""
    s = np.array([[r[f"{i}_sigma_{unit}"] for i in items] for r in ok])
    e = {g: np.array([[r[f"sm_{g}_{i}_error_{unit}"] for i in items] for r in ok]) / s for g in groups}
    out = {}
    for a, g in enumerate(groups):
        for h in groups[a + 1:]:
            test, mean, se = bias_test(np.mean(2 * e[g] * e[h], axis=1), name=f"{name} {g} x {h} cross term z")
            out[f"{g} x {h}"] = {"mean": mean, "standard_error": se, "z": test.record()}
            if not test.passed:
                failures.append(test.describe())
    return out


def _draws_summary(ok: list[dict]) -> dict:
    """The error sources' own draws (pipeline/mission.py ``normalised_draws``: each component N(0, 1) when the
    simulation draws what it states): per source, each component's sigma ratio over the trials and all of them
    pooled, against their chi-square bands (the components are independent). Context for the groups' shares, not
    a test of the adjustment, so none is listed among the failures: a share whose ratio fails with its draws'
    (the strip's relative omega at 1.19 over 56 trials, its mounts' x components at 1.12 and 1.13, docs/mission.md)
    was dealt unusual draws; one that fails while its draws pass points at the propagation."""
    cols = sorted((k for k in ok[0] if k.startswith("draw_")), key=lambda k: (k.rsplit("_", 1)[0], int(k.rsplit("_", 1)[1])))
    out = {}
    for name in dict.fromkeys(k.rsplit("_", 1)[0][len("draw_"):] for k in cols):
        own = [k for k in cols if k.rsplit("_", 1)[0] == f"draw_{name}"]
        if not own or not all(k in r for r in ok for k in own):
            continue
        z = np.array([[r[k] for k in own] for r in ok])
        out[name] = {"per_component": [sigma_ratio_test(z[:, i], name=f"{name} draw {i}").record() for i in range(z.shape[1])],
                     "all": sigma_ratio_test(z.ravel(), name=f"{name} draws").record()}
    return out


def _in_flight_summary(ok: list[dict]) -> dict | None:
    """Per in-flight calibration parameter: the sigma ratio, the bias z of the normalised errors (the sigmas
    vary little between trials, so the normalised mean is the test) and the rate of errors beyond 3 sigma
    against the normal tail; ``failed`` lists the failed tests. None when the trials were flown pre-flight."""
    if "in_flight_f_um_error" not in ok[0]:
        return None
    out: dict = {"failed": [], "stars_median": float(np.median([r["in_flight_stars"] for r in ok]))}
    for name in CALIBRATION_PARAMETERS:
        e = np.array([r[f"in_flight_{name}_error"] for r in ok])
        s = np.array([r[f"in_flight_{name}_sigma"] for r in ok])
        z = e / s
        rt = sigma_ratio_test(z, name=f"in-flight {name} sigma ratio")
        bt, mean, se = bias_test(z, name=f"in-flight {name} bias z")
        tail = rate_test(int(np.sum(np.abs(z) > 3.0)), len(z), TAIL_3_SIGMA, name=f"in-flight {name} beyond 3 sigma")
        out[name] = {"sigma_ratio": rt.record(), "bias_z": bt.record(), "beyond_3_sigma": tail.record(),
                     "max_abs_z": float(np.max(np.abs(z))), "empirical_sigma": float(np.std(e, ddof=1)),
                     "predicted_sigma": float(np.sqrt(np.mean(s**2)))}
        out["failed"] += [t.describe() for t in (rt, bt, tail) if not t.passed]
    return out


def _snooping_summary(ok: list[dict]) -> dict | None:
    """The data snooping over the trials (adjust/data_snooping.py): how many trials rejected an observation, and
    the test of the photo w's mean square before snooping against 1 (each trial's mean over its coordinates, the
    trials independent: Student's t within +-3), or None for rows without it."""
    if "snooping_mean_w2" not in ok[0]:
        return None
    m = np.array([r["snooping_mean_w2"] for r in ok])
    bt, mean, se = bias_test(m - 1.0, name="photo w mean square - 1, z")
    return {"trials_with_rejections": int(sum(r["snooping_rejected"] > 0 for r in ok)),
            "observations_rejected": int(sum(r["snooping_rejected"] for r in ok)),
            "max_abs_w_median": float(np.median([r["snooping_max_abs_w"] for r in ok])),
            "mean_w2": float(np.mean(m)), "mean_w2_standard_error": se, "mean_w2_test": bt.record(),
            "failed": [] if bt.passed else [bt.describe()]}


def _drawn_parts_summary(ok: list[dict], prefixes: list[str], unit: str, name: str, failures: list[str]) -> dict | None:
    """The photogrammetric share without its drawn parts (pipeline/drawn_parts.py: the reseau's calibration and
    the camera constants' prior, each one draw a trial as booked), per item column stem of ``prefixes``
    (``lm0_along``, ``f0_phi``, ...):

    - ``rest``: ``e - d`` over ``sqrt(s^2 - s_d^2)`` (``e``, ``s`` the share's error and sigma; ``d`` the drawn
      parts' sum, ``s_d^2`` their booked variances' sum: the two are independent sources), pooled
      (:func:`_pooled`). This is the test of what the pixels measured (the crosses, the targets, the film
      correction's remainder). Where the drawn parts are most of the share's variance (the strip's orientation:
      ~85 %) they set most of its trial-to-trial noise; without them an excess of the rest is seen with a fraction
      ``~ s_rest^2 / s^2`` of the share's standard error (in units of the share's variance).
    - ``cross_term``: each trial's mean of ``2 d (e - d) / s^2``, zero in expectation (the rest is independent of
      the glass's calibration and of the camera's prior), tested like :func:`_cross_terms`.
    - per part: its own pooled ratio and bias, context (the simulation's draws), not a failure.

    Failures of the first two are appended to ``failures``; None for rows without the parts."""
    parts = [p for p in DRAWN_PARTS if f"dp_{p}_{prefixes[0]}_error_{unit}" in ok[0]]
    if not parts:
        return None

    def col(fmt: str) -> np.ndarray:
        return np.array([[r[fmt.format(p)] for p in prefixes] for r in ok])

    e, s = col("sm_photogrammetric_{}_error_" + unit), col("sm_photogrammetric_{}_sigma_" + unit)
    own = {p: (col(f"dp_{p}_{{}}_error_{unit}"), col(f"dp_{p}_{{}}_sigma_{unit}")) for p in parts}
    d = sum(v[0] for v in own.values())
    s_rest = np.sqrt(np.maximum(s**2 - sum(v[1] ** 2 for v in own.values()), 0.0))
    stem = f"{name} photogrammetric share without its drawn parts"
    rest = _pooled((e - d) / s_rest, stem)
    cross, mean, se = bias_test(np.mean(2 * d * (e - d) / s**2, axis=1), name=f"{name} drawn parts x the rest cross term z")
    failures += [f"{stem} {what} {v['value']:.4g} outside {v['band']}"
                 for what, v in (("pooled sigma ratio", rest["sigma_ratio"]), ("pooled bias z", rest["bias_z"]))
                 if not v["passed"]]
    if not cross.passed:
        failures.append(cross.describe())
    return {"rest": rest, "rest_part_of_variance": float(np.mean(s_rest**2) / np.mean(s**2)),
            "cross_term": {"mean": mean, "standard_error": se, "z": cross.record()},
            "parts": {p: {**_pooled(er / sr, f"{name} {p} part"), "part_of_variance": float(np.mean(sr**2) / np.mean(s**2))}
                      for p, (er, sr) in own.items()}}


def summarise_rows(rows: list[dict]) -> dict:
    """The campaign's tests from its rows (the module docstring); every failed test is listed."""
    ok = [r for r in rows if r["ok"]]
    n = len(ok)
    out: dict = {"trials": len(rows), "trials_ok": n, "failed_trials": [{"trial": r["trial"], "reason": r["reason"]}
                                                                        for r in rows if not r["ok"]]}
    if n < 2:
        out["failures"] = ["fewer than 2 successful trials"]
        return out
    failures: list[str] = []
    n_lm = len({k.split("_")[0] for k in ok[0] if k.startswith("lm")})
    n_f = len({k.split("_")[0] for k in ok[0] if k.startswith("f") and k.endswith("_error_arcsec")})
    lm: dict = {}
    for k in COORDS:
        e = np.array([[r[f"lm{i}_{k}_error_m"] for i in range(n_lm)] for r in ok])
        s = np.array([[r[f"lm{i}_{k}_sigma_m"] for i in range(n_lm)] for r in ok])
        z = e / s
        per = []
        for i in range(n_lm):
            rt = sigma_ratio_test(z[:, i], name=f"lm{i} {k} sigma ratio")
            bt, mean, se = bias_test(e[:, i], name=f"lm{i} {k} bias z")
            per.append({"sigma_ratio": rt.record(), "bias_z": bt.record(), "mean_error_m": mean, "standard_error_m": se,
                        "empirical_sigma_m": float(np.std(e[:, i], ddof=1)),
                        "predicted_sigma_m": float(np.sqrt(np.mean(s[:, i] ** 2)))})
            failures += [t.describe() for t in (rt, bt) if not t.passed]
        pooled = _pooled(z, f"landmark {k}")
        failures += [f"{pooled_name} {v['value']:.4g} outside {v['band']}" for pooled_name, v in
                     ((f"landmark {k} pooled sigma ratio", pooled["sigma_ratio"]),
                      (f"landmark {k} pooled bias z", pooled["bias_z"])) if not v["passed"]]
        emp = float(np.sqrt(np.mean(np.var(e, axis=0, ddof=1))))
        pred = float(np.sqrt(np.mean(s**2)))
        lm[k] = {"per_landmark": per, "pooled": pooled, "empirical_sigma_m": emp, "predicted_sigma_m": pred,
                 "empirical_sigma_ft": emp * FT_PER_M, "predicted_sigma_ft": pred * FT_PER_M}
    single: dict = {}
    for g in SINGLE_MODEL_SOURCES:
        if f"sm_{g}_lm0_along_error_m" not in ok[0]:
            continue
        single[g] = {}
        for k in COORDS:
            pooled, emp, pred = _share(ok, [f"sm_{g}_lm{i}_{k}" for i in range(n_lm)], "m", f"{g} share, landmark {k}",
                                       failures)
            single[g][k] = {"pooled": pooled, "empirical_rms_m": emp, "predicted_sigma_m": pred,
                            "empirical_rms_ft": emp * FT_PER_M, "predicted_sigma_ft": pred * FT_PER_M}
        if f"sm_{g}_f0_omega_error_arcsec" not in ok[0]:
            continue
        for a in ANGLES:  # the group's share of every frame's orientation
            pooled, emp, pred = _share(ok, [f"sm_{g}_f{j}_{a}" for j in range(n_f)], "arcsec",
                                       f"{g} share, orientation {a}", failures)
            single[g][a] = {"pooled": pooled, "empirical_rms_arcsec": emp, "predicted_sigma_arcsec": pred}
    cross: dict = {}
    groups = list(single)
    if len(groups) > 1:
        for k in COORDS:
            cross[k] = _cross_terms(ok, groups, [f"lm{i}_{k}" for i in range(n_lm)], "m", f"landmark {k}", failures)
        if all(a in single[g] for g in groups for a in ANGLES):
            for a in ANGLES:
                cross[a] = _cross_terms(ok, groups, [f"f{j}_{a}" for j in range(n_f)], "arcsec", f"orientation {a}",
                                        failures)
    drawn: dict = {}
    if "photogrammetric" in single:
        items = [(k, [f"lm{i}_{k}" for i in range(n_lm)], "m", f"landmark {k}") for k in COORDS]
        items += [(a, [f"f{j}_{a}" for j in range(n_f)], "arcsec", f"orientation {a}") for a in ANGLES
                  if a in single["photogrammetric"]]
        for key, prefixes, unit, name in items:
            part = _drawn_parts_summary(ok, prefixes, unit, name, failures)
            if part is not None:
                drawn[key] = part
    ori: dict = {}
    for a in ANGLES:
        e = np.array([[r[f"f{j}_{a}_error_arcsec"] for j in range(n_f)] for r in ok])
        s = np.array([[r[f"f{j}_{a}_sigma_arcsec"] for j in range(n_f)] for r in ok])
        per = []
        for j in range(n_f):
            rt = sigma_ratio_test(e[:, j] / s[:, j], name=f"frame {j} {a} sigma ratio")
            bt, mean, se = bias_test(e[:, j], name=f"frame {j} {a} bias z")
            per.append({"sigma_ratio": rt.record(), "bias_z": bt.record(), "mean_error_arcsec": mean,
                        "standard_error_arcsec": se, "empirical_sigma_arcsec": float(np.std(e[:, j], ddof=1)),
                        "predicted_sigma_arcsec": float(np.sqrt(np.mean(s[:, j] ** 2)))})
            failures += [t.describe() for t in (rt, bt) if not t.passed]
        ori[a] = {"per_frame": per, "pooled": _pooled(e / s, f"orientation {a}")}
    in_flight = _in_flight_summary(ok)
    if in_flight is not None:
        failures += in_flight.pop("failed")
    chi = rate_test(int(sum(r["chi2_pvalue"] < 0.05 for r in ok)), n, 0.05, name="chi-square rejection rate")
    if not chi.passed:
        failures.append(chi.describe())
    snooping = _snooping_summary(ok)
    if snooping is not None:
        failures += snooping.pop("failed")
    out.update({"landmarks": lm, "single_model": single, "single_model_cross_terms": cross,
                "drawn_parts": drawn or None,
                "draws": _draws_summary(ok),
                "orientation": ori, "chi2_rejection": chi.record(), "in_flight_calibration": in_flight,
                "data_snooping": snooping,
                "cross_z_rms_median": float(np.median([r["cross_z_rms"] for r in ok])),
                "target_error_rms_px_median": float(np.median([r["target_error_rms_px"] for r in ok])),
                "time_per_trial_s_median": float(np.median([r["time_s"] for r in ok])),
                "failures": failures})
    return out


def run_mission_campaign(base: Scene, out: Path, trials: int, *, scheduler: str | None = None,
                         workers: int | None = None, batch_size: int = 4) -> dict:
    """Run (or resume) ``trials`` missions into ``out/batches``; returns the rows and the summary record."""
    if trials < 2:
        raise StellarframeInputError(f"--trials must be >= 2 for a Monte Carlo campaign, got {trials}")
    out = Path(out)
    sigma_sys_um, budget = systematic_sigma_um(base)
    specs = [(t, trial_seed(base.scene.seed, t)) for t in range(trials)]
    batches = [specs[i:i + batch_size] for i in range(0, len(specs), batch_size)]
    manifest = {"version": _VERSION, "scene_hash": scene_hash(base), "trials": trials, "batch_size": batch_size}
    bdir = out / "batches"
    mpath = out / "mission-manifest.json"
    if mpath.is_file() and json.loads(mpath.read_text()) != manifest:
        raise StellarframeInputError(f"{out}: holds a different mission campaign (scene, trials, batch size or the "
                                     "batches' version differ); choose another --out")
    todo = [i for i in range(len(batches)) if not (bdir / f"batch-{i:05d}.parquet").is_file()]
    t0 = time.perf_counter()
    if todo:
        # the first trial to do flown here first: its row is the template of a failed trial's (and that trial's
        # own row: its batch does not fly it again), and a scene that cannot fly fails before a cluster starts
        first, first_seed = batches[todo[0]][0]
        template = trial_row(fly(with_seed(base, first_seed), sigma_systematic_um=sigma_sys_um), first, first_seed)
        done = trials - sum(len(batches[i]) for i in todo)

        def prepare(client):
            bdir.mkdir(parents=True, exist_ok=True)
            if not mpath.is_file():
                write_json(mpath, manifest)
            return client.scatter(base, broadcast=True)

        def submit(client, base_f):
            tag = manifest["scene_hash"][:8]
            return {client.submit(_run_batch, base_f, batches[i], sigma_sys_um, template,
                                  key=f"stellarframe-mission-{tag}-{i}", retries=2, pure=False): i for i in todo}

        def on_result(i, rows):
            nonlocal done
            write_parquet(bdir / f"batch-{i:05d}.parquet", rows)
            done += len(rows)
            progress_bar(done, trials)

        run_on_dask(scheduler, workers or min(2, os.cpu_count() or 1), submit, on_result, prepare=prepare)
    import pyarrow.parquet as pq

    rows = []
    for i in range(len(batches)):
        rows += pq.read_table(bdir / f"batch-{i:05d}.parquet").to_pylist()
    rows.sort(key=lambda r: r["trial"])
    summary = summarise_rows(rows)
    summary.update({"sigma_systematic_um": sigma_sys_um, "systematics_budget": budget,
                    "wall_s": time.perf_counter() - t0, "batch_size": batch_size})
    return {"rows": rows, "summary": summary}
