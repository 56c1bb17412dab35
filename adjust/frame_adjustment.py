"""Terrain-frame photogrammetry on the combined adjustment: GOPSS 3.3-3.4.

Observation model (GOPSS eq. 3.10-3.12): photo coordinates ``x = x0 - f U/W``, ``y = y0 - f V/W``
with ``(U, V, W) = R_j O_j (X_i - X0_j)`` (eq. 3.7-3.9), conditions ``F = l - proj = 0`` (A = I).
All coordinates live in one local frame L (the middle frame's O_j, origin on the ellipsoid), so
each frame's own O_j is ``O_j R_L'``.

Global parameters (``x1``): the camera constants (x0, y0, f) constrained to the calibration; the
stations, either as the six Keplerian elements of one arc (GOPSS eq. 3.1-3.2,
:mod:`.orbit`) constrained to the ephemeris, or as free positions per frame with an ephemeris
prior; the orientation (omega, phi, kappa) per frame constrained by the stellar cameras. Points:
the ground points (3 each), control points constrained to their survey.

Stellar attitude (GOPSS: "values of rotations are determined from stellar cameras"): each frame has
two stellar cameras, each giving the terrain camera's attitude through a calibrated relative
orientation. Camera s's estimate errs by its stellar attitude error (independent per frame) plus its
relative-orientation calibration error (the same in every frame); the two are averaged, so the prior
on all frames' rotations is one joint Gaussian whose frame-to-frame covariance is the calibration
part, mapped from small rotations to (omega, phi, kappa) by the Jacobian of eq. (3.7).

Auxiliary data (GOPSS eq. 3.66-3.74): a radar altimeter's nadir distance per frame, a condition on
the station alone (distance to the osculating sphere minus the terrain height at nadir).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from stellarframe.scenes.errors import StellarframeInputError
from stellarframe.scenes.frame_geometry import collinearity_plate_mm
from stellarframe.scenes.rotations import gopss_R, gopss_angles, rotvec_matrix
from .gauss_helmert import ConditionBlock, Prior, Solution, group_covariances, solve
from .orbit import ELEMENT_STEPS
from .shared_errors import SharedErrors, shared_covariance

__all__ = ["FrameDesign", "Observations", "build_and_solve", "assemble", "simulate_observations", "angles_jacobian_rotvec",
           "source_covariances", "shared_error_covariance", "photo_gains", "SOURCES"]

_I1, _I2 = np.eye(1), np.eye(2)


@dataclass
class FrameDesign:
    """Truth and a-priori knowledge of an adjustment problem (all in the local frame L, metres)."""

    f_mm: float
    pp_mm: tuple
    O_frames: np.ndarray              # (nf, 3, 3): each frame's O_j in L axes
    angles_true: np.ndarray           # (nf, 3) omega, phi, kappa, rad
    dt_s: np.ndarray                  # (nf,) exposure times from the reference epoch
    stations_true: np.ndarray         # (nf, 3) L
    points_true: np.ndarray           # (n, 3) L
    point_ids: list
    control: np.ndarray               # (n,) bool
    visible: list                     # [(frame, point)]
    sigma_image_mm: float
    sigma_pp_mm: float
    sigma_f_mm: float
    sigma_control_m: float
    angle_cov: np.ndarray             # (3 nf, 3 nf) prior covariance of all rotations
    orbit: object | None = None       # OrbitArc when the stations lie on one arc
    elements_true: np.ndarray | None = None
    elements_cov: np.ndarray | None = None
    station_cov: np.ndarray | None = None  # (3, 3) per-frame ephemeris prior without an orbit
    altimeter_sigma_m: float | None = None
    sphere_centre: np.ndarray | None = None
    sphere_radius_m: float = 0.0
    nadir_height_m: np.ndarray | None = None
    format_mm: tuple = (457.2, 228.6)
    meta: dict = field(default_factory=dict)
    #: (3, 3) mm^2 prior covariance of (x0, y0, f) when the calibration gives one (an in-flight calibration);
    #: None: diag(sigma_pp^2, sigma_pp^2, sigma_f^2)
    interior_cov_mm2: np.ndarray | None = None

    @property
    def n_frames(self):
        return len(self.dt_s)

    def interior_covariance(self) -> np.ndarray:
        """(3, 3) mm^2: the prior covariance of the camera constants (x0, y0, f) the adjustment books."""
        if self.interior_cov_mm2 is not None:
            return np.asarray(self.interior_cov_mm2, float)
        return np.diag([self.sigma_pp_mm**2, self.sigma_pp_mm**2, self.sigma_f_mm**2])

    def layout(self):
        """Slices of x1: interior (3), stations (6 or 3 nf), angles (3 nf)."""
        nf = self.n_frames
        n_st = 6 if self.orbit is not None else 3 * nf
        return slice(0, 3), slice(3, 3 + n_st), slice(3 + n_st, 3 + n_st + 3 * nf)


@dataclass
class Observations:
    photo_mm: np.ndarray          # (n_obs, 2) per visible (frame, point)
    interior_prior: np.ndarray    # (3,)
    station_prior: np.ndarray     # (6,) elements or (nf, 3) positions
    angle_prior: np.ndarray       # (nf, 3)
    control_prior: np.ndarray     # (n, 3) (rows of control points used)
    altimeter_m: np.ndarray | None = None
    #: (n_obs, 2, 2) mm^2: each photo coordinate pair's own covariance (measured points); None: the
    #: design's ``sigma_image_mm`` for all
    photo_cov_mm2: np.ndarray | None = None
    #: errors the photo observations share (adjust/shared_errors.py: the reseau's calibration, one cross's
    #: measurement), beyond ``photo_cov_mm2``'s own parts; None: independent observations
    shared: SharedErrors | None = None


def station_positions(design: FrameDesign, x1):
    _, st, _ = design.layout()
    if design.orbit is not None:
        return design.orbit.stations_local(x1[st], design.dt_s)
    return x1[st].reshape(-1, 3)


def _project(design: FrameDesign, x1, frames, pts):
    """Photo coordinates (n, 2) of points pts (n, 3) in frames (n,) for parameters x1."""
    ii, st, an = design.layout()
    x0, y0, f = x1[ii]
    S = station_positions(design, x1)
    ang = x1[an].reshape(-1, 3)
    out = np.empty((len(frames), 2))
    for j in np.unique(frames):
        sel = frames == j
        out[sel, 0], out[sel, 1], _ = collinearity_plate_mm(pts[sel], S[j], gopss_R(*ang[j]) @ design.O_frames[j],
                                                            x0, y0, f)
    return out


def _altitude(design: FrameDesign, x1):
    S = station_positions(design, x1)
    return np.linalg.norm(S - design.sphere_centre, axis=1) - design.sphere_radius_m - design.nadir_height_m


#: the error sources of :func:`simulate_observations`
SOURCES = ("image", "calibration", "orbit", "attitude", "control", "altimeter")


def simulate_observations(design: FrameDesign, rng: np.random.Generator, *, sources=SOURCES,
                          photo_cov_mm2=None) -> Observations:
    """Image observations and constraints: the truth plus their stated noise; only the ``sources`` named (of
    :data:`SOURCES`) err, the others are exact (GOPSS 3.4.2's single-model analysis switches them on one at a
    time). ``photo_cov_mm2`` (n_obs, 2, 2): each image point's own covariance (measured points), else the
    design's ``sigma_image_mm``."""
    unknown = set(sources) - set(SOURCES)
    if unknown:
        raise StellarframeInputError(f"unknown error sources {sorted(unknown)}; expected some of {', '.join(SOURCES)}")
    fr = np.array([v[0] for v in design.visible])
    pt = np.array([v[1] for v in design.visible])
    x1 = _truth_x1(design)
    photo = _project(design, x1, fr, design.points_true[pt])
    if "image" in sources:
        if photo_cov_mm2 is None:
            photo = photo + rng.normal(0, design.sigma_image_mm, (len(fr), 2))
        else:
            L = np.linalg.cholesky(np.asarray(photo_cov_mm2, float))
            photo = photo + np.einsum("nij,nj->ni", L, rng.standard_normal((len(fr), 2)))
    ip = np.array([design.pp_mm[0], design.pp_mm[1], design.f_mm])
    if "calibration" in sources:
        ip = (ip + rng.normal(0, 1, 3) * [design.sigma_pp_mm, design.sigma_pp_mm, design.sigma_f_mm]
              if design.interior_cov_mm2 is None else rng.multivariate_normal(ip, design.interior_cov_mm2))
    if design.orbit is not None:
        sp = rng.multivariate_normal(design.elements_true, design.elements_cov) if "orbit" in sources \
            else np.array(design.elements_true, float)
    else:
        sp = design.stations_true + (rng.multivariate_normal(np.zeros(3), design.station_cov, design.n_frames)
                                     if "orbit" in sources else 0.0)
    ap = design.angles_true + (rng.multivariate_normal(np.zeros(3 * design.n_frames), design.angle_cov).reshape(-1, 3)
                               if "attitude" in sources else 0.0)
    cp = design.points_true + (rng.normal(0, design.sigma_control_m, design.points_true.shape)
                               if "control" in sources else 0.0)
    alt = None
    if design.altimeter_sigma_m:
        alt = _altitude(design, x1) + (rng.normal(0, design.altimeter_sigma_m, design.n_frames)
                                       if "altimeter" in sources else 0.0)
    return Observations(photo, ip, sp, ap, cp, alt, photo_cov_mm2=photo_cov_mm2)


def _truth_x1(design: FrameDesign):
    st = design.elements_true if design.orbit is not None else design.stations_true.ravel()
    return np.concatenate([[design.pp_mm[0], design.pp_mm[1], design.f_mm], st, design.angles_true.ravel()])


def angles_jacobian_rotvec(angles) -> np.ndarray:
    """d(omega, phi, kappa) / d(theta) for a small rotation theta applied on the object side,
    R_j <- R_j exp([theta]x) (eq. 3.7); forward difference, 3 x 3."""
    R0 = gopss_R(*angles)
    J = np.zeros((3, 3))
    for k in range(3):
        th = np.zeros(3)
        th[k] = 1e-7
        Rp = R0 @ rotvec_matrix(th)
        J[:, k] = (gopss_angles(Rp, angles) - np.asarray(angles)) / 1e-7
    return J


def build_and_solve(design: FrameDesign, obs: Observations, *, dense: bool = False, covariance: bool = True) -> Solution:
    """The combined adjustment of one simulated (or real) set of observations."""
    parts = assemble(design, obs)
    sol = solve(parts["blocks"], parts["priors"], parts["x0"], parts["X0"], dense=dense, covariance=covariance,
                **parts["options"])
    if not covariance or obs.shared is None:
        return sol
    # the shared errors' cross terms (adjust/shared_errors.py): the estimate is the same, its covariance grows
    n1 = sol.x_global.size
    npts = sol.points.shape[0]
    C = _full_covariance(sol) + shared_error_covariance(design, obs, sol, parts)
    return dataclasses.replace(
        sol, cov_global=C[:n1, :n1],
        cov_points=np.array([C[n1 + 3 * p:n1 + 3 * p + 3, n1 + 3 * p:n1 + 3 * p + 3] for p in range(npts)]).reshape(npts, 3, 3),
        cov_global_points=np.stack([C[:n1, n1 + 3 * p:n1 + 3 * p + 3] for p in range(npts)], axis=1) if npts else None)


def _full_covariance(sol: Solution) -> np.ndarray:
    """The solution's covariance as one matrix (globals first, then each point's 3); the points' mutual terms,
    which the partitioned solution does not keep, are zero here (only the shared errors' term fills them)."""
    n1, npts = sol.x_global.size, sol.points.shape[0]
    C = np.zeros((n1 + 3 * npts, n1 + 3 * npts))
    C[:n1, :n1] = sol.cov_global
    for p in range(npts):
        s = slice(n1 + 3 * p, n1 + 3 * p + 3)
        C[s, s] = sol.cov_points[p]
        if sol.cov_global_points is not None:
            C[:n1, s] = sol.cov_global_points[:, p]
            C[s, :n1] = sol.cov_global_points[:, p].T
    return C


def shared_error_covariance(design: FrameDesign, obs: Observations, solution: Solution, parts: dict | None = None
                            ) -> np.ndarray:
    """What ``obs.shared`` adds to the adjustment's covariance (adjust/shared_errors.py), linearised at
    ``solution``: (n1 + 3 n_points, n1 + 3 n_points), globals first, a-priori units; zero without shared
    errors."""
    n1, npts = solution.x_global.size, solution.points.shape[0]
    n = n1 + 3 * npts
    if obs.shared is None:
        return np.zeros((n, n))
    Ninv, B, T = photo_gains(design, obs, solution, parts)
    return shared_covariance(Ninv, T, obs.shared)


def photo_gains(design: FrameDesign, obs: Observations, solution: Solution, parts: dict | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The photo observations' linear algebra at ``solution``: the full inverse normal matrix ``Ninv`` (n, n)
    without the shared errors' term (globals first, then each point's 3; a-priori units), each observation's
    design rows ``B`` (n_obs, 2, n) over all n parameters, and ``T = B' W`` (n_obs, n, 2), how its misclosure
    enters the normal equations (adjust/shared_errors.py)."""
    n1, npts = solution.x_global.size, solution.points.shape[0]
    n = n1 + 3 * npts
    parts = parts or assemble(design, obs)
    blocks, lin = parts["blocks"], parts["options"]["linearise"]
    n_obs = len(design.visible)
    if obs.shared is not None and len(obs.shared.loadings) != n_obs:
        raise StellarframeInputError(f"shared errors: {len(obs.shared.loadings)} loadings for {n_obs} photo observations")
    evals = lin([b.l_obs.copy() for b in blocks], solution.x_global, solution.points)
    B = np.zeros((n_obs, 2, n))
    T = np.zeros((n_obs, n, 2))
    for k in range(n_obs):
        _, A, B1, B2 = evals[k]
        W = np.linalg.inv(A @ blocks[k].cov_l @ A.T)
        p = blocks[k].point
        B[k, :, :n1] = B1
        B[k, :, n1 + 3 * p:n1 + 3 * p + 3] = B2
        T[k] = B[k].T @ W
    Ninv, _ = group_covariances(blocks, parts["priors"], solution.x_global, solution.points, {}, linearise=lin)
    return Ninv, B, T


def assemble(design: FrameDesign, obs: Observations) -> dict:
    """The condition blocks, priors, starting values and solver options of one adjustment (a dict
    with ``blocks``, ``priors``, ``x0``, ``X0``, ``options``): :func:`build_and_solve` solves it; tests
    change its priors."""
    fr = np.array([v[0] for v in design.visible])
    pt = np.array([v[1] for v in design.visible])
    if len(fr) == 0:
        raise StellarframeInputError("no image observations")
    n_pts = len(design.points_true)
    ii, st, an = design.layout()
    x0 = np.concatenate([obs.interior_prior, np.ravel(obs.station_prior), np.ravel(obs.angle_prior)])
    # initial ground points: control at their survey, others by intersecting their first two rays
    X0 = np.array(obs.control_prior, float).copy()
    X0[~design.control] = _intersect(design, x0, fr, pt, obs.photo_mm, n_pts)[~design.control]
    n1 = x0.size
    n_obs = len(fr)

    def alt_grad(x1):
        a0 = _altitude(design, x1)
        G = np.zeros((design.n_frames, n1))
        for k in range(st.start, st.stop):
            h = 1e-2 if design.orbit is None else ELEMENT_STEPS[k - st.start]
            xp_, xm_ = x1.copy(), x1.copy()
            xp_[k] += h
            xm_[k] -= h
            G[:, k] = -(_altitude(design, xp_) - _altitude(design, xm_)) / (2 * h)
        return a0, G

    def linearise(l_hats, x1, X):
        P = X[pt]
        base = _project(design, x1, fr, P)
        B1 = np.zeros((n_obs, 2, n1))
        for k in range(n1):
            if ii.start <= k < ii.stop:
                h = 1e-6
            elif st.start <= k < st.stop:
                h = ELEMENT_STEPS[k - st.start] if design.orbit is not None else 1e-2
            else:
                h = 1e-8
            xp, xm = x1.copy(), x1.copy()
            xp[k] += h
            xm[k] -= h
            B1[:, :, k] = -(_project(design, xp, fr, P) - _project(design, xm, fr, P)) / (2 * h)
        B2 = np.zeros((n_obs, 2, 3))
        for c in range(3):
            d = np.zeros(3)
            d[c] = 1e-2
            B2[:, :, c] = -(_project(design, x1, fr, P + d) - _project(design, x1, fr, P - d)) / 2e-2
        out = [(l_hats[k] - base[k], _I2, B1[k], B2[k]) for k in range(n_obs)]
        if obs.altimeter_m is not None:
            a0, G = alt_grad(x1)
            out += [(np.atleast_1d(l_hats[n_obs + j] - a0[j]), _I1, G[j:j + 1], None) for j in range(design.n_frames)]
        return out

    cov_img = np.broadcast_to(np.eye(2) * design.sigma_image_mm**2, (n_obs, 2, 2)) if obs.photo_cov_mm2 is None \
        else np.asarray(obs.photo_cov_mm2, float)
    blocks = [ConditionBlock(obs.photo_mm[k], cov_img[k], None, point=int(pt[k]),
                             name=f"{design.point_ids[pt[k]]} in frame {fr[k]}") for k in range(n_obs)]
    if obs.altimeter_m is not None:
        blocks += [ConditionBlock(np.atleast_1d(obs.altimeter_m[j]), np.eye(1) * design.altimeter_sigma_m**2, None,
                                  None, name=f"altimeter frame {j}") for j in range(design.n_frames)]
    priors = [Prior(obs.interior_prior, design.interior_covariance(),
                    np.arange(ii.start, ii.stop), name="camera calibration")]
    if design.orbit is not None:
        priors.append(Prior(np.asarray(obs.station_prior, float), design.elements_cov, np.arange(st.start, st.stop),
                            name="orbit elements"))
    else:
        for j in range(design.n_frames):
            priors.append(Prior(np.asarray(obs.station_prior)[j], design.station_cov,
                                np.arange(st.start + 3 * j, st.start + 3 * j + 3),
                                name=f"ephemeris frame {j}"))
    priors.append(Prior(np.ravel(obs.angle_prior), design.angle_cov, np.arange(an.start, an.stop), name="stellar attitude"))
    for i in np.where(design.control)[0]:
        priors.append(Prior(obs.control_prior[i], np.eye(3) * design.sigma_control_m**2, point=int(i),
                            name=f"control {design.point_ids[i]}"))
    # convergence: corrections below 1e-3 of these sizes (about 1/10 of a sigma: 0.1 um, 1 m, 0.6 m,
    # 0.02 arcsec), and 0.1 mm for ground points; the numeric Jacobians leave a floor ~1e-4 of them
    scale = np.ones(n1)
    scale[ii] = 1e-4
    if design.orbit is not None:
        scale[st] = [1.0, 1e-7, 1e-7, 1e-7, 1e-7, 1e-7]
    else:
        scale[st] = 1.0
    scale[an] = 1e-7
    return {"blocks": blocks, "priors": priors, "x0": x0, "X0": X0,
            "options": {"scale": scale, "linearise": linearise, "tol": 1e-3, "tol_points": 1e-4}}


def _source_of_prior(name: str) -> str:
    """Which of :data:`SOURCES` a prior of :func:`assemble` constrains (by its name there)."""
    if name == "camera calibration":
        return "calibration"
    if name == "orbit elements" or name.startswith("ephemeris"):
        return "orbit"
    if name == "stellar attitude":
        return "attitude"
    if name.startswith("control"):
        return "control"
    raise ValueError(f"prior {name!r} has no error source")


def source_covariances(design: FrameDesign, obs: Observations, solution: Solution) -> dict:
    """Each error source's share of the adjustment's covariance (adjust/gauss_helmert.py ``group_covariances``,
    linearised at ``solution``): per source of :data:`SOURCES` that the adjustment holds, ``(cov_global (n1,
    n1), cov_points (n_points, 3, 3), cov_all (n1 + 3 n_points, n1 + 3 n_points))`` (the last with every cross
    term: globals first, then each point's 3), a-priori units. The shares add up to the solution's covariance; each
    is what that source alone contributes at the whole adjustment's weights (GOPSS 3.4.2's single-model
    analysis)."""
    parts = assemble(design, obs)
    n_obs = len(design.visible)
    src_b = ["image"] * n_obs + ["altimeter"] * (len(parts["blocks"]) - n_obs)
    src_p = [_source_of_prior(p.name) for p in parts["priors"]]
    groups = {s: ([i for i, b in enumerate(src_b) if b == s], [i for i, q in enumerate(src_p) if q == s])
              for s in SOURCES if s in src_b or s in src_p}
    _, shares = group_covariances(parts["blocks"], parts["priors"], solution.x_global, solution.points, groups,
                                  linearise=parts["options"]["linearise"])
    if obs.shared is not None:  # the shared errors are the photo coordinates' (their cross terms)
        shares["image"] = shares["image"] + shared_error_covariance(design, obs, solution, parts)
    n1 = solution.x_global.size
    npts = solution.points.shape[0]
    out = {}
    for s, C in shares.items():
        pts = np.array([C[n1 + 3 * p:n1 + 3 * p + 3, n1 + 3 * p:n1 + 3 * p + 3] for p in range(npts)]).reshape(npts, 3, 3)
        out[s] = (C[:n1, :n1], pts, C)
    return out


def _intersect(design, x1, fr, pt, photo, n_pts):
    """Initial ground points: least-squares intersection of each point's rays."""
    ii, st, an = design.layout()
    x0, y0, f = x1[ii]
    S = station_positions(design, x1)
    ang = x1[an].reshape(-1, 3)
    out = np.zeros((n_pts, 3))
    for p in range(n_pts):
        A = np.zeros((3, 3))
        b = np.zeros(3)
        sel = np.where(pt == p)[0]
        for k in sel:
            j = fr[k]
            M = gopss_R(*ang[j]) @ design.O_frames[j]
            d = M.T @ np.array([photo[k, 0] - x0, photo[k, 1] - y0, -f])
            d /= np.linalg.norm(d)
            P = np.eye(3) - np.outer(d, d)
            A += P
            b += P @ S[j]
        if len(sel) < 2:
            # one ray or none: no intersection; the solver reports the point as undetermined unless a constraint
            # holds it. One ray: a point on it at the camera's height (in front of the camera, so that its
            # projection is finite)
            if len(sel):
                S1 = S[fr[sel[0]]]
                out[p] = S1 + d * (np.linalg.norm(S1 - design.sphere_centre) - design.sphere_radius_m)
            else:
                out[p] = 0.0
            continue
        out[p] = np.linalg.solve(A, b)
    return out
