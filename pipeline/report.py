"""``report.html`` with its PNG plots (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from stellarframe.scenes.units import ARCSEC_PER_RAD

__all__ = ["write_run_report", "write_campaign_report", "write_budget_report"]


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _field_plot(path: Path, adu, det, cen, use, sol, scale_px_per_um: float):
    plt = pyplot()
    H, W = adu.shape
    step = max(1, int(np.ceil(max(H, W) / 1024)))
    # block maximum, not decimation: a star of a few pixels must survive the thumbnail
    hh, ww = (H // step) * step, (W // step) * step
    thumb = adu[:hh, :ww].reshape(hh // step, step, ww // step, step).max(axis=(1, 3)).astype(float)
    lo = float(np.median(thumb))
    noise = float(np.median(np.abs(thumb - lo))) * 1.4826 + 1e-9
    hi = lo + 30 * noise  # asinh stretch: noise near black, stars bright but not clipped flat
    fig, ax = plt.subplots(figsize=(8, 8 * H / W), dpi=110)
    ax.imshow(np.arcsinh((thumb - lo) / max(hi - lo, 1e-9) * 10), cmap="gray", origin="upper",
              extent=(-0.5, ww - 0.5, hh - 0.5, -0.5))
    ax.scatter(cen.u_px, cen.v_px, s=30, facecolors="none", edgecolors="tab:orange", lw=0.6, label="detections")
    r = sol.residuals_um
    k = 200.0 / max(np.max(np.hypot(r[:, 0], r[:, 1])), 1e-12)  # longest arrow 200 px
    # Qian's (x, y) run along (u, v): residual vectors plot directly in pixel axes
    used = np.asarray(use)[sol.used]
    ax.quiver(cen.u_px[used], cen.v_px[used], r[:, 0] * k, r[:, 1] * k, color="tab:cyan", angles="xy",
              scale_units="xy", scale=1, width=0.003, label=f"residuals x {k:.0f} px/um")
    ax.set_xlim(-0.5, W - 0.5); ax.set_ylim(H - 0.5, -0.5)
    ax.set_xlabel("u (px)"); ax.set_ylabel("v (px)"); ax.legend(loc="upper right", fontsize=8)
    ax.set_title("Image, detections and adjustment residuals")
    fig.tight_layout(); fig.savefig(path); plt.close(fig)


def _residual_hist(path: Path, sol, cov_scale_um):
    plt = pyplot()
    r = sol.residuals_um
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    z = (r / cov_scale_um[:, None]).ravel()
    ax.hist(z, bins=30, density=True, alpha=0.7, label="residual / stated sigma")
    t = np.linspace(-4, 4, 200)
    ax.plot(t, np.exp(-t**2 / 2) / np.sqrt(2 * np.pi), "k-", lw=1, label="N(0, 1)")
    ax.set_xlabel("normalised residual"); ax.legend(fontsize=8); ax.set_title("Centroid residuals against their sigma")
    fig.tight_layout(); fig.savefig(path); plt.close(fig)


def residual_quiver_plot(path: Path, u_px, v_px, residuals_um, width_px: int, height_px: int) -> None:
    """The adjustment's residual vectors over the format (Qian's x, y run along u, v), with a key arrow:
    the photogrammetrist's look for a pattern (radial: distortion; a swirl: rotation; one corner: tilt)."""
    plt = pyplot()
    r = np.asarray(residuals_um, float)
    length = np.hypot(r[:, 0], r[:, 1])
    key_um = float(np.percentile(length, 90)) if length.size else 1.0
    key_um = float(f"{key_um:.1g}") if key_um > 0 else 1.0
    k = 0.08 * max(width_px, height_px) / key_um  # the key arrow is 8 % of the format
    fig, ax = plt.subplots(figsize=(6.5, 6.5 * height_px / width_px + 0.6), dpi=110)
    ax.add_patch(plt.Rectangle((-0.5, -0.5), width_px, height_px, fill=False, color="0.5", lw=0.8))
    ax.plot(u_px, v_px, ".", color="0.4", ms=3)
    q = ax.quiver(u_px, v_px, r[:, 0] * k, r[:, 1] * k, color="tab:blue", angles="xy", scale_units="xy", scale=1,
                  width=0.003)
    ax.quiverkey(q, 0.82, 1.03, key_um * k, f"{key_um:g} um", labelpos="E", coordinates="axes")
    ax.set_xlim(-0.05 * width_px, 1.05 * width_px); ax.set_ylim(1.05 * height_px, -0.05 * height_px)
    ax.set_aspect("equal"); ax.set_xlabel("u (px)"); ax.set_ylabel("v (px)")
    ax.set_title(f"Adjustment residuals over the format ({r.shape[0]} stars)", fontsize=9, loc="left")
    fig.tight_layout(); fig.savefig(path); plt.close(fig)


def normalised_error_histogram(path: Path, z_u, z_v, *, what: str = "centroid") -> None:
    """Histogram of normalised errors (error / stated sigma) per axis against N(0, 1), with each axis's
    mean and standard deviation in the legend (a stated sigma is right where the std is 1)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    lim = max(4.0, float(np.nanmax(np.abs(np.r_[z_u, z_v]))) if np.size(z_u) else 4.0)
    bins = np.linspace(-lim, lim, 41)
    for z, name in ((np.asarray(z_u), "u"), (np.asarray(z_v), "v")):
        ax.hist(z, bins=bins, density=True, histtype="step", lw=1.2,
                label=f"{name}: mean {np.mean(z):+.2f}, std {np.std(z):.2f} (n = {z.size})")
    t = np.linspace(-lim, lim, 200)
    ax.plot(t, np.exp(-t**2 / 2) / np.sqrt(2 * np.pi), "k-", lw=1, label="N(0, 1)")
    ax.set_xlabel(f"{what} error / stated sigma"); ax.legend(fontsize=7)
    ax.set_title(f"Normalised {what} errors against the rendered truth (scoring)", fontsize=9)
    fig.tight_layout(); fig.savefig(path); plt.close(fig)


def fig3_plot(path: Path, f_mm: float, d_mm: float, delta0_rad: float, m0_um: float, *, run_point=None):
    """Qian Fig. 3: precision against the number of stars from eq. (4), (8) and (7).

    Eq. (4) is evaluated on square grids (corners at +-d), eq. (8) for its concentric squares
    (exact there) and eq. (7) with L = 2d. ``run_point`` = (n, {"ra":, "dec":, "swing":}) marks a run.
    """
    from stellarframe.adjust import precision as P

    plt = pyplot()
    m0 = m0_um * 1e-3
    k = ARCSEC_PER_RAD
    n_max = max(40, int(run_point[0] * 1.2) if run_point is not None else 40)
    ns = np.arange(4, n_max + 1)
    eq8 = np.array([[getattr(P.qian_eq8(n, f_mm, d_mm, m0, delta0_rad), a) * k for a in ("ra", "dec", "swing")] for n in ns])
    eq7 = np.array([[getattr(P.manual_eq7(n, f_mm, 2 * d_mm, m0), a) * k for a in ("ra", "dec", "swing")] for n in ns])
    grid_n = np.array([k * k for k in range(2, int(np.sqrt(n_max)) + 1)])
    eq4 = np.array([[getattr(P.classical(P.layout_grid(n, d_mm), f_mm, m0, 0.0, delta0_rad, 0.0), a) * k
                     for a in ("ra", "dec", "swing")] for n in grid_n])
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6), dpi=110)
    for i, (ax, name) in enumerate(zip(axes, ("M alpha0", "M delta0", "M kappa0"))):
        ax.plot(ns, eq8[:, i], "-", label="eq. (8)")
        ax.plot(ns, eq7[:, i], "--", label="eq. (7), L = 2d")
        ax.plot(grid_n, eq4[:, i], "o", label="eq. (4), grid")
        if run_point is not None:
            key = ("ra", "dec", "swing")[i]
            ax.plot([run_point[0]], [run_point[1][key]], "r*", ms=10, label="this run")
        ax.set_xlabel("number of stars n"); ax.set_ylabel(f"{name} (arcsec)"); ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Qian Fig. 3: f = {f_mm:g} mm, d = {d_mm:.2f} mm, delta0 = {np.degrees(delta0_rad):.1f} deg, "
                 f"m0 = {m0_um:.3g} um", fontsize=9)
    fig.tight_layout(); fig.savefig(path); plt.close(fig)


def write_run_report(stage: Path, scene, rendered, det, cen, table, use, sol, rec) -> None:
    pitch_um = scene.camera.pixel_pitch_um
    _field_plot(stage / "field.png", rendered.adu, det, cen, use, sol, 1 / pitch_um)
    used = np.asarray(use)[sol.used]
    sig_um = np.sqrt(0.5 * (table.sigma_u_px[used] ** 2 + table.sigma_v_px[used] ** 2)) * pitch_um
    _residual_hist(stage / "residuals.png", sol, sig_um)
    residual_quiver_plot(stage / "quiver.png", cen.u_px[used], cen.v_px[used], sol.residuals_um,
                         scene.camera.width_px, scene.camera.height_px)
    # scoring: each used star's centroid against its rendered true position
    from .stellar import true_rows

    truth_k = true_rows(np.asarray(table.id)[use], rendered)
    good = truth_k >= 0
    errors_html = ""
    if good.sum() >= 2:
        fs = rendered.field
        sel = np.asarray(use)[good]
        z_u = (cen.u_px[sel] - fs.u_px[truth_k[good]]) / cen.sigma_u_px[sel]
        z_v = (cen.v_px[sel] - fs.v_px[truth_k[good]]) / cen.sigma_v_px[sel]
        normalised_error_histogram(stage / "centroid_errors.png", z_u, z_v)
        errors_html = ('<h2>Centroid errors (scoring against the rendered truth)</h2>'
                       '<img src="centroid_errors.png" alt="normalised centroid errors">')
    cam = scene.camera
    d_mm = 0.5 * min(cam.width_px, cam.height_px) * cam.pixel_pitch_um * 1e-3
    fig3_plot(stage / "fig3.png", cam.focal_length_mm, d_mm, sol.dec_rad, sol.m0_um,
              run_point=(sol.n_stars, rec["sigma_arcsec"]))
    s = rec["sigma_arcsec"]
    rows = [("ra (alpha0)", rec["ra_deg"], s["ra"], "ra"), ("dec (delta0)", rec["dec_deg"], s["dec"], "dec"),
            ("swing (kappa0)", rec["swing_deg"], s["swing"], "swing")]
    tr = rec.get("truth")
    body = []
    for name, val, sg, key in rows:
        err = f"{tr['error_arcsec'][key]:+.3f}" if tr else ""
        z = f"{tr['normalised_error'][key]:+.2f}" if tr else ""
        body.append(f"<tr><td>{name}</td><td>{val:.8f}</td><td>{sg:.3f}</td><td>{err}</td><td>{z}</td></tr>")
    ident = rec.get("identification", {})
    notes = "".join(f"<li>{html.escape(n)}</li>" for n in rec.get("notes", []))
    oracle_banner = " (ORACLE: measured and adjusted knowing the truth)" if rec.get("knowledge") == "oracle" else ""
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>stellarframe run: {html.escape(scene.scene.name)}</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:.2em .6em;text-align:right}}</style></head><body>
<h1>{html.escape(scene.scene.name)}{oracle_banner}</h1>
<p>Scene <code>{html.escape(scene.source)}</code>, epoch {html.escape(scene.scene.epoch_utc)} UTC, seed {scene.scene.seed},
renderer {html.escape(scene.render.renderer)}, centroids {html.escape(scene.measure.centroid)}.</p>
<h2>Attitude (Qian eq. 1-4)</h2>
<table><tr><th>angle</th><th>estimate (deg)</th><th>sigma (arcsec)</th><th>error (arcsec)</th><th>error / sigma</th></tr>
{''.join(body)}</table>
<p>{rec['n_stars']} stars used (redundancy {rec['redundancy']}); m0 = {rec['m0_um']:.3f} um a posteriori against
{rec['sigma_ref_um']:.3f} um stated; chi-square p = {rec['chi2_pvalue']:.3f}.
Detections {ident.get('detections', '')}, identified {ident.get('identified', '')}, catalogue stars in the field
{ident.get('catalogue_stars_in_field', '')}.</p>
<ul>{notes}</ul>
<h2>Image</h2><img src="field.png" alt="field" style="max-width:100%">
<h2>Residuals</h2><img src="quiver.png" alt="residuals over the format" style="max-width:100%">
<img src="residuals.png" alt="residual histogram">
{errors_html}
<h2>Precision against the number of stars (Qian Fig. 3)</h2>
<p>Predicted by Qian's eq. (8) and the Manual of Photogrammetry's eq. (7) for this camera (d = half the
shorter side of the format) at this run's a-posteriori m0, with the classical eq. (4) on square grids;
the star marks this run's own covariance (its stars are not laid out on squares, so it need not fall on a curve).</p>
<img src="fig3.png" alt="Qian Fig. 3" style="max-width:100%">
</body></html>
"""
    (stage / "report.html").write_text(page, encoding="utf-8")


def write_campaign_report(out: Path, summary: dict, budget: dict | None = None) -> None:
    """report.html for a campaign: empirical / predicted sigma per angle with 95 % bands, Qian's
    Fig. 3 for a magnitude-limit sweep, and the error budget chart when ``budget`` (a budget.json
    from ``stellarframe budget``) is given."""
    plt = pyplot()
    pts = summary["points"]
    angles = ("ra_cosdec", "dec", "swing")
    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=110)
    x = np.arange(len(pts))
    for k, a in enumerate(angles):
        r = [p["angles"][a]["empirical_over_predicted"] for p in pts]
        lo = [p["angles"][a]["band95"][0] for p in pts]
        hi = [p["angles"][a]["band95"][1] for p in pts]
        ax.errorbar(x + 0.1 * (k - 1), r, fmt="o", label=a)
        ax.fill_between(x, lo, hi, color="0.85", zorder=0)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xticks(x)
    ax.set_xticklabels([", ".join(f"{k}={v}" for k, v in p["parameters"].items()) or "nominal" for p in pts],
                       rotation=20, fontsize=7)
    ax.set_ylabel("empirical / predicted sigma"); ax.legend(fontsize=7)
    ax.set_title("Actual against predicted precision (grey: 95 % band for the trial count)", fontsize=9)
    fig.tight_layout(); fig.savefig(out / "precision.png"); plt.close(fig)
    convergence = ""
    if (out / "trials.parquet").exists() and convergence_plot(out / "convergence.png", out / "trials.parquet", summary):
        convergence = ("<h2>Convergence with the number of trials</h2><p>Each ratio over the first k trials, "
                       "with its 95 % band for k trials: a ratio that settles outside its band is a wrong "
                       "covariance, one that wanders inside it needs more trials.</p>"
                       '<img src="convergence.png" alt="convergence" style="max-width:100%">')
    fig3 = ""
    # the points that solved (a point whose every trial failed has no figures: NaN)
    swept = [p for p in pts if "sky_magnitude_limit" in p["parameters"] and np.isfinite(p["n_stars_median"])]
    if len(swept) >= 2 and summary.get("camera"):
        # Qian Fig. 3 with the simulated points: precision against the number of stars
        cam = summary["camera"]
        from stellarframe.adjust import precision as P

        plt = pyplot()
        ns = np.arange(4, int(max(p["n_stars_median"] for p in swept) * 1.2) + 1)
        m0 = np.median([p["m0_um_median"] for p in swept]) * 1e-3
        f, d, dec = cam["focal_length_mm"], cam["half_field_mm"], np.radians(cam["dec_deg"])
        k = ARCSEC_PER_RAD
        fig, ax = plt.subplots(1, 3, figsize=(11, 3.4), dpi=110)
        for i, (name, key, akey) in enumerate((("M alpha0 cos delta0", "ra_cosdec", "ra"), ("M delta0", "dec", "dec"),
                                               ("M kappa0", "swing", "swing"))):
            scale = np.cos(dec) if key == "ra_cosdec" else 1.0
            ax[i].plot(ns, [getattr(P.qian_eq8(n, f, d, m0, dec), akey) * k * scale for n in ns], "-", label="eq. (8)")
            ax[i].plot(ns, [getattr(P.manual_eq7(n, f, 2 * d, m0), akey) * k * scale for n in ns], "--", label="eq. (7)")
            ax[i].plot([p["n_stars_median"] for p in swept], [p["angles"][key]["empirical_arcsec"] for p in swept], "ko",
                       label="simulated (empirical)")
            ax[i].plot([p["n_stars_median"] for p in swept], [p["angles"][key]["predicted_arcsec"] for p in swept], "r+",
                       ms=10, label="eq. (4) for the frames")
            ax[i].set_xlabel("stars"); ax[i].set_ylabel(f"{name} (arcsec)"); ax[i].set_yscale("log")
        ax[0].legend(fontsize=7)
        fig.suptitle(f"Qian Fig. 3 with this campaign's points (f = {f:g} mm, d = {d:.2f} mm, m0 = {m0 * 1e3:.2f} um)",
                     fontsize=9)
        fig.tight_layout(); fig.savefig(out / "fig3.png"); plt.close(fig)
        fig3 = ('<h2>Precision against the number of stars (Qian Fig. 3)</h2>'
                '<img src="fig3.png" alt="Fig. 3" style="max-width:100%">')
    rows = []
    for p in pts:
        cells = "".join(f"<td>{p['angles'][a]['empirical_over_predicted']:.3f} "
                        f"[{p['angles'][a]['band95'][0]:.3f}, {p['angles'][a]['band95'][1]:.3f}]; "
                        f"z {p['angles'][a].get('bias_z', float('nan')):+.2f}"
                        + (f" (trials alone {p['angles'][a]['bias_z_trials_alone']:+.2f})"
                           if p['angles'][a].get('psf_zero_sigma_arcsec', 0.0) > 0 else "") + "</td>" for a in angles)
        par = html.escape(", ".join(f"{k}={v}" for k, v in p["parameters"].items()) or "nominal")
        rej = 100 * p.get("chi2_global_reject_rate_5pct", p["chi2_reject_rate_5pct"])
        rows.append(f"<tr><td>{par}</td><td>{p['trials']}</td>{cells}<td>{rej:.1f} %</td></tr>")
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>stellarframe campaign</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:.2em .6em;text-align:right}}</style></head><body>
<h1>Campaign: {html.escape(str(summary['scene']))}</h1>
<p>{summary['trials_total']} trials. Empirical / predicted (a-priori) sigma per angle with its 95 % band,
and the bias z = mean error / its standard error (a bias when |z| > 3). Where the PSF was calibrated once for the
campaign, that standard error holds the stated uncertainty of the calibration's zero, which every trial shares; the
z against the trials alone is shown beside it.</p>
{_tests_section(summary)}
<table><tr><th>point</th><th>trials</th><th>alpha0 cos delta0</th><th>delta0</th><th>kappa0</th>
<th>global chi2 test rejects (5 %)</th></tr>
{''.join(rows)}</table>
<img src="precision.png" alt="precision" style="max-width:100%">
{convergence}
{fig3}
{_budget_section(out, budget)}
</body></html>
"""
    (out / "report.html").write_text(page, encoding="utf-8")


#: a campaign's angles: (summary key, the trials' error column, their predicted-sigma column)
CAMPAIGN_ANGLES = (("ra_cosdec", "error_ra_cosdec_arcsec", "sigma_apriori_ra_cosdec_arcsec"),
                   ("dec", "error_dec_arcsec", "sigma_apriori_dec_arcsec"),
                   ("swing", "error_swing_arcsec", "sigma_apriori_swing_arcsec"))


def running_ratio(e, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The empirical / predicted sigma over the first k trials, k = 1..n, and its 95 % band for k:
    ``(ratio, lo, hi)``, each (n,); ``sqrt(mean((e / s)^2))`` and ``sqrt(chi2_k(q) / k)``."""
    from scipy import stats

    z2 = (np.asarray(e, float) / np.asarray(s, float)) ** 2
    k = np.arange(1, z2.size + 1)
    return (np.sqrt(np.cumsum(z2) / k), np.sqrt(stats.chi2.ppf(0.025, k) / k),
            np.sqrt(stats.chi2.ppf(0.975, k) / k))


def pooled_running_ratio(q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A pooled sigma ratio over the first k trials, k = 2..n, from each trial's mean squared normalised error
    ``q`` (n,) over correlated items (a mission's landmarks): ``(k, ratio, lo, hi)`` with the band
    ``sqrt(1 +- t_{0.975, k-1} se_k)`` from the spread of q over those k trials divided by their mean q (the null
    hypothesis's band, as the campaign's test: pipeline/mission_campaign.py ``_pooled``)."""
    from scipy import stats

    q = np.asarray(q, float)
    k = np.arange(2, q.size + 1)
    c1, c2 = np.cumsum(q)[1:], np.cumsum(q * q)[1:]
    mean = c1 / k
    sd = np.sqrt(np.maximum((c2 - k * mean**2) / (k - 1), 0.0))
    half = stats.t.ppf(0.975, k - 1) * sd / np.sqrt(k) / np.where(mean > 0, mean, np.inf)
    return k, np.sqrt(mean), np.sqrt(np.maximum(1 - half, 0.0)), np.sqrt(1 + half)


def convergence_plot(path: Path, trials_path: Path, summary: dict) -> bool:
    """Each point's sigma ratios against the number of trials (trials in their order), with the band
    for that many trials; False (nothing written) where no point has two solved trials."""
    import pyarrow.parquet as pq

    rows = pq.read_table(trials_path).to_pylist()
    plt = pyplot()
    pts = summary["points"]
    fig, axes = plt.subplots(1, len(CAMPAIGN_ANGLES), figsize=(11, 3.4), dpi=110, sharey=True)
    drawn = False
    for p in pts:
        par = p["parameters"]
        rs = sorted((r for r in rows if not r.get("failed") and all(str(r.get(k)) == str(v) for k, v in par.items())),
                    key=lambda r: r["trial"])
        if len(rs) < 2:
            continue
        label = ", ".join(f"{k}={v}" for k, v in par.items()) or "nominal"
        for ax, (name, ek, sk) in zip(axes, CAMPAIGN_ANGLES):
            ratio, lo, hi = running_ratio([r[ek] for r in rs], [r[sk] for r in rs])
            k = np.arange(1, ratio.size + 1)
            line, = ax.plot(k, ratio, lw=1, label=label)
            ax.fill_between(k, lo, hi, color=line.get_color(), alpha=0.12, lw=0)
            ax.set_title(name, fontsize=9)
        drawn = True
    if not drawn:
        plt.close(fig)
        return False
    for ax in axes:
        ax.axhline(1.0, color="k", lw=0.8); ax.set_xscale("log"); ax.set_xlabel("trials")
    axes[0].set_ylabel("empirical / predicted sigma"); axes[0].set_ylim(0, 2.5)
    axes[0].legend(fontsize=6)
    fig.tight_layout(); fig.savefig(path); plt.close(fig)
    return True


def _tests_section(summary: dict) -> str:
    """Every failed test of a campaign, flagged; or the statement that all pass."""
    failed = summary.get("failed_tests")
    if failed is None:
        return ""
    if not failed:
        return '<p style="color:#060"><b>All tests pass</b> (sigma ratios, biases, chi-square rates, centroids).</p>'
    items = "".join(f"<li>{html.escape(t)}</li>" for t in failed)
    return f'<div style="color:#a00"><b>{len(failed)} test(s) fail:</b><ul>{items}</ul></div>'


def budget_chart(path: Path, budget: dict) -> None:
    """The error budget's bar chart: before / after correction per source, Table 3-3 marks."""
    plt = pyplot()
    src = budget["sources"]
    names = list(src)
    fig, ax = plt.subplots(figsize=(7.5, 3.8), dpi=110)
    x = np.arange(len(names))
    before = [src[k]["residual_before_um"] or 0.0 for k in names]
    after = [src[k]["residual_after_um"] for k in names]
    after_u = [2 * (src[k]["uncertainty_after_um"] or 0.0) for k in names]
    ax.bar(x - 0.2, before, 0.4, color="0.8", label="before correction")
    ax.bar(x + 0.2, after, 0.4, yerr=after_u, color="tab:blue", capsize=3, label="after correction (2 sigma MC)")
    tab = [src[k].get("table_3_3_um") for k in names]
    ax.plot([i + 0.2 for i, t in enumerate(tab) if t is not None], [t for t in tab if t is not None], "r_", ms=18,
            mew=2, label="GOPSS Table 3-3")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_xticks(x)
    ax.set_xticklabels([n.replace("_", "\n") for n in names], fontsize=7)
    ax.set_ylabel("residual, um rms per coordinate")
    ax.legend(fontsize=7)
    ax.set_title(f"Error budget by simulation ({budget['trials']} trials): total {budget['total_rss_um']:.2f} um "
                 f"(Table 3-3: {budget['table_3_3_total_um']}); with mensuration {budget['total_with_mensuration_um']:.2f} "
                 f"um (spec {budget['spec_um']})", fontsize=8)
    fig.tight_layout(); fig.savefig(path); plt.close(fig)


def write_budget_report(out: Path, budget: dict, spacing: dict | None) -> None:
    """report.html for ``stellarframe budget``: the Table 3-3 comparison (table and bar chart) and the
    reseau spacing study (residual against pitch per correlation length, with its knee)."""
    plt = pyplot()
    src = budget["sources"]
    budget_chart(out / "budget.png", budget)
    def _num(v):
        return "" if v is None else f"{v:.3f}"

    rows = "".join(
        f"<tr><td>{html.escape(k)}</td><td>{_num(s['residual_before_um'])}</td>"
        f"<td>{s['residual_after_um']:.3f} &plusmn; {(s['uncertainty_after_um'] or 0):.3f}</td>"
        f"<td>{'' if s.get('table_3_3_um') is None else s['table_3_3_um']}</td>"
        f"<td>{'<b>exceeds</b>' if s.get('exceeds_table_3_3') else ''}</td></tr>" for k, s in src.items())
    sp_html = ""
    if spacing:
        fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
        for L, res in spacing["residual_um"].items():
            ax.errorbar(spacing["pitches_mm"], res, yerr=[2 * u for u in spacing["uncertainty_um"][L]], marker="o",
                        label=f"correlation {float(L):g} mm")
        ax.axhspan(1.0, 2.0, color="0.9", zorder=0, label="GOPSS: 1-2 um at 1 cm")
        ax.axvline(spacing["knee_pitch_mm"], color="k", ls=":", lw=1, label=f"knee {spacing['knee_pitch_mm']:g} mm")
        ax.set_xlabel("reseau pitch, mm"); ax.set_ylabel("residual film distortion, um")
        ax.set_xscale("log"); ax.set_xticks(spacing["pitches_mm"]); ax.set_xticklabels([f"{p:g}" for p in spacing["pitches_mm"]])
        ax.legend(fontsize=7); ax.set_title(f"Reseau spacing study ({spacing['method']} correction)", fontsize=9)
        fig.tight_layout(); fig.savefig(out / "spacing.png"); plt.close(fig)
        sp_html = "<h2>Reseau spacing</h2><img src='spacing.png'>"
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>stellarframe budget</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:auto}}td,th{{padding:2px 8px;text-align:right}}</style></head><body>
<h1>Error budget: {html.escape(str(budget['scene']))}</h1>
<p>Each source alone, measured and corrected by the operational model; residuals in um rms per coordinate over the
frame, Monte Carlo mean &plusmn; its standard error ({budget['trials']} trials). Reseau marks carry the sigma measured
on a rendered frame ({budget['reseau_mark_sigma_um']:.2f} um); film correction: {html.escape(budget['film_correction'])}.</p>
<table><tr><th>source</th><th>before</th><th>after</th><th>Table 3-3</th><th></th></tr>{rows}
<tr><th>total (RSS of Table 3-3 sources)</th><td></td><td>{budget['total_rss_um']:.3f}</td>
<td>{budget['table_3_3_total_um']}</td><td></td></tr>
<tr><th>with mensuration</th><td></td><td>{budget['total_with_mensuration_um']:.3f}</td><td>spec {budget['spec_um']}</td>
<td>{'meets' if budget['meets_spec'] else '<b>fails</b>'}</td></tr></table>
<img src="budget.png">{sp_html}
</body></html>"""
    (out / "report.html").write_text(page, encoding="utf-8")


def _budget_section(out: Path, budget: dict | None) -> str:
    if not budget:
        return ""
    budget_chart(out / "budget.png", budget)
    rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{v['residual_after_um']:.3f} &plusmn; "
                   f"{(v['uncertainty_after_um'] or 0):.3f}</td><td>{v.get('table_3_3_um', '')}</td></tr>"
                   for k, v in budget["sources"].items())
    return (f"<h2>Error budget ({html.escape(str(budget.get('scene', '')))})</h2><table><tr><th>source</th>"
            f"<th>after correction, um</th><th>Table 3-3</th></tr>{rows}<tr><th>total</th><td>"
            f"{budget['total_rss_um']:.3f}</td><td>{budget['table_3_3_total_um']}</td></tr></table>"
            "<img src='budget.png' alt='budget' style='max-width:100%'>")
