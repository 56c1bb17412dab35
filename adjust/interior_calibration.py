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
The weather's errors move the stars' apparent directions, not the interior orientation: pressure and
temperature are weighted unknowns too (in units of their sigmas, constrained to the calibrated values), their
derivatives the refraction correction's by central differences over one sigma (:func:`weather_jacobian_mm`), so
their refraction pattern (the field's differential refraction scaled by a few per cent) is in the covariance and
in the chi-square test's model; their share of the covariance is ``cov_euler_calibration_rad2``.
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
           "attitude_with_calibration", "weather_jacobian_mm", "EXACT_PRIOR_MM", "InFlightCalibration", "calibrate_in_flight"]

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


#: a principal-distance or principal-point prior of zero (a perfect calibration of that parameter) is
#: held at this sigma instead (mm, 1 nm): it fixes the parameter; 1e-9 mm made the normal matrix singular
EXACT_PRIOR_MM = 1e-6
#: a k1 or k2 prior of zero is held at this sigma (the in-flight calibration's floor, calibrate_in_flight)
EXACT_DISTORTION_PRIOR = 1e-12


def weather_jacobian_mm(scene: Scene, stars: StarSet, R_cam_from_icrs, which) -> np.ndarray:
    """(n, 2, k) d(model x, y) / d(q_j) of the stars in Qian's film frame at the attitude given, for the weather
    parameters ``which`` (indices into :data:`CALIBRATION_PARAMETERS`: 5 pressure, 6 temperature) in units of
    their calibration sigma (q_j = error / sigma_j): central differences of the refraction correction over one
    sigma either way (ERFA ``refco`` through the forward model's apparent places), mm."""
    sig = calibration_sigmas(scene)
    f_mm = scene.camera.focal_length_mm
    R = np.asarray(R_cam_from_icrs, float)
    cols = []
    for j in which:
        step = np.zeros(sig.size)
        step[j] = sig[j]
        ends = []
        for sc in (with_interior(scene, step), with_interior(scene, -step)):
            X = ForwardModel(sc).apparent(stars) @ R.T
            ends.append(np.stack([f_mm * X[:, 0] / X[:, 2], f_mm * X[:, 1] / X[:, 2]], 1))
        cols.append((ends[0] - ends[1]) / 2.0)
    return np.stack(cols, axis=2)


def attitude_with_calibration(scene: Scene, u, v, cov_px2, stars: StarSet, R0=None,
                              common_shift_sigma_px=None) -> AttitudeSolution:
    """The attitude from identified stars with the team's camera ``scene`` (already the calibrated one,
    :func:`calibrated_scene`), its covariance and its chi-square carrying the calibration's errors: f, x0, y0,
    k1, k2 and a ground site's pressure and temperature adjusted as weighted unknowns (the weather's share of
    the covariance also in ``cov_euler_calibration_rad2``).

    ``common_shift_sigma_px`` (u, v): the sigma of an error every centroid shares (the PSF calibration's zero,
    measure/epsf_exposure_groups.py). A common shift of the measured pixels is a shift of the principal point
    through the same undistortion, so it joins the principal point's prior variance (u along film x, v along y)."""
    sig = calibration_sigmas(scene).copy()
    if common_shift_sigma_px is not None:
        pitch_um = scene.camera.pixel_pitch_um
        sig[1] = float(np.hypot(sig[1], float(common_shift_sigma_px[0]) * pitch_um))
        sig[2] = float(np.hypot(sig[2], float(common_shift_sigma_px[1]) * pitch_um))
    fm = ForwardModel(scene)
    if not sig.any():
        return attitude_from_pixels(fm, u, v, cov_px2, stars, R0=R0)
    # a zero sigma holds its parameter: f, x0, y0 at 1 nm, k1 or k2 at 1e-12 (far below any effect, and the normal
    # matrix stays regular); with no interior sigma at all, none of them is adjusted
    interior = sig[:5].any()
    prior = tuple(max(s * 1e-3, EXACT_PRIOR_MM) for s in sig[:3]) if interior else None
    dist = tuple(max(float(s), EXACT_DISTORTION_PRIOR) for s in sig[3:5]) if sig[3:5].any() else None
    weather = 5 + np.nonzero(sig[5:])[0]
    if not weather.size:
        return attitude_from_pixels(fm, u, v, cov_px2, stars, R0=R0, calibration_prior_mm=prior, distortion_prior=dist)
    R_start = fm.R_cam_from_icrs if R0 is None else np.asarray(R0, float)
    return attitude_from_pixels(fm, u, v, cov_px2, stars, R0=R0, calibration_prior_mm=prior, distortion_prior=dist,
                                direction_jacobian_mm=weather_jacobian_mm(scene, stars, R_start, weather),
                                direction_prior=(1.0,) * weather.size)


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
