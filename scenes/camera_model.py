"""The one camera interface that the stellar camera and the terrain frame camera both implement.

Render, measure and adjust ask a camera four things (docs/architecture.md "The camera interface"):

- ``project(points)``: world points to pixels — apparent unit directions in ICRS axes (stellar,
  :class:`~stellarframe.scenes.forward.ForwardModel`) or ground points in the frame's local axes, metres
  (terrain, :class:`~stellarframe.scenes.frame_camera.FrameCamera`);
- ``rays(u_px, v_px)``: pixels to rays (origins and unit directions) in the same world axes;
- ``ideal_from_pixel(u_px, v_px, cov_px2)``: pixels to the ideal focal-plane coordinates of the seed's
  collinearity equations (Qian's (x, y) for the stellar camera, GOPSS's plate (x, y) for the terrain
  camera), mm, with the pixel covariance carried through the model's Jacobian;
- ``jacobian(points)``: d(u, v) / d(point), the observation Jacobian, (N, 2, 3).

``tests/scenes/test_camera_contract.py`` runs both kinds through the same checks: rays(project(x))
passes through x, the Jacobian against central differences, the covariance against Monte Carlo.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["CameraModel", "complex_step_jacobian_2x2"]


@runtime_checkable
class CameraModel(Protocol):
    """A camera model: world points <-> pixels, ideal coordinates with covariance, the Jacobian."""

    def project(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World points (N, 3) -> u, v (OpenCV pixels, (N,)) and a mask of points the camera sees."""
        ...

    def rays(self, u_px, v_px) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N,) -> ray origins (N, 3) and unit directions (N, 3), world axes."""
        ...

    def ideal_from_pixel(self, u_px, v_px, cov_px2=None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Pixels (N,) [and their covariance (N, 2, 2), px^2] -> ideal x, y (mm) [and covariance, mm^2]."""
        ...

    def jacobian(self, points) -> np.ndarray:
        """d(u, v) / d(point) at world points (N, 3): (N, 2, 3), px per world unit."""
        ...


def complex_step_jacobian_2x2(fn, x, y, h: float = 1e-20) -> np.ndarray:
    """Jacobian (N, 2, 2) of a map (x, y) -> (fx, fy) written with analytic operations only, by the
    complex step: f(x + i h) = f(x) + i h f'(x) + O(h^2), so Im f / h is the derivative to machine
    precision with no subtraction error (Squire & Trapp 1998). Used for the OpenCV distortion
    polynomial, whose analytic derivative over 14 coefficients nobody should write by hand."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    J = np.empty(x.shape + (2, 2))
    fx, fy = fn(x + 1j * h, y + 0j)
    J[..., 0, 0], J[..., 1, 0] = np.imag(fx) / h, np.imag(fy) / h
    fx, fy = fn(x + 0j, y + 1j * h)
    J[..., 0, 1], J[..., 1, 1] = np.imag(fx) / h, np.imag(fy) / h
    return J
