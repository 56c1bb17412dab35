"""The forward model's per-point formulas, written once for NumPy and for Dr.Jit.

Every function here takes its array module as ``xp`` (``numpy``, or
:class:`stellarframe.render.drjit_arrays.DrJitArrays` for the Mitsuba sensors) and works on vector
components (x, y, z) with Python floats as parameters, so the renderer of record and the analytic
truth evaluate the same expression (the tests compare them to 1e-4 px in float32).

- :func:`aberrate_xyz` — relativistic stellar aberration, ERFA ``eraAb``'s formula.
- :func:`refract_xyz` — refraction towards the zenith, ERFA ``eraAtioq``'s inversion of
  A tan z + B tan^3 z.
- :func:`distort_xy` — OpenCV's distortion model (rational, thin prism, tilt).
"""

from __future__ import annotations

import math

__all__ = ["lift", "aberrate_xyz", "lorentz_aberrate_xyz", "refract_xyz", "distort_xy", "undistort_xy",
           "tilt_coefficients"]

# ERFA's guards in eraAtioq (the formula is used down to ~3 deg elevation)
CELMIN = 1e-6
SELMIN = 0.05


def aberrate_xyz(px, py, pz, v_c: tuple, w2, xp, bm1=None):
    """Aberrate unit vectors (px, py, pz) for an observer velocity ``v_c`` (units of c).

    ``w2`` is SRS / s (Sun's Schwarzschild radius over the Sun-observer distance, both au);
    ``bm1 = sqrt(1 - v^2)`` (computed from ``v_c`` when not given). The parameters may be Python
    floats or (opaque) Dr.Jit scalars.
    """
    vx, vy, vz = v_c
    if bm1 is None:
        bm1 = math.sqrt(1.0 - float(vx * vx + vy * vy + vz * vz))
    pdv = px * vx + py * vy + pz * vz
    w1 = 1.0 + pdv / (1.0 + bm1)
    qx = px * bm1 + w1 * vx + w2 * (vx - pdv * px)
    qy = py * bm1 + w1 * vy + w2 * (vy - pdv * py)
    qz = pz * bm1 + w1 * vz + w2 * (vz - pdv * pz)
    n = xp.sqrt(qx * qx + qy * qy + qz * qz)
    return qx / n, qy / n, qz / n


def lift(xp):
    """The function that makes a kernel's Python-float constants parameters of ``xp``'s kernels: Dr.Jit's
    opaque variables (render/drjit_arrays.py ``DrJitArrays.opaque``), the float itself for NumPy."""
    return getattr(xp, "opaque", float)


def lorentz_aberrate_xyz(px, py, pz, beta: tuple, xp):
    """Exact special-relativistic aberration of unit source directions for an observer moving at
    ``beta`` (units of c) in the frame where the directions are given.

    ``n' = (n / gamma + beta + gamma / (gamma + 1) (n . beta) beta) / (1 + n . beta)``: the Lorentz
    boost of the photon's momentum. Unlike :func:`aberrate_xyz` (ERFA's eraAb, second order) it has
    an exact inverse, the same call with ``-beta``, which the terrain sensor uses to map pixels
    back to rays (no gravitational term: the terrain is seen from 300 km).
    """
    bx, by, bz = (float(b) for b in beta)
    b2 = bx * bx + by * by + bz * bz
    gamma = 1.0 / math.sqrt(1.0 - b2)
    g = gamma / (gamma + 1.0)
    c = lift(xp)
    bx, by, bz, gamma, g = c(bx), c(by), c(bz), c(gamma), c(g)
    nb = px * bx + py * by + pz * bz
    den = 1.0 / (1.0 + nb)
    qx = (px / gamma + bx + g * nb * bx) * den
    qy = (py / gamma + by + g * nb * by) * den
    qz = (pz / gamma + bz + g * nb * bz) * den
    # the boost preserves the unit norm analytically; renormalise away the rounding
    n = xp.sqrt(qx * qx + qy * qy + qz * qz)
    return qx / n, qy / n, qz / n


def refract_xyz(px, py, pz, zenith: tuple, refa, refb, xp):
    """Move unit vectors towards the unit ``zenith`` by the refraction angle; below the horizon
    the direction is returned unchanged."""
    zx, zy, zz = zenith
    cz = px * zx + py * zy + pz * zz
    hx, hy, hz = px - cz * zx, py - cz * zy, pz - cz * zz
    sz = xp.sqrt(hx * hx + hy * hy + hz * hz)
    r = xp.maximum(sz, CELMIN)
    czc = xp.maximum(cz, SELMIN)
    tz = r / czc
    w = refb * tz * tz
    dz = (refa + w) * tz / (1.0 + (refa + 3.0 * w) / (czc * czc))
    z_obs = xp.arctan2(sz, cz) - dz
    inv = 1.0 / xp.maximum(sz, 1e-30)
    c, s = xp.cos(z_obs), xp.sin(z_obs)
    qx = c * zx + s * hx * inv
    qy = c * zy + s * hy * inv
    qz = c * zz + s * hz * inv
    above = cz > 0
    return xp.where(above, qx, px), xp.where(above, qy, py), xp.where(above, qz, pz)


def _inverse3(m: tuple) -> tuple:
    """Inverse of a 3 x 3 matrix given as 9 Python floats (row major), as 9 floats."""
    a, b, c, d, e, f, g, h, i = m
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return tuple(v / det for v in (e * i - f * h, c * h - b * i, b * f - c * e,
                                   f * g - d * i, a * i - c * g, c * d - a * f,
                                   d * h - e * g, b * g - a * h, a * e - b * d))


def tilt_coefficients(tau_x: float, tau_y: float) -> tuple:
    """OpenCV's ``computeTiltProjectionMatrix`` as 9 Python floats (row major)."""
    cx, sx = math.cos(tau_x), math.sin(tau_x)
    cy, sy = math.cos(tau_y), math.sin(tau_y)
    rx = ((1, 0, 0), (0, cx, sx), (0, -sx, cx))
    ry = ((cy, 0, -sy), (0, 1, 0), (sy, 0, cy))
    rxy = [[sum(ry[i][k] * rx[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    pz = ((rxy[2][2], 0, -rxy[0][2]), (0, rxy[2][2], -rxy[1][2]), (0, 0, 1))
    return tuple(float(sum(pz[i][k] * rxy[k][j] for k in range(3))) for i in range(3) for j in range(3))


def distort_xy(x, y, coeffs: tuple, tilt: tuple | None = None):
    """OpenCV distortion of normalised coordinates.

    ``coeffs``: the 14 coefficients in OpenCV order (Python floats or Dr.Jit scalars); ``tilt``:
    the 9 coefficients of :func:`tilt_coefficients`, computed from ``coeffs`` when they are floats.
    """
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tx, ty = coeffs
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1.0 + k1 * r2 + k2 * r4 + k3 * r6) / (1.0 + k4 * r2 + k5 * r4 + k6 * r6)
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y + s3 * r2 + s4 * r4
    if tilt is None and isinstance(tx, float) and (tx != 0.0 or ty != 0.0):
        tilt = tilt_coefficients(tx, ty)
    if tilt is not None:
        t = tilt
        w = t[6] * xd + t[7] * yd + t[8]
        xt = (t[0] * xd + t[1] * yd + t[2]) / w
        yt = (t[3] * xd + t[4] * yd + t[5]) / w
        xd, yd = xt, yt
    return xd, yd


def undistort_xy(xd, yd, coeffs: tuple, iterations: int = 12, tilt: tuple | None = None):
    """Invert :func:`distort_xy` by OpenCV's ``undistortPoints`` scheme, for NumPy or Dr.Jit arrays:
    the sensor tilt's projection undone exactly, then the fixed-point iteration
    x = (xd - tangential(x)) / radial(x). A fixed number of iterations (no data-dependent exit) so that
    Dr.Jit traces one kernel; 12 converge to float64 precision for the mild distortion of a mapping lens
    or a star tracker (a few um). The NumPy truth's :func:`stellarframe.scenes.distortion.undistort` is
    Newton's method with a refusal of folded models, for strong distortion; measure/ uses OpenCV's own.

    ``tilt``: the 9 coefficients of :func:`tilt_coefficients` (computed from ``coeffs`` when they are floats).
    """
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tx, ty = coeffs
    if tilt is None and isinstance(tx, float) and (tx != 0.0 or ty != 0.0):
        tilt = tilt_coefficients(tx, ty)
    if tilt is not None:
        t = _inverse3(tilt)
        w = t[6] * xd + t[7] * yd + t[8]
        xd, yd = (t[0] * xd + t[1] * yd + t[2]) / w, (t[3] * xd + t[4] * yd + t[5]) / w
    x, y = xd, yd
    for _ in range(iterations):
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        icdist = (1.0 + k4 * r2 + k5 * r4 + k6 * r6) / (1.0 + k1 * r2 + k2 * r4 + k3 * r6)
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) + s1 * r2 + s2 * r4
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y + s3 * r2 + s4 * r4
        x = (xd - dx) * icdist
        y = (yd - dy) * icdist
    return x, y
