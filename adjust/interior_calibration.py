"""The stellar camera team's calibrated parameters: values that carry errors, and their effect on the
attitude's covariance (docs/architecture.md "Knowledge boundary").

A calibration delivers the principal distance, the principal point and the radial distortion with their
covariance (``[calibration]``, 1 sigma each, independent); a ground site's barometer and thermometer give
the pressure and temperature the refraction correction uses (ERFA ``refco``), with theirs. The velocity
that aberration needs is not among them: an orbit's ephemeris gives it to ~1 m/s (0.7 mas of aberration)
and the Earth's to mm/s, far below any centroid's error. The team works with the calibrated values,
which differ from the camera's true ones by one draw of those errors: drawn **per trial** from the scene
seed's own stream (scenes/streams.py ``interior_calibration``), so that a campaign's scatter spans the calibration's
errors as its predicted covariance does (an ensemble of calibrated cameras; a per-campaign draw would be a
fixed bias that a sigma-ratio test cannot see).

The principal distance, the principal point and the radial distortion k1, k2 enter the adjustment as
weighted unknowns (``solve_attitude(self_calibrate=True)``: constrained to the calibrated values with the
calibration's sigmas, their derivatives ``ForwardModel.interior_jacobian``), so the attitude's covariance and
the global chi-square test both carry their errors: a k1 error leaves a radial pattern in the residuals that
the attitude cannot take up, and with k1 only propagated (``G Sigma G^T`` after the fit) that pattern was
outside the test's model, which then rejected correctly calibrated frames (tests/adjust/
test_interior_calibration.py: 88 % of 400 frames at a pattern of 2.4 times the centroid noise, 4.5 % now).
The weather's errors move the stars' apparent directions, not the interior orientation: they reach the
attitude's covariance as ``G Sigma G^T``, G the attitude's sensitivity to pressure and temperature by central
differences of the whole adjustment (one sigma either way), in ``cov_euler_calibration_rad2``; their
refraction pattern (the field's differential refraction scaled by a few per cent) is not in the chi-square
test's model.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from stellarframe.scenes.catalog import StarSet
from stellarframe.scenes.forward import ForwardModel
from stellarframe.scenes.model import Scene
from stellarframe.scenes.streams import stream

from .attitude import AttitudeSolution, attitude_from_pixels

__all__ = ["CALIBRATION_PARAMETERS", "calibration_sigmas", "with_interior", "calibrated_scene",
           "attitude_with_calibration", "EXACT_PRIOR_MM", "InFlightCalibration", "calibrate_in_flight"]

#: the calibrated parameters, in order: principal distance (um), principal point x0, y0 (um), k1, k2, the
#: site's pressure (hPa) and temperature (C); new ones go at the end (a trial's draws keep their order)
CALIBRATION_PARAMETERS = ("focal_um", "x0_um", "y0_um", "k1", "k2", "pressure_hpa", "temperature_c")


def calibration_sigmas(scene: Scene) -> np.ndarray:
    """(7,) the calibration's 1-sigma errors, in the order of :data:`CALIBRATION_PARAMETERS`."""
    c = scene.calibration
    return np.array([c.sigma_focal_um, c.sigma_principal_point_um, c.sigma_principal_point_um, c.sigma_k1, c.sigma_k2,
                     c.sigma_pressure_hpa, c.sigma_temperature_c])


def with_interior(scene: Scene, delta) -> Scene:
    """The scene with its calibrated parameters moved by ``delta`` (7,) (units of CALIBRATION_PARAMETERS)."""
    d = np.asarray(delta, float)
    a = scene.atmosphere
    if d[5] or d[6]:
        scene = dataclasses.replace(scene, atmosphere=dataclasses.replace(
            a, pressure_hpa=max(a.pressure_hpa + d[5], 0.0), temperature_c=a.temperature_c + d[6]))
    cam = scene.camera
    dist = dataclasses.replace(cam.distortion, k1=cam.distortion.k1 + d[3], k2=cam.distortion.k2 + d[4])
    cam = dataclasses.replace(cam, focal_length_mm=cam.focal_length_mm + d[0] * 1e-3,
                              principal_point_mm=(cam.principal_point_mm[0] + d[1] * 1e-3,
                                                  cam.principal_point_mm[1] + d[2] * 1e-3), distortion=dist)
    return dataclasses.replace(scene, camera=cam)


def calibrated_scene(scene: Scene) -> Scene:
    """The scene as the team's calibration gives it: its calibrated parameters moved by one draw of the
    calibration's errors (the scene itself when they are zero, or when ``calibration.values = "given"``: the
    scene's values are then the team's own, as for a real frame)."""
    sig = calibration_sigmas(scene)
    if not sig.any() or scene.calibration.values == "given":
        return scene
    rng = stream(scene.scene.seed, "interior_calibration")
    return with_interior(scene, rng.standard_normal(sig.size) * sig)


def _angles(sol: AttitudeSolution) -> np.ndarray:
    return np.array([sol.ra_rad, sol.dec_rad, sol.swing_rad])


#: a principal-distance or principal-point prior of zero (a perfect calibration of that parameter) is
#: held at this sigma instead (mm, 1 nm): it fixes the parameter; 1e-9 mm made the normal matrix singular
EXACT_PRIOR_MM = 1e-6
#: a k1 or k2 prior of zero is held at this sigma (the in-flight calibration's floor, calibrate_in_flight)
EXACT_DISTORTION_PRIOR = 1e-12


def attitude_with_calibration(scene: Scene, u, v, cov_px2, stars: StarSet, R0=None) -> AttitudeSolution:
    """The attitude from identified stars with the team's camera ``scene`` (already the calibrated one,
    :func:`calibrated_scene`), its covariance and its chi-square carrying the interior calibration's errors
    (f, x0, y0, k1, k2 adjusted as weighted unknowns), its covariance the weather's too (that part also in
    ``cov_euler_calibration_rad2``)."""
    sig = calibration_sigmas(scene)
    if not sig.any():
        return attitude_from_pixels(ForwardModel(scene), u, v, cov_px2, stars, R0=R0)
    interior = sig[:5].any()
    prior = tuple(max(s * 1e-3, EXACT_PRIOR_MM) for s in sig[:3]) if interior else None
    # a zero sigma of k1 or k2 holds it (as a zero f or principal-point sigma does): 1e-12 is far below any
    # coefficient's effect and keeps the normal matrix regular
    dist = tuple(max(float(s), EXACT_DISTORTION_PRIOR) for s in sig[3:5]) if sig[3:5].any() else None

    def solve(sc, uu, vv, cc, ss, r0):
        return attitude_from_pixels(ForwardModel(sc), uu, vv, cc, ss, R0=r0, calibration_prior_mm=prior,
                                    distortion_prior=dist)

    sol = solve(scene, u, v, cov_px2, stars, R0)
    if not sig[5:].any():
        return sol
    u, v, cov = np.asarray(u, float)[sol.used], np.asarray(v, float)[sol.used], np.asarray(cov_px2, float)[sol.used]
    used = stars.take(sol.used)
    G = np.zeros((3, sig.size))
    for j in 5 + np.nonzero(sig[5:])[0]:
        step = np.zeros(sig.size)
        step[j] = sig[j]
        hi = solve(with_interior(scene, step), u, v, cov, used, sol.R_cam_from_icrs)
        lo = solve(with_interior(scene, -step), u, v, cov, used, sol.R_cam_from_icrs)
        d = _angles(hi) - _angles(lo)
        d[0] = (d[0] + np.pi) % (2 * np.pi) - np.pi
        G[:, j] = d / (2 * sig[j])
    C = G @ np.diag(sig**2) @ G.T
    return dataclasses.replace(sol, cov_euler_rad2=sol.cov_euler_rad2 + C,
                               cov_euler_apriori_rad2=sol.cov_euler_apriori_rad2 + C, cov_euler_calibration_rad2=C)


@dataclasses.dataclass(frozen=True)
class InFlightCalibration:
    """A camera's interior orientation recovered from a star field (GOPSS 3.2.3): the solution (attitude and
    calibration with covariance), the camera scene with the recovered values, and the recovered values'
    covariance (5, 5) in the units of CALIBRATION_PARAMETERS[:5] (um, um, um, 1, 1; y0 up, as the scene's)."""

    solution: AttitudeSolution
    scene: Scene
    covariance: np.ndarray


def calibrate_in_flight(scene: Scene, u, v, cov_px2, stars: StarSet, R0=None) -> InFlightCalibration:
    """Recover principal distance, principal point and k1, k2 from identified stars of one frame, starting
    from the camera's pre-flight values in ``scene`` with the pre-flight calibration's sigmas
    (``[calibration]``; a zero sigma holds that value) as weighted constraints.

    Every parameter moves the measured coordinates through the undistortion
    (``ForwardModel.interior_jacobian``), so the recovered values and their covariance are the adjustment's
    (Qian's collinearity with the interior orientation unknown); the attitude comes with them. The catalogue's
    errors are in the weights (:func:`~.attitude.attitude_from_pixels`); a ground site's weather errors
    (``sigma_pressure_hpa``, ``sigma_temperature_c``) are not propagated here."""
    sig = calibration_sigmas(scene)
    prior = tuple(max(s_ * 1e-3, EXACT_PRIOR_MM) for s_ in sig[:3])
    dist_prior = tuple(max(float(s_), EXACT_DISTORTION_PRIOR) for s_ in sig[3:5])
    sol = attitude_from_pixels(ForwardModel(scene), u, v, cov_px2, stars, R0=R0, calibration_prior_mm=prior,
                               distortion_prior=dist_prior)
    c = sol.calibration
    # the adjustment's x0, y0 are offsets along Qian's x (right) and y (down); the scene's y0 is up
    delta = np.array([(c["f_mm"] - scene.camera.focal_length_mm) * 1e3, c["x0_mm"] * 1e3, -c["y0_mm"] * 1e3,
                      c["dk1"], c["dk2"], 0.0, 0.0])
    T = np.diag([1e3, 1e3, -1e3, 1.0, 1.0])
    return InFlightCalibration(sol, with_interior(scene, delta), T @ np.asarray(c["covariance"]) @ T.T)
