"""Lens distortion: OpenCV's model (DESIGN.md), forward and inverse, vectorised numpy.

Coefficients in OpenCV's order (k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tau_x, tau_y)
act on normalised coordinates (x', y') = (X/Z, Y/Z) of the canonical camera frame; see the
OpenCV ``calib3d`` documentation ("Detailed description", rational + thin prism + tilted model).
``cv2.projectPoints`` is the test oracle for :func:`distort`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["COEFF_NAMES", "distort", "undistort", "tilt_matrix", "UndistortionError"]

COEFF_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4", "tau_x", "tau_y")


class UndistortionError(ArithmeticError):
    """The iterative inverse of the distortion did not converge (the model folds over)."""


def tilt_matrix(tau_x: float, tau_y: float) -> np.ndarray:
    """OpenCV's ``computeTiltProjectionMatrix`` (Scheimpflug sensor tilt), shape (3, 3)."""
    cx, sx = np.cos(tau_x), np.sin(tau_x)
    cy, sy = np.cos(tau_y), np.sin(tau_y)
    rot_x = np.array([[1, 0, 0], [0, cx, sx], [0, -sx, cx]], float)
    rot_y = np.array([[cy, 0, -sy], [0, 1, 0], [sy, 0, cy]], float)
    rot_xy = rot_y @ rot_x
    proj_z = np.array([[rot_xy[2, 2], 0, -rot_xy[0, 2]], [0, rot_xy[2, 2], -rot_xy[1, 2]], [0, 0, 1]], float)
    return proj_z @ rot_xy


def _coeffs(dist) -> np.ndarray:
    d = np.zeros(14)
    dist = np.asarray(dist, float).ravel()
    if dist.size > 14:
        raise ValueError(f"at most 14 distortion coefficients, got {dist.size}")
    d[: dist.size] = dist
    return d


def distort(xn, yn, dist) -> tuple[np.ndarray, np.ndarray]:
    """Apply the distortion to normalised coordinates.

    Parameters
    ----------
    xn, yn : array_like, shape (N,)
        Ideal normalised coordinates X/Z, Y/Z (canonical frame).
    dist : array_like, shape (<= 14,)
        Coefficients in OpenCV's order (:data:`COEFF_NAMES`).

    Returns
    -------
    xd, yd : ndarray, shape (N,)
        Distorted normalised coordinates; pixel u = fx xd + cx, v = fy yd + cy.
    """
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tx, ty = _coeffs(dist)
    x = np.asarray(xn, float)
    y = np.asarray(yn, float)
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
    if tx != 0.0 or ty != 0.0:
        T = tilt_matrix(tx, ty)
        w = T[2, 0] * xd + T[2, 1] * yd + T[2, 2]
        xt = (T[0, 0] * xd + T[0, 1] * yd + T[0, 2]) / w
        yt = (T[1, 0] * xd + T[1, 1] * yd + T[1, 2]) / w
        xd, yd = xt, yt
    return xd, yd


def undistort(xd, yd, dist, *, tol: float = 1e-13, max_iter: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Invert :func:`distort` by Newton's method with a central-difference Jacobian.

    Parameters
    ----------
    xd, yd : array_like, shape (N,)
        Distorted normalised coordinates.
    dist : array_like
        Coefficients in OpenCV's order.
    tol : float
        Convergence test on the normalised residual |distort(x) - xd| (1e-13 is ~1e-10 px at
        f = 1000 px).
    max_iter : int
        Newton iterations before :class:`UndistortionError` is raised.

    Returns
    -------
    xn, yn : ndarray, shape (N,)
        Ideal normalised coordinates.
    """
    xd = np.atleast_1d(np.asarray(xd, float))
    yd = np.atleast_1d(np.asarray(yd, float))
    if not np.any(_coeffs(dist)):
        return xd.copy(), yd.copy()
    x, y = xd.copy(), yd.copy()
    h = 1e-6
    for _ in range(max_iter):
        fx, fy = distort(x, y, dist)
        rx, ry = fx - xd, fy - yd
        ax, ay = distort(x + h, y, dist)
        bx, by = distort(x - h, y, dist)
        cx_, cy_ = distort(x, y + h, dist)
        dx_, dy_ = distort(x, y - h, dist)
        j11 = (ax - bx) / (2 * h)
        j21 = (ay - by) / (2 * h)
        j12 = (cx_ - dx_) / (2 * h)
        j22 = (cy_ - dy_) / (2 * h)
        det = j11 * j22 - j12 * j21
        if np.max(np.hypot(rx, ry), initial=0.0) < tol:
            # A solution on the far side of a fold (det <= 0) is not the lens's image: the model
            # is not invertible there (a real lens maps the field one-to-one, det > 0).
            # (the branch reached through a point reflection, radial factor < 0, is not either)
            folded = ~(det > 0) | (x * xd + y * yd < 0)
            if np.any(folded):
                raise UndistortionError(
                    f"the distortion model folds over at {int(folded.sum())} point(s) (Jacobian determinant "
                    "<= 0): the coefficients are not invertible over this field")
            return x, y
        bad = ~(np.abs(det) > 1e-12)
        if np.any(bad):
            raise UndistortionError(
                f"the distortion model folds over (Jacobian determinant ~0) at {int(bad.sum())} point(s); "
                "the coefficients are not invertible over this field")
        x = x - (j22 * rx - j12 * ry) / det
        y = y - (-j21 * rx + j11 * ry) / det
    raise UndistortionError(f"undistortion did not converge in {max_iter} Newton iterations "
                            f"(max residual {np.max(np.hypot(rx, ry)):.3g} in normalised units)")
