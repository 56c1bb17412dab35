"""``stellarframe triangulate``: a GOPSS terrain-camera adjustment case (adjust/gopss_cases.py)
simulated from a scene and solved (adjust/frame_adjustment.py), one run or a Monte Carlo; the
products ``solution.json`` and ``landmarks.csv``."""

from __future__ import annotations

import math
import time

import numpy as np

from stellarframe.scenes.streams import stream
from stellarframe.scenes.units import RAD_PER_ARCSEC

from stellarframe.adjust.frame_adjustment import FrameDesign, build_and_solve, simulate_observations
from stellarframe.adjust.gopss_cases import design_from_scene
from stellarframe.scenes.model import Scene

__all__ = ["run_triangulation", "monte_carlo", "solution_record", "landmark_columns", "landmark_axes",
           "landmark_errors_acu"]

FT = 0.3048


def landmark_axes(design: FrameDesign, X):
    """(along, cross, up) unit vectors at each point (n, 3, 3) in L."""
    up = X - design.sphere_centre
    up /= np.linalg.norm(up, axis=1)[:, None]
    h = design.meta["heading_local"]
    along = h - (up @ h)[:, None] * up
    along /= np.linalg.norm(along, axis=1)[:, None]
    cross = np.cross(up, along)
    return np.stack([along, cross, up], axis=1)


def landmark_errors_acu(design: FrameDesign, points) -> np.ndarray:
    """Errors (n, 3) m of estimated points (n, 3) along track, across and up."""
    return np.einsum("pij,pj->pi", landmark_axes(design, points), np.asarray(points) - design.points_true)


def landmark_columns(design: FrameDesign, sol, *, scored: bool = True) -> dict:
    """``landmarks.csv``'s columns: each point's adjusted ECEF place, its sigmas along track, across and
    up, the truth (scoring) and the errors in those axes, and how many images saw it. ``scored`` False: no
    truth and error columns (a design that holds no truth: ``mission --from-products``)."""
    ax = landmark_axes(design, sol.points)
    cov_acu = np.einsum("pij,pjk,plk->pil", ax, sol.cov_points, ax)
    g = design.meta["geometry"]
    ecef = g.ecef_from_local(sol.points)
    cols = {"id": np.array(design.point_ids, dtype=object),
            "kind": np.where(design.control, "control", "landmark").astype(object),
            "x_m": ecef[:, 0], "y_m": ecef[:, 1], "z_m": ecef[:, 2],
            "sigma_along_m": np.sqrt(cov_acu[:, 0, 0]), "sigma_cross_m": np.sqrt(cov_acu[:, 1, 1]),
            "sigma_up_m": np.sqrt(cov_acu[:, 2, 2])}
    if scored:
        err_acu = landmark_errors_acu(design, sol.points)
        ecef_true = g.ecef_from_local(design.points_true)
        cols.update({"true_x_m": ecef_true[:, 0], "true_y_m": ecef_true[:, 1], "true_z_m": ecef_true[:, 2],
                     "error_along_m": err_acu[:, 0], "error_cross_m": err_acu[:, 1], "error_up_m": err_acu[:, 2]})
    cols["n_images"] = np.bincount([v[1] for v in design.visible], minlength=len(design.point_ids))
    return cols


def run_triangulation(scene: Scene, *, seed: int | None = None):
    """One simulated adjustment: (design, solution, landmark table columns, summary)."""
    design = design_from_scene(scene)
    rng = stream(scene.scene.seed if seed is None else seed, "triangulate_case")
    obs = simulate_observations(design, rng)
    t0 = time.perf_counter()
    sol = build_and_solve(design, obs)
    t_solve = time.perf_counter() - t0
    cols = landmark_columns(design, sol)
    lm = ~design.control
    summary = {
        "case": scene.adjustment.case, "frames": design.n_frames, "points": len(design.point_ids),
        "landmarks": int(lm.sum()), "control_points": int(design.control.sum()), "observations": len(design.visible),
        "sigma0_sq": sol.sigma0_sq, "redundancy": sol.redundancy, "chi2_pvalue": sol.chi2_pvalue,
        "iterations": sol.iterations, "time_solve_s": t_solve, "height_km": design.meta["height_m"] / 1e3,
        "base_km": design.meta["base_m"] / 1e3,
        "landmark_sigma_m": {k: float(np.sqrt(np.mean(cols[f"sigma_{k}_m"][lm] ** 2))) if lm.any() else None
                             for k in ("along", "cross", "up")},
    }
    return design, sol, cols, summary


def monte_carlo(scene: Scene, trials: int) -> dict:
    """Empirical against predicted covariance over ``trials`` of image and constraint noise."""
    design = design_from_scene(scene)
    ii, st, an = design.layout()
    x_true = np.concatenate([[design.pp_mm[0], design.pp_mm[1], design.f_mm],
                             design.elements_true if design.orbit is not None else design.stations_true.ravel(),
                             design.angles_true.ravel()])
    errs_g, errs_p, pvals = [], [], []
    cov_g = cov_p = None
    t0 = time.perf_counter()
    for t in range(trials):
        rng = stream(scene.scene.seed, "triangulate_trial", t)
        obs = simulate_observations(design, rng)
        sol = build_and_solve(design, obs, covariance=(t == 0))
        if t == 0:
            cov_g, cov_p = sol.cov_global, sol.cov_points
        errs_g.append(sol.x_global - x_true)
        errs_p.append((sol.points - design.points_true).ravel())
        pvals.append(sol.chi2_pvalue)
    wall = time.perf_counter() - t0
    eg, ep = np.array(errs_g), np.array(errs_p)
    ratio_g = np.var(eg, axis=0, ddof=1) / np.diag(cov_g)
    pred_p = np.concatenate([np.diag(c) for c in cov_p])
    ratio_p = np.var(ep, axis=0, ddof=1) / pred_p
    names = ["x0", "y0", "f"] + ([f"orbit_{k}" for k in ("a", "ex", "ey", "i", "raan", "u0")] if design.orbit is not None
                                 else [f"station{j}_{c}" for j in range(design.n_frames) for c in "xyz"]) + \
        [f"frame{j}_{c}" for j in range(design.n_frames) for c in ("omega", "phi", "kappa")]
    return {"trials": trials, "wall_s": wall, "time_per_trial_s": wall / trials,
            "ratio_global": dict(zip(names, ratio_g.tolist())),
            "ratio_points_min": float(ratio_p.min()), "ratio_points_max": float(ratio_p.max()),
            "ratio_points_median": float(np.median(ratio_p)), "point_coordinates": int(ratio_p.size),
            "ratio_global_min": float(ratio_g.min()), "ratio_global_max": float(ratio_g.max()),
            "chi2_rejection_rate": float(np.mean(np.array(pvals) < 0.05))}


def solution_record(design: FrameDesign, sol, summary: dict, mc: dict | None, *, scored: bool = True) -> dict:
    """``solution.json``: the estimated camera constants, stations, attitudes (and orbit), their sigmas,
    the truth and errors, the variance factor and its test, the full global covariance. ``scored`` False:
    without the truth and the errors (a design that holds none)."""
    ii, st, an = design.layout()
    sig = np.sqrt(np.diag(sol.cov_global))
    x = sol.x_global
    g = design.meta["geometry"]
    est_st = _stations_of(design, x)
    true_st = design.stations_true
    frames = []
    for j in range(design.n_frames):
        a = x[an].reshape(-1, 3)[j]
        sa = sig[an].reshape(-1, 3)[j]
        frames.append({
            "frame": j, "dt_s": float(design.dt_s[j]),
            "station_ecef_m": g.ecef_from_local(est_st[j]).tolist(),
            "station_error_m": (est_st[j] - true_st[j]).tolist(),
            "omega_deg": math.degrees(a[0]), "phi_deg": math.degrees(a[1]), "kappa_deg": math.degrees(a[2]),
            "sigma_arcsec": {"omega": sa[0] / RAD_PER_ARCSEC, "phi": sa[1] / RAD_PER_ARCSEC, "kappa": sa[2] / RAD_PER_ARCSEC},
            "error_arcsec": dict(zip(("omega", "phi", "kappa"), ((a - design.angles_true[j]) / RAD_PER_ARCSEC).tolist())),
        })
    rec = {**summary,
           "camera": {"x0_mm": x[0], "y0_mm": x[1], "f_mm": x[2], "sigma_um": (sig[ii] * 1e3).tolist(),
                      "error_um": ((x[ii] - np.array([design.pp_mm[0], design.pp_mm[1], design.f_mm])) * 1e3).tolist()},
           "frames": frames, "covariance_global": sol.cov_global.tolist(),
           "parameters": ["x0_mm", "y0_mm", "f_mm"] + (["a_m", "ex", "ey", "i_rad", "raan_rad", "u0_rad"]
                                                      if design.orbit is not None else
                                                      [f"station{j}_{c}_m" for j in range(design.n_frames) for c in "xyz"])
           + [f"frame{j}_{c}_rad" for j in range(design.n_frames) for c in ("omega", "phi", "kappa")]}
    if design.orbit is not None:
        rec["orbit"] = {"elements": x[st].tolist(), "sigma": sig[st].tolist(), "truth": design.elements_true.tolist(),
                        "names": ["a_m", "ex", "ey", "i_rad", "raan_rad", "u0_rad"]}
    if mc is not None:
        rec["monte_carlo"] = mc
    if not scored:
        rec["camera"].pop("error_um")
        rec.get("orbit", {}).pop("truth", None)
        for fr in rec["frames"]:
            fr.pop("station_error_m")
            fr.pop("error_arcsec")
    return rec


def _stations_of(design, x):
    from stellarframe.adjust.frame_adjustment import station_positions

    return station_positions(design, x)
