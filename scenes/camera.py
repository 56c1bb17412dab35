"""Interior orientation: pixels, film millimetres and normalised camera coordinates.

Pixels (u, v) = (column, row), (0, 0) the centre of the top-left pixel (OpenCV). The principal
point ``(x0, y0)`` is given in film millimetres from the format centre, so
``cx = (W - 1)/2 + x0/pitch`` and ``cy = (H - 1)/2 - y0/pitch``. Film coordinates (docs/conventions.md):
``x = (u - cx) pitch``, ``y = -(v - cy) pitch`` (x right, y up, origin at the principal point).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .distortion import distort, undistort
from .model import Camera

__all__ = ["Intrinsics"]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole + OpenCV distortion camera.

    Attributes
    ----------
    focal_length_mm, pixel_pitch_mm : float
    width_px, height_px : int
    cx, cy : float
        Principal point, OpenCV pixels.
    dist : tuple of 14 floats
        OpenCV coefficients (all zero when the distortion effect is off).
    """

    focal_length_mm: float
    pixel_pitch_mm: float
    width_px: int
    height_px: int
    cx: float
    cy: float
    dist: tuple

    @classmethod
    def from_camera(cls, camera: Camera, *, distortion: bool = True) -> "Intrinsics":
        pitch_mm = camera.pixel_pitch_um * 1e-3
        x0, y0 = camera.principal_point_mm
        dist = camera.distortion.coefficients() if distortion else (0.0,) * 14
        return cls(camera.focal_length_mm, pitch_mm, camera.width_px, camera.height_px,
                   (camera.width_px - 1) / 2 + x0 / pitch_mm, (camera.height_px - 1) / 2 - y0 / pitch_mm,
                   tuple(float(c) for c in dist))

    @property
    def f_px(self) -> float:
        """Focal length in pixels (fx = fy: square pixels)."""
        return self.focal_length_mm / self.pixel_pitch_mm

    @property
    def K(self) -> np.ndarray:
        """OpenCV camera matrix, (3, 3)."""
        return np.array([[self.f_px, 0, self.cx], [0, self.f_px, self.cy], [0, 0, 1.0]])

    def project(self, X_cam) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Canonical-frame vectors (N, 3) -> pixels u, v and a mask of points in front (Z > 0)."""
        X = np.atleast_2d(np.asarray(X_cam, float))
        front = X[:, 2] > 0
        Z = np.where(front, X[:, 2], 1.0)
        xd, yd = distort(X[:, 0] / Z, X[:, 1] / Z, self.dist)
        return self.f_px * xd + self.cx, self.f_px * yd + self.cy, front

    def rays(self, u, v) -> np.ndarray:
        """Pixels -> unit rays in the canonical camera frame, (N, 3) (iterative undistortion)."""
        xd = (np.asarray(u, float) - self.cx) / self.f_px
        yd = (np.asarray(v, float) - self.cy) / self.f_px
        xn, yn = undistort(xd, yd, self.dist)
        r = np.stack([xn, yn, np.ones_like(xn)], -1)
        return r / np.linalg.norm(r, axis=-1, keepdims=True)

    def pixel_to_film_mm(self, u, v) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV pixels -> film coordinates x (right), y (up), mm, from the principal point."""
        return (np.asarray(u, float) - self.cx) * self.pixel_pitch_mm, -(np.asarray(v, float) - self.cy) * self.pixel_pitch_mm

    def film_mm_to_pixel(self, x_mm, y_mm) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(x_mm, float) / self.pixel_pitch_mm + self.cx, -np.asarray(y_mm, float) / self.pixel_pitch_mm + self.cy

    def inside(self, u, v, margin_px: float = 0.0) -> np.ndarray:
        """Mask of pixel positions inside the format (pixel edges at -0.5 and W - 0.5)."""
        u = np.asarray(u)
        v = np.asarray(v)
        return ((u >= -0.5 + margin_px) & (u <= self.width_px - 0.5 - margin_px)
                & (v >= -0.5 + margin_px) & (v <= self.height_px - 0.5 - margin_px))

    def half_diagonal_rad(self) -> float:
        """Largest angle from the axis to a corner of the format (with distortion ignored)."""
        corners_u = np.array([-0.5, self.width_px - 0.5])
        corners_v = np.array([-0.5, self.height_px - 0.5])
        du = np.max(np.abs(corners_u - self.cx))
        dv = np.max(np.abs(corners_v - self.cy))
        return float(np.arctan(np.hypot(du, dv) / self.f_px))
