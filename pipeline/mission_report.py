"""``report.html`` of ``stellarframe mission``: the flight's landmarks and orientation against their predicted
sigmas, the stellar solutions, the measured points, and with a campaign its tests and the side-by-side table
with GOPSS 3.4.2's single-model figures and the geometric simulation of ``stellarframe triangulate``."""

from __future__ import annotations

import html
import math
from types import MappingProxyType
from pathlib import Path

import numpy as np

from .mission_campaign import COORDS, FT_PER_M
from .report import pyplot

__all__ = ["write_mission_report", "GOPSS_THREE_PHOTO_FT"]

#: GOPSS 3.4.2's three-photo model, landmarks with respect to the orbit: +-42 ft in-track, +-39 ft cross-track
GOPSS_THREE_PHOTO_FT = MappingProxyType({"along": 42.0, "cross": 39.0})


def _snooping_line(ds: dict) -> str:
    """The data snooping's outcome (adjust/data_snooping.py) as one paragraph."""
    rej = "; ".join(f"{r['point_id']} in frame {r['frame']} (|w| {r['w']:.2f} in {r['axis']})" for r in ds["rejected"])
    text = (f"Data snooping (Baarda's w-test, alpha0 {ds['alpha0']:g}, critical |w| {ds['critical_w']:.2f}): "
            f"largest |w| {ds['max_abs_w']:.2f}; " + (f"rejected {rej}" if rej else "no observation rejected") + ".")
    if ds["stopped"]:
        text += f" Stopped: {ds['stopped']}."
    return f"<p>{html.escape(text)}</p>"


def _table(head: list[str], rows: list[list]) -> str:
    def cell(v):
        if isinstance(v, float):
            return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.0f}"
        return html.escape(str(v))

    h = "".join(f"<th>{html.escape(x)}</th>" for x in head)
    b = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>" for r in rows)
    return f"<table border=1 cellpadding=3><tr>{h}</tr>{b}</table>"


def _landmark_plot(path: Path, cols: dict, strip: bool) -> None:
    """Each point's error with its predicted 1 sigma: by point, or for a strip against the distance along it
    (ground control grey)."""
    plt = pyplot()
    kind = np.asarray(cols["kind"])
    if strip:
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        x = np.asarray(cols["along_track_km"], float)
        order = np.argsort(x)
        for ax, k in zip(axes, COORDS):
            e, s = np.asarray(cols[f"error_{k}_m"], float), np.asarray(cols[f"sigma_{k}_m"], float)
            lm = kind == "landmark"
            ax.errorbar(x[lm], e[lm], yerr=s[lm], fmt="o", capsize=2, label="landmark (1 sigma)")
            if (~lm).any():
                ax.plot(x[~lm], e[~lm], "s", color="0.5", label="ground control")
            ax.fill_between(x[order], -s[order], s[order], color="C0", alpha=0.15, label="predicted sigma")
            ax.axhline(0, color="k", lw=0.5)
            ax.set_ylabel(f"{k} error, m")
        axes[0].legend(fontsize=7)
        axes[-1].set_xlabel("distance along the strip, km")
    else:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        x = np.arange(len(cols["id"]))
        for k, m in zip(COORDS, ("o", "s", "^")):
            ax.errorbar(x + 0.1 * COORDS.index(k), cols[f"error_{k}_m"], yerr=cols[f"sigma_{k}_m"], fmt=m, label=k,
                        capsize=3)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xticks(x, [str(i) for i in cols["id"]], rotation=45)
        ax.set_ylabel("error, m (bars: predicted 1 sigma)")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _strip_campaign_plot(path: Path, rows: list[dict]) -> bool:
    """A strip campaign's landmark errors against the distance along the strip: per landmark (numbered along the
    strip in every trial) its rms error over the trials and its predicted sigma (rms over the trials), each at
    its mean distance; False (nothing written) without two solved trials or distances."""
    ok = [r for r in rows if r.get("ok", True) and "lm0_along_track_km" in r]
    n_lm = len({k.split("_")[0] for k in ok[0] if k.startswith("lm") and k.endswith("_error_m")}) if ok else 0
    if len(ok) < 2 or n_lm == 0:
        return False
    plt = pyplot()
    x = np.array([np.mean([r[f"lm{i}_along_track_km"] for r in ok]) for i in range(n_lm)])
    order = np.argsort(x)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for ax, k in zip(axes, COORDS):
        e = np.array([[r[f"lm{i}_{k}_error_m"] for i in range(n_lm)] for r in ok])
        s = np.array([[r[f"lm{i}_{k}_sigma_m"] for i in range(n_lm)] for r in ok])
        ax.plot(x[order], np.sqrt(np.mean(e**2, axis=0))[order], "o", label=f"rms error over {len(ok)} trials")
        ax.plot(x[order], np.sqrt(np.mean(s**2, axis=0))[order], "-", label="predicted sigma")
        ax.set_ylabel(f"{k}, m")
        ax.set_ylim(bottom=0)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("distance along the strip, km")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def _convergence_plot(path: Path, rows: list[dict]) -> bool:
    """Each landmark coordinate's pooled sigma ratio against the number of trials (trials in their order),
    with the band for that many; False (nothing written) with fewer than 3 solved trials."""
    from .report import pooled_running_ratio

    ok = sorted((r for r in rows if not r.get("failed")), key=lambda r: r["trial"])
    n_lm = len({k.split("_")[0] for k in ok[0] if k.startswith("lm") and k.endswith("_error_m")}) if ok else 0
    if len(ok) < 3 or n_lm == 0:
        return False
    plt = pyplot()
    fig, axes = plt.subplots(1, len(COORDS), figsize=(11, 3.4), dpi=100, sharey=True)
    for ax, k in zip(axes, COORDS):
        z = np.array([[r[f"lm{i}_{k}_error_m"] / r[f"lm{i}_{k}_sigma_m"] for i in range(n_lm)] for r in ok])
        t, ratio, lo, hi = pooled_running_ratio(np.mean(z**2, axis=1))
        ax.plot(t, ratio, lw=1)
        ax.fill_between(t, lo, hi, alpha=0.15, lw=0)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xscale("log"); ax.set_xlabel("trials"); ax.set_title(f"landmarks, {k}", fontsize=9)
    axes[0].set_ylabel("pooled empirical / predicted"); axes[0].set_ylim(0, 2.5)
    fig.tight_layout(); fig.savefig(path); plt.close(fig)
    return True


def input_sigmas(scene, record: dict, sigma_image_um: float) -> list[list]:
    """The single-model table's inputs: each one sigma as this flight had it (measured from its pixels where it
    is), as the geometric simulation (``stellarframe triangulate``) states it, and as GOPSS vol. 3 part 1 gives it
    (where the part we hold gives it)."""
    a = scene.adjustment
    stellar = [o["stellar_prior_sigma_arcsec"][k] for o in record["orientation"] for k in ("omega", "phi", "kappa")]
    return [
        ["photo coordinates, um (rms per axis)", f"{sigma_image_um:.2f} (measured from pixels, with "
         f"{record['team']['sigma_systematic_um']:.2f} residual systematics)", a.sigma_image_um,
         "4 (specification, 3.2); 3.4's studies 'considerably worse', value not in part 1"],
        ["principal point / distance, um", f"{a.sigma_principal_point_um} / {a.sigma_focal_um}"
         + (" (in-flight calibration)" if record["team"]["interior"] == "in-flight" else ""),
         f"{a.sigma_principal_point_um} / {a.sigma_focal_um}", "not in part 1"],
        ["ephemeris position m, velocity m/s", f"{a.sigma_orbit_position_m} / {a.sigma_orbit_velocity_m_s}",
         f"{a.sigma_orbit_position_m} / {a.sigma_orbit_velocity_m_s}", "not in part 1"],
        ["relative orientation, arcsec per axis", a.sigma_relative_arcsec, a.sigma_relative_arcsec, "not in part 1"],
        ["stellar attitude prior, arcsec (rms over frames and angles)",
         f"{float(np.sqrt(np.mean(np.square(stellar)))):.2f} (solved from pixels, mounts included)",
         f"{a.sigma_stellar_arcsec} per camera", "not in part 1"],
    ]


def _single_model_section(scene, record: dict, single: dict, geometric: dict | None, campaign: dict | None) -> str:
    """GOPSS 3.4.2's single-model table (pipeline/single_model.py): per group the predicted share, this flight's
    and (with a campaign) the trials' error with that group alone, the geometric simulation's share and the
    report's figures; then the inputs."""
    geo = (geometric or {}).get("single_model", {}).get("groups", {})
    camp = (campaign or {}).get("single_model") or {}
    rows = []
    for g, v in single["groups"].items():
        c = camp.get(g) if g != "all" else {k: {"empirical_rms_ft": campaign["landmarks"][k]["empirical_sigma_ft"],
                                                 "predicted_sigma_ft": campaign["landmarks"][k]["predicted_sigma_ft"],
                                                 "pooled": campaign["landmarks"][k]["pooled"]} for k in COORDS} \
            if campaign and "landmarks" in campaign else None
        for k in COORDS:
            gopss = GOPSS_THREE_PHOTO_FT.get(k, "") if g == "all" else ""
            flight = v.get("flight_error", {}).get("ft", {}).get(k, "")
            if c:
                r = c[k]["pooled"]["sigma_ratio"]
                trial = [c[k]["predicted_sigma_ft"], c[k]["empirical_rms_ft"],
                         f"{r['value']:.3f} ({r['band'][0]:.3f}-{r['band'][1]:.3f})", f"{c[k]['pooled']['bias_z']['value']:+.2f}"]
            else:
                trial = ["", "", "", ""]
            rows.append([g, k, v["predicted"]["ft"][k], v["predicted"]["m"][k], flight, *trial,
                         geo.get(g, {}).get("predicted", {}).get("ft", {}).get(k, ""), gopss])
    n = f"{campaign['trials_ok']} trials" if campaign and "landmarks" in campaign else "no campaign"
    return ("<h2>Single-model analysis (GOPSS 3.4.2)</h2><p>Each error group alone: its predicted share of the "
            "landmark covariance at the whole adjustment's weights (N<sup>-1</sup> N<sub>g</sub> N<sup>-1</sup>), and "
            "the error the flight's own measured errors of that group give when every other group is exact (the "
            "other groups' exact values come from the truth: an oracle study, scoring only). With a campaign, the "
            f"trials' rms of those errors and the pooled sigma ratio and bias against the share ({n}). Feet; "
            "predicted also in metres.</p>"
            + _table(["group", "coordinate", "this flight: predicted ft", "predicted m", "error ft", "trials: predicted ft",
                      "rms from pixels ft", "pooled ratio (95 % band)", "pooled bias z", "geometric simulation ft",
                      "GOPSS 3.4.2 ft"], rows)
            + "<h3>Inputs (one sigma): ours, the geometric simulation's, the report's</h3>"
            + _table(["input", "this mission", "geometric simulation (triangulate)", "GOPSS vol. 3 part 1"],
                     input_sigmas(scene, record, float(record.get("sigma_image_um", float("nan"))))))


def _orientation_campaign_table(campaign: dict) -> str:
    """The campaign's orientation per angle, pooled over the frames: the whole adjustment's and each group's
    share (pipeline/single_model.py), empirical rms against predicted sigma with the pooled ratio and bias."""
    rows = []
    for a in ("omega", "phi", "kappa"):
        o = campaign["orientation"][a]
        per = o["per_frame"]
        emp = math.sqrt(sum(f["empirical_sigma_arcsec"] ** 2 for f in per) / len(per))
        pred = math.sqrt(sum(f["predicted_sigma_arcsec"] ** 2 for f in per) / len(per))
        entries = [("all", emp, pred, o["pooled"])]
        entries += [(g, v[a]["empirical_rms_arcsec"], v[a]["predicted_sigma_arcsec"], v[a]["pooled"])
                    for g, v in (campaign.get("single_model") or {}).items() if a in v]
        for g, e, p, pooled in entries:
            r = pooled["sigma_ratio"]
            rows.append([a, g, e, p, f"{r['value']:.3f} ({r['band'][0]:.3f}-{r['band'][1]:.3f})",
                         f"{pooled['bias_z']['value']:+.2f}"])
    return ("<h3>Orientation over the trials, pooled over the frames</h3><p>Each group's share: the error from "
            "the pixels with only that group on (an oracle study) against its predicted share.</p>"
            + _table(["angle", "group", "empirical rms \"", "predicted sigma \"", "pooled ratio (95 % band)",
                      "pooled bias z"], rows))


def _cross_terms_table(campaign: dict) -> str:
    """The single-model groups' cross terms over the trials (pipeline/mission_campaign.py ``_cross_terms``): per
    coordinate or angle and pair, the mean part of the whole's squared pooled ratio, its standard error and z."""
    cross = campaign.get("single_model_cross_terms") or {}
    rows = [[q, pair, v["mean"], v["standard_error"], f"{v['z']['value']:+.2f}"]
            for q, pairs in cross.items() for pair, v in pairs.items()]
    if not rows:
        return ""
    return ("<h3>Cross terms between the groups</h3><p>The groups' errors add up to the whole, so the whole's squared "
            "pooled ratio is the shares' squares plus these terms, each trial's mean of 2 e<sub>g</sub> e<sub>h</sub> / "
            "sigma<sup>2</sup>; independent groups have them zero (tested: |z| &le; 3).</p>"
            + _table(["coordinate or angle", "groups", "mean", "standard error", "z"], rows))


def _drawn_parts_table(campaign: dict) -> str:
    """The photogrammetric share without its drawn parts (pipeline/mission_campaign.py ``_drawn_parts_summary``):
    per coordinate and angle the rest's pooled ratio and bias (tested), the cross term (tested) and each drawn
    part's own ratio (context)."""
    dp = campaign.get("drawn_parts") or {}
    rows = [[q, v["rest_part_of_variance"], v["rest"]["sigma_ratio"]["value"],
             f"{v['rest']['sigma_ratio']['band'][0]:.3f}-{v['rest']['sigma_ratio']['band'][1]:.3f}",
             f"{v['rest']['bias_z']['value']:+.2f}", f"{v['cross_term']['mean']:+.3f} +- {v['cross_term']['standard_error']:.3f}",
             "; ".join(f"{p} {w['sigma_ratio']['value']:.3f} ({w['part_of_variance']:.2f} of the variance)"
                       for p, w in v["parts"].items())]
            for q, v in dp.items()]
    if not rows:
        return ""
    return ("<h3>The photogrammetric share without its drawn parts</h3><p>The register glass's calibration errors "
            "and the camera constants' prior are one draw a trial each, exactly as booked; their parts of the "
            "photogrammetric share (the truth's draws through the adjustment's linear map) are taken out, and the "
            "rest (the crosses, the targets, the film correction's remainder) is tested against its own sigma, with "
            "the noise of its own errors only. The cross term of the two is zero in expectation (tested); the drawn "
            "parts' own ratios are context.</p>"
            + _table(["coordinate or angle", "rest's part of the variance", "rest's pooled ratio", "95 % band",
                      "rest's bias z", "cross term", "drawn parts' ratios"], rows))


def _draws_table(campaign: dict) -> str:
    """The error sources' own draws over the trials (pipeline/mission_campaign.py ``_draws_summary``): per source
    all its components' sigma ratio and each component's, with their chi-square bands."""
    draws = campaign.get("draws") or {}
    rows = [[name, "all", v["all"]["value"], f"{v['all']['band'][0]:.3f}-{v['all']['band'][1]:.3f}"]
            + [", ".join(f"{c['value']:.3f}" for c in v["per_component"])] for name, v in draws.items()]
    if not rows:
        return ""
    return ("<h3>The error sources' own draws</h3><p>Each source's draws whitened by the covariance the adjustment "
            "books for it (the mounts, the ephemeris, the camera constants, the survey): their rms over the trials. "
            "Context for the groups' shares, not a test of the adjustment: a share that fails with its draws was "
            "dealt unusual draws.</p>"
            + _table(["source", "components", "sigma ratio", "95 % band", "per component"], rows))


def write_mission_report(stage: Path, scene, record: dict, cols: dict, campaign: dict | None,
                         geometric: dict | None, single_model: dict | None = None,
                         rows: list[dict] | None = None) -> None:
    """Write ``report.html`` (and its figures) into ``stage``; ``rows``: a campaign's trials, for the
    convergence of its ratios with the number of trials."""
    trial_rows = rows
    _landmark_plot(stage / "landmarks.png", cols, record["frames"] > 3)
    lm_rows = [[str(cols["id"][i])] + [float(cols[f"error_{k}_m"][i]) for k in COORDS] +
               [float(cols[f"sigma_{k}_m"][i]) for k in COORDS] + [int(cols["n_images"][i])] for i in range(len(cols["id"]))]
    parts = [f"<html><head><meta charset='utf-8'><title>{html.escape(scene.scene.name)} mission</title></head><body>",
             f"<h1>{html.escape(scene.scene.name)}: the GOPSS system from pixels</h1>",
             f"<p>{record['case']}, {record['frames']} frames, {record['landmarks']} landmarks, "
             f"{record['control_points']} ground control points, {record['observations']} "
             f"measured image points; variance factor {record['sigma0_sq']:.3f} (redundancy {record['redundancy']}, "
             f"chi-square p {record['chi2_pvalue']:.3f}); knowledge: {record['knowledge']}.</p>",
             _snooping_line(record["data_snooping"]),
             "<h2>Landmarks (this flight)</h2><img src='landmarks.png'>",
             _table(["id", "error along m", "error cross m", "error up m", "sigma along m", "sigma cross m", "sigma up m",
                     "images"], lm_rows),
             "<h2>Orientation (this flight)</h2>",
             _table(["frame"] + [f"{a} error / sigma \"" for a in ("omega", "phi", "kappa")] +
                    [f"stellar prior {a} error / sigma \"" for a in ("omega", "phi", "kappa")],
                    [[o["frame"]] + [f"{o['error_arcsec'][a]:.2f} / {o['sigma_arcsec'][a]:.2f}"
                                     for a in ("omega", "phi", "kappa")]
                     + [f"{o['stellar_prior_error_arcsec'][a]:.2f} / {o['stellar_prior_sigma_arcsec'][a]:.2f}"
                        for a in ("omega", "phi", "kappa")] for o in record["orientation"]]),
             "<h2>Stellar cameras</h2>",
             _table(["exposure", "camera", "stars", "sigma ra/dec/swing \"", "chi2 p"],
                    [[s["exposure"], s["camera"], s["n_stars"],
                      "/".join(f"{s['sigma_arcsec'][a]:.3f}" for a in ("ra", "dec", "swing")), s["chi2_pvalue"]]
                     for s in record["stellar"]])]
    if single_model is not None:
        parts.append(_single_model_section(scene, record, single_model, geometric, campaign))
    if campaign is not None:
        sm = campaign
        parts.append(f"<h2>Monte Carlo: {sm['trials_ok']} of {sm['trials']} trials</h2>")
        if "landmarks" in sm:
            rows = []
            for k in COORDS:
                p = sm["landmarks"][k]["pooled"]
                rows.append([k, sm["landmarks"][k]["empirical_sigma_m"], sm["landmarks"][k]["predicted_sigma_m"],
                             p["sigma_ratio"]["value"], f"{p['sigma_ratio']['band'][0]:.3f}-{p['sigma_ratio']['band'][1]:.3f}",
                             p["bias_z"]["value"]])
            parts.append(_table(["coordinate", "empirical sigma m", "predicted sigma m", "pooled ratio", "95 % band",
                                 "pooled bias z"], rows))
            parts.append(_orientation_campaign_table(sm))
            parts.append(_cross_terms_table(sm))
            parts.append(_drawn_parts_table(sm))
            parts.append(_draws_table(sm))
            if trial_rows and record["frames"] > 3 and _strip_campaign_plot(stage / "strip.png", trial_rows):
                parts.append("<p>Along the strip: each landmark's rms error over the trials against its predicted "
                             "sigma:</p><img src='strip.png'>")
            if trial_rows and _convergence_plot(stage / "convergence.png", trial_rows):
                parts.append("<p>Each pooled ratio over the first k trials, with its 95 % band for k trials:</p>"
                             "<img src='convergence.png'>")
            g_rows = []
            for k in COORDS:
                g = GOPSS_THREE_PHOTO_FT.get(k)
                geo = geometric["landmark_sigma_m"].get(k) if geometric else None
                g_rows.append([k, sm["landmarks"][k]["empirical_sigma_ft"], sm["landmarks"][k]["predicted_sigma_ft"],
                               "" if geo is None else geo * FT_PER_M, "" if g is None else g])
            parts.append("<h3>Side by side (feet)</h3>" + _table(
                ["coordinate", "from pixels, empirical", "from pixels, predicted", "geometric simulation (triangulate), "
                 "predicted", "GOPSS 3.4.2"], g_rows))
            cal = sm.get("in_flight_calibration")
            if cal:
                c_rows = [[name, v["empirical_sigma"], v["predicted_sigma"], v["sigma_ratio"]["value"],
                           f"{v['sigma_ratio']['band'][0]:.3f}-{v['sigma_ratio']['band'][1]:.3f}", v["bias_z"]["value"],
                           v["beyond_3_sigma"]["value"], v["max_abs_z"]] for name, v in cal.items() if isinstance(v, dict)]
                parts.append(f"<h3>In-flight calibration (GOPSS 3.2.3), median {cal['stars_median']:.0f} stars</h3>"
                             + _table(["parameter (um or 1)", "empirical sigma", "predicted sigma", "sigma ratio",
                                       "95 % band", "bias z", "beyond 3 sigma", "max |z|"], c_rows))
            parts.append("<h3>Failed tests</h3><ul>" + "".join(f"<li>{html.escape(f)}</li>" for f in sm["failures"])
                         + "</ul>" if sm["failures"] else "<p>Every test passed.</p>")
    parts.append("</body></html>")
    (stage / "report.html").write_text("\n".join(parts), encoding="utf-8")
