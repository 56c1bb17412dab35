"""GOPSS 3.4.2's single-model analysis: each error group's share of the landmark error (docs/mission.md).

Two halves, both on one adjustment:

- **Predicted** (:func:`predicted_shares`): each group's share of the landmarks' covariance at the whole
  adjustment's weights, ``N^-1 N_g N^-1`` (adjust/frame_adjustment.py ``source_covariances``); the shares add
  up to the adjustment's own covariance. For a flight from pixels the weights are the covariances that flight
  measured (each photo coordinate's own, the stellar attitude prior's, the ephemeris', the calibration's).
- **From the pixels** (:func:`pixel_shares`, scoring only: it needs the truth): the flight's own errors of one
  group kept and every other group's observations replaced by their exact values (the truth projected through
  the adjustment's model), then the adjustment solved again. So the photogrammetric share is what the measured
  photo coordinates (reseau crosses, film correction, targets, lens / refraction / aberration corrections, all
  from the rendered pixels) and the team's camera constants do to the landmarks; the relative share is what the
  stellar frames solved from their pixels and the mounts' calibration error do; the orbital share is the
  ephemeris'. Over a campaign each share's empirical sigma is tested against its predicted share
  (pipeline/mission_campaign.py). This is the "oracle" half: the exact values of the other groups come from the
  truth, which only the scoring stage holds.

GOPSS's groups (3.4.2.1-3.4.2.3): photogrammetric errors (photo coordinates and the camera constants), orbital
errors (the ephemeris), relative errors (the stellar attitude through the calibrated relative orientation).
Ground control's survey error is a fourth group when the case has control (the strip); the three-photo model
has none.
"""

from __future__ import annotations

import dataclasses
from types import MappingProxyType

import numpy as np

from stellarframe.adjust.frame_adjustment import FrameDesign, Observations, build_and_solve, simulate_observations, \
    source_covariances
from stellarframe.adjust.gauss_helmert import Solution

from .triangulate import landmark_errors_acu, landmark_axes

__all__ = ["SINGLE_MODEL_SOURCES", "OBSERVATION_FIELDS", "GroupShare", "predicted_shares", "pixel_shares",
           "single_model_analysis",
           "groups_of"]

#: GOPSS 3.4.2's groups: which of the adjustment's error sources (adjust/frame_adjustment.py SOURCES) each holds
SINGLE_MODEL_SOURCES = MappingProxyType({
    "photogrammetric": ("image", "calibration"),  # the measured photo coordinates and the camera constants
    "orbital": ("orbit",),                          # the ephemeris
    "relative": ("attitude",),                      # the stellar cameras through their calibrated mounts
    "control": ("control",),                        # the ground control's survey (cases with control only)
})
#: the :class:`~stellarframe.adjust.frame_adjustment.Observations` field each error source errs in
OBSERVATION_FIELDS = MappingProxyType({"image": "photo_mm", "calibration": "interior_prior", "orbit": "station_prior",
                                       "attitude": "angle_prior", "control": "control_prior",
                                       "altimeter": "altimeter_m"})


def groups_of(design: FrameDesign) -> tuple[str, ...]:
    """The groups an adjustment holds: control only when it has ground control."""
    return tuple(g for g in SINGLE_MODEL_SOURCES if g != "control" or bool(np.any(design.control)))


@dataclasses.dataclass(frozen=True)
class GroupShare:
    """One group's part of a flight's result: per located point (n_points, 3) m along track, across and up, and
    per frame (n_frames, 3) rad in omega, phi, kappa (GOPSS eq. 3.7). A sigma (:func:`predicted_shares`) or an
    error (:func:`pixel_shares`)."""

    points_acu_m: np.ndarray
    angles_rad: np.ndarray


def predicted_shares(design: FrameDesign, obs: Observations, solution: Solution) -> dict[str, GroupShare]:
    """Per group of :func:`groups_of`: its predicted sigmas, from that group's share of the covariance (module
    docstring): each point's along / across / up and each frame's omega, phi, kappa."""
    shares = source_covariances(design, obs, solution)
    ax = landmark_axes(design, solution.points)
    an = design.layout()[2]
    out = {}
    for g in groups_of(design):
        own = [shares[s] for s in SINGLE_MODEL_SOURCES[g] if s in shares]
        cov = sum((c[1] for c in own), np.zeros_like(solution.cov_points))
        cov_g = sum((c[0] for c in own), np.zeros_like(solution.cov_global))
        acu = np.einsum("pij,pjk,plk->pil", ax, cov, ax)
        out[g] = GroupShare(np.sqrt(np.maximum(np.einsum("pii->pi", acu), 0.0)),
                            np.sqrt(np.maximum(np.diag(cov_g)[an], 0.0)).reshape(-1, 3))
    return out


def pixel_shares(design: FrameDesign, obs: Observations) -> dict[str, GroupShare]:
    """Per group of :func:`groups_of`: each point's error along, across and up and each frame's orientation
    error when only that group's observations carry the flight's own errors (``obs``: what the flight measured)
    and every other group's are exact (``design``'s truth projected through the adjustment's model). Needs the
    truth: scoring only."""
    exact = simulate_observations(design, np.random.default_rng(0), sources=(), photo_cov_mm2=obs.photo_cov_mm2)
    an = design.layout()[2]
    # the exact observations' own solution: the reference (the adjustment's convergence floor, ~1e-4 sigma)
    ref_sol = build_and_solve(design, exact, covariance=False)
    ref = landmark_errors_acu(design, ref_sol.points)
    out = {}
    for g in groups_of(design):
        fields = {OBSERVATION_FIELDS[s]: getattr(obs, OBSERVATION_FIELDS[s]) for s in SINGLE_MODEL_SOURCES[g]}
        sol = build_and_solve(design, dataclasses.replace(exact, **fields), covariance=False)
        out[g] = GroupShare(landmark_errors_acu(design, sol.points) - ref,
                            (sol.x_global[an] - ref_sol.x_global[an]).reshape(-1, 3))
    return out


def _rms(a: np.ndarray) -> dict:
    r = np.sqrt(np.mean(np.asarray(a, float) ** 2, axis=0))
    return {"m": dict(zip(("along", "cross", "up"), r.tolist())),
            "ft": dict(zip(("along", "cross", "up"), (r / 0.3048).tolist()))}


def single_model_analysis(design: FrameDesign, obs: Observations, solution: Solution, *, scored: bool = True
                          ) -> tuple[dict, dict[str, dict]]:
    """One flight's single-model table: per group its sources, its predicted rms over the landmarks (m, ft) and,
    when ``scored`` (the design holds the truth), this flight's own error from the pixels with only that group
    on (:func:`pixel_shares`); "all": the adjustment's own sigma and error. The predicted groups' squares add
    up to all's. Returns the table and per group the :class:`GroupShare` ``sigma`` and (scored) ``error``."""
    lm = ~np.asarray(design.control, bool)
    pred = predicted_shares(design, obs, solution)
    ax = landmark_axes(design, solution.points)
    acu = np.einsum("pij,pjk,plk->pil", ax, solution.cov_points, ax)
    sig_all = np.sqrt(np.einsum("pii->pi", acu))
    out: dict = {"method": "each group's share N^-1 N_g N^-1 of the adjustment's covariance"
                           + ("; this flight's error with only that group's measured errors on (the other groups "
                              "exact, from the truth: oracle)" if scored else ""), "groups": {}}
    act = pixel_shares(design, obs) if scored else {}
    per_group = {g: {"sigma": pred[g], "error": act.get(g)} for g in pred}
    for g in (*pred, "all"):
        sources = SINGLE_MODEL_SOURCES[g] if g != "all" else tuple(s for h in pred for s in SINGLE_MODEL_SOURCES[h])
        rec = {"sources": list(sources),
               "predicted": _rms((pred[g].points_acu_m if g != "all" else sig_all)[lm])}
        if scored:
            rec["flight_error"] = _rms((act[g].points_acu_m if g != "all"
                                        else landmark_errors_acu(design, solution.points))[lm])
        out["groups"][g] = rec
    return out, per_group
