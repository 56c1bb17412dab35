"""Lens distortion: OpenCV's model (docs/conventions.md), forward and inverse, vectorised numpy.

Coefficients in OpenCV's order (k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tau_x, tau_y)
act on normalised coordinates (x', y') = (X/Z, Y/Z) of the canonical camera frame; see the
OpenCV ``calib3d`` documentation ("Detailed description", rational + thin prism + tilted model).
``cv2.projectPoints`` is the test oracle for :func:`distort`.
"""

from __future__ import annotations

import numpy as np

from .kernels import distort_xy, tilt_coefficients

__all__ = ["COEFF_NAMES", "distort", "undistort", "tilt_matrix", "UndistortionError"]

COEFF_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4", "tau_x", "tau_y")


class UndistortionError(ArithmeticError):
    """The iterative inverse of the distortion did not converge (the model folds over)."""


def tilt_matrix(tau_x: float, tau_y: float) -> np.ndarray:
    """OpenCV's ``computeTiltProjectionMatrix`` (Scheimpflug sensor tilt), shape (3, 3)."""
    return np.array(tilt_coefficients(tau_x, tau_y)).reshape(3, 3)


def _coeffs(dist) -> tuple:
    d = np.zeros(14)
    dist = np.asarray(dist, float).ravel()
    if dist.size > 14:
        raise ValueError(f"at most 14 distortion coefficients, got {dist.size}")
    d[: dist.size] = dist
    return tuple(float(c) for c in d)


def distort(xn, yn, dist) -> tuple[np.ndarray, np.ndarray]:
    """Apply the distortion to normalised coordinates (:func:`.kernels.distort_xy`).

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
    return distort_xy(np.asarray(xn, float), np.asarray(yn, float), _coeffs(dist))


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
