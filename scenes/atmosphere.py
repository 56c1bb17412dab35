"""The layered standard atmosphere and the ray trace that is the truth of photogrammetric refraction.

docs/conventions.md "Physics": the terrain camera's refraction truth is a ray trace through a layered standard
atmosphere; the closed correction formula (Saastamoinen / Schmid, GOPSS 3.2.2) lives in
``measure/``, so their difference is the residual refraction error of the budget.

Model
-----
- Temperature and pressure: U.S. Standard Atmosphere 1976, its seven layers to 84.852 km
  geopotential (lapse rates -6.5, 0, +1, +2.8, 0, -2.8, -2.0 K/km), pressure scaled by the scene's
  sea-level pressure and temperature offset by the scene's sea-level temperature (the offset fades
  out through the troposphere). Above 86 km the refractivity (< 2e-9) is set to zero.
- Refractivity of dry air (Edlen-type, optical): ``N = 77.6e-6 (1 + 7.52e-3 / lambda_um^2) P_hPa / T_K``.
- The atmosphere is spherically layered about the geocentre; heights are above the sphere through
  the local origin of the frame (within ~10 m of the ellipsoid over a 250 km footprint, which
  changes N by ~1e-3 of itself).
- Bouguer's invariant ``n r sin z = c`` holds along a ray. For a ray leaving the camera (radius
  r_c, above the atmosphere) at nadir angle alpha, its central angle to radius r is
  ``psi(r) = int_r^r_c c / (r' sqrt(n^2 r'^2 - c^2)) dr'``; the vacuum (straight) value is
  ``z(r) - alpha`` with ``r sin z(r) = r_c sin alpha``. :class:`RefractionTable` tabulates the
  difference ``dpsi(alpha)`` at one radius r_t (the top of the terrain), where the ray's
  zenith angle follows from the invariant exactly.
- Below r_t (the top of the relief) the ray is continued straight: the bending left out there
  moves the ground point by ``tan z / cos z * int_h^h_t (N - N_t) dh`` (~6 cm for 2 km of relief
  at z = 40 deg, ~0.07 um on the GOPSS film), a model error stated in the issue note. The truth of
  every ground point uses exactly the same model, so render and truth agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .kernels import lift

__all__ = ["US1976_LAYERS", "standard_atmosphere", "refractivity", "RefractionTable", "ray_at_top",
           "straight_to_radius"]

#: (base geopotential height km, lapse rate K/km) of the U.S. Standard Atmosphere 1976.
US1976_LAYERS = ((0.0, -6.5), (11.0, 0.0), (20.0, 1.0), (32.0, 2.8), (47.0, 0.0), (51.0, -2.8), (71.0, -2.0),
                 (84.852, 0.0))
_G0M_OVER_R = 34.1632  # g0 M / R*, K/km (US1976)
_R0_KM = 6356.766      # US1976 effective Earth radius for geopotential heights
TOP_KM = 86.0


def standard_atmosphere(h_m: np.ndarray, *, pressure_hpa: float = 1013.25,
                        temperature_c: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """(pressure hPa, temperature K) at geometric heights ``h_m`` (any shape, m)."""
    z = np.asarray(h_m, float) / 1000.0
    hp = _R0_KM * z / (_R0_KM + z)  # geopotential km
    T = np.empty_like(hp)
    P = np.empty_like(hp)
    Tb, Pb = 288.15, 1013.25
    for k, (hb, L) in enumerate(US1976_LAYERS[:-1]):
        ht = US1976_LAYERS[k + 1][0]
        sel = (hp >= hb if k else np.ones_like(hp, bool)) & ((hp < ht) if k < 6 else np.ones_like(hp, bool))
        dh = hp[sel] - hb
        if L != 0:
            T[sel] = Tb + L * dh
            P[sel] = Pb * (Tb / T[sel]) ** (_G0M_OVER_R / L)
        else:
            T[sel] = Tb
            P[sel] = Pb * np.exp(-_G0M_OVER_R * dh / Tb)
        dH = ht - hb
        Tn = Tb + L * dH
        Pb = Pb * (Tb / Tn) ** (_G0M_OVER_R / L) if L != 0 else Pb * math.exp(-_G0M_OVER_R * dH / Tb)
        Tb = Tn
    # the scene's sea-level conditions: pressure scales the column, the temperature offset fades
    # linearly to zero at the tropopause (11 km)
    T = T + (temperature_c - 15.0) * np.clip(1.0 - hp / 11.0, 0.0, 1.0)
    P = P * (pressure_hpa / 1013.25)
    return P, T


def refractivity(h_m: np.ndarray, *, pressure_hpa: float = 1013.25, temperature_c: float = 15.0,
                 wavelength_nm: float = 550.0) -> np.ndarray:
    """n - 1 at geometric heights ``h_m`` (zero above 86 km)."""
    P, T = standard_atmosphere(h_m, pressure_hpa=pressure_hpa, temperature_c=temperature_c)
    lam = wavelength_nm * 1e-3
    N = 77.6e-6 * (1.0 + 7.52e-3 / lam**2) * P / T
    return np.where(np.asarray(h_m) < TOP_KM * 1e3, N, 0.0)


@dataclass(frozen=True)
class RefractionTable:
    """``dpsi(alpha)``: the refracted minus the straight central angle from the camera to radius r_t.

    Attributes
    ----------
    r_camera_m, r_top_m : float
        Radii (from the geocentre) of the camera and of the top of the relief.
    n_top : float
        Refractive index at r_top.
    alpha_step_rad : float
        Table spacing in nadir angle; entry k is at alpha = k * step.
    dpsi_rad : ndarray (K,)
        The table (float64); linear interpolation errs < 1e-12 rad at the default spacing.
    """

    r_camera_m: float
    r_top_m: float
    n_top: float
    alpha_step_rad: float
    dpsi_rad: np.ndarray

    @classmethod
    def build(cls, r_surface_m: float, r_camera_m: float, h_top_m: float, *, alpha_max_rad: float,
              pressure_hpa: float = 1013.25, temperature_c: float = 15.0, wavelength_nm: float = 550.0,
              n_alpha: int = 2049, n_height: int = 6000) -> "RefractionTable":
        """Integrate Bouguer's ray equation for ``n_alpha`` nadir angles in [0, alpha_max_rad]."""
        r_top = r_surface_m + h_top_m
        if not r_camera_m > r_surface_m + TOP_KM * 1e3:
            raise ValueError("the camera must be above the atmosphere (86 km)")
        if not 0 < alpha_max_rad < math.asin(r_top / r_camera_m):
            raise ValueError("alpha_max beyond the horizon")
        # heights from h_top to 86 km, dense near the ground where N changes fastest
        s = np.linspace(0.0, 1.0, n_height)
        h = h_top_m + (TOP_KM * 1e3 - h_top_m) * s**2
        r = r_surface_m + h
        n = 1.0 + refractivity(h, pressure_hpa=pressure_hpa, temperature_c=temperature_c,
                               wavelength_nm=wavelength_nm)
        step = alpha_max_rad / (n_alpha - 1)
        alpha = np.arange(n_alpha) * step
        c = r_camera_m * np.sin(alpha)[:, None]  # n = 1 at the camera
        # the integrand's difference (refracted - straight) vanishes above 86 km
        with np.errstate(invalid="ignore", divide="ignore"):
            f = c / r * (1.0 / np.sqrt((n * r) ** 2 - c**2) - 1.0 / np.sqrt(r**2 - c**2))
        f = np.nan_to_num(f)
        dpsi = np.trapezoid(f, r, axis=1)
        return cls(float(r_camera_m), float(r_top), float(n[0]), float(step), dpsi)

    def interp(self, alpha, xp=np):
        """dpsi at nadir angles ``alpha`` (NumPy or Dr.Jit arrays; linear interpolation)."""
        if xp is np:
            k = np.arange(self.dpsi_rad.size) * self.alpha_step_rad
            return np.interp(alpha, k, self.dpsi_rad)
        return xp.interp_table(self.dpsi_rad, alpha / xp.opaque(self.alpha_step_rad))


def ray_at_top(cam, up, d, table: RefractionTable | None, r_top_m: float, xp=np):
    """Where a ray leaving the camera along unit ``d`` crosses radius ``r_top_m``, and its direction.

    ``cam``: the camera position relative to the geocentre (x, y, z), m; ``up``: its unit radial;
    ``d``: the apparent direction at the camera (components). ``table``: None for a vacuum.
    Returns ``(point, direction)``, each a 3-tuple of components, relative to the geocentre.
    """
    rc = xp.sqrt(cam[0] * cam[0] + cam[1] * cam[1] + cam[2] * cam[2])
    cos_a = -(d[0] * up[0] + d[1] * up[1] + d[2] * up[2])
    # the tangential unit vector in the plane (geocentre, camera, d)
    tx, ty, tz = d[0] + cos_a * up[0], d[1] + cos_a * up[1], d[2] + cos_a * up[2]
    sin_a = xp.sqrt(tx * tx + ty * ty + tz * tz)
    inv = 1.0 / xp.maximum(sin_a, 1e-300)
    # at nadir the plane is undefined; any tangent works because sin(alpha) = 0 there
    tx, ty, tz = tx * inv, ty * inv, tz * inv
    alpha = xp.arctan2(sin_a, cos_a)
    c = lift(xp)  # the constants as Dr.Jit kernel parameters (scenes/kernels.py)
    n_top = c(1.0 if table is None else table.n_top)
    r_top = c(r_top_m)
    sin_zt = rc * sin_a / (n_top * r_top)
    zt = xp.arcsin(sin_zt)
    z_vac = xp.arcsin(rc * sin_a / r_top)
    psi = z_vac - alpha
    if table is not None:
        psi = psi + table.interp(alpha, xp)
    cp, sp = xp.cos(psi), xp.sin(psi)
    ux, uy, uz = cp * up[0] + sp * tx, cp * up[1] + sp * ty, cp * up[2] + sp * tz
    wx, wy, wz = -sp * up[0] + cp * tx, -sp * up[1] + cp * ty, -sp * up[2] + cp * tz
    cz, sz = xp.cos(zt), xp.sin(zt)
    point = (r_top * ux, r_top * uy, r_top * uz)
    direction = (-cz * ux + sz * wx, -cz * uy + sz * wy, -cz * uz + sz * wz)
    return point, direction


def straight_to_radius(point, direction, r_m):
    """Continue rays straight from ``point`` (m, geocentric) along unit ``direction`` down to radius
    ``r_m``; returns the points (NumPy arrays (..., 3))."""
    p = np.asarray(point, float)
    d = np.asarray(direction, float)
    pd = np.sum(p * d, axis=-1)
    pp = np.sum(p * p, axis=-1)
    t = -pd - np.sqrt(pd * pd - (pp - r_m**2))
    return p + t[..., None] * d
