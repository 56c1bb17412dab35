"""The analytic forward model of a terrain frame: ground point <-> plate <-> film <-> scan pixel.

The chain, in the order light and film meet it (truth direction):

    ground point (local frame)
      -> photogrammetric refraction (ray trace, :mod:`.atmosphere`) -> apparent direction at the camera
      -> velocity aberration, exact Lorentz boost by the Earth-fixed velocity (:mod:`.kernels`)
      -> camera frame (GOPSS eq. 3.7-3.11, :mod:`.frame_geometry`) -> OpenCV lens distortion
      -> plate (focal plane, mm; the reseau crosses are here) [+ image motion during the exposure]
      -> film deformation (:mod:`.film`) -> scanner -> scan pixel (u, v)

The Mitsuba sensor runs it backwards per sample (:meth:`FrameCamera.ray_from_plate` is written once
for NumPy and Dr.Jit) after inverting film and scanner on a pixel grid (:meth:`plate_from_pixel`),
so every rendered object and its ``truth.csv`` row come from the same formulas.
"""

from __future__ import annotations

import math

import numpy as np

from .atmosphere import RefractionTable, ray_at_top
from .film import FilmModel, ReseauLayout, Scanner, reseau_layout
from .frame_geometry import FrameGeometry, frame_geometry
from .kernels import distort_xy, lift, lorentz_aberrate_xyz, tilt_coefficients, undistort_xy
from .model import Scene

__all__ = ["FrameCamera"]


class FrameCamera:
    """One terrain frame's forward model.

    Parameters
    ----------
    scene : Scene
        A terrain scene.
    h_top_m : float
        Height of the top of the relief (m above the sphere of the atmosphere): rays are handed to
        the renderer there and continue straight below it.
    """

    def __init__(self, scene: Scene, h_top_m: float, geometry: FrameGeometry | None = None):
        self.scene = scene
        self.geom = geometry or frame_geometry(scene)
        cam, eff = scene.camera, scene.effects
        self.f_mm = cam.focal_length_mm
        self.x0_mm, self.y0_mm = cam.principal_point_mm
        self.coeffs = (tuple(float(c) for c in cam.distortion.coefficients()) if eff.distortion
                       else (0.0,) * 14)
        if any(self.coeffs[12:]):
            raise ValueError("sensor tilt (tau_x, tau_y) is not modelled for frame cameras")
        self.aberration = eff.aberration
        self.film = FilmModel.from_scene(scene)
        self.scanner = Scanner.from_scene(scene)
        self.motion_mm = tuple(m * 1e-3 for m in scene.film.image_motion_um)
        self.reseau: ReseauLayout | None = reseau_layout(scene) if scene.film.reseau else None
        g = self.geom
        # ray-trace coordinates: relative to the centre of the atmosphere's sphere (frame_geometry)
        self.centre = g.sphere_centre_local_m
        self.cam_geo = g.camera_local_m - self.centre
        self.up = self.cam_geo / np.linalg.norm(self.cam_geo)
        self.h_top_m = float(h_top_m)
        self.r_top_m = g.r_surface_m + self.h_top_m
        self.table: RefractionTable | None = None
        if eff.refraction:
            a = scene.atmosphere
            self.table = RefractionTable.build(g.r_surface_m, float(np.linalg.norm(self.cam_geo)), self.h_top_m,
                                               alpha_max_rad=self.alpha_max_rad(), pressure_hpa=a.pressure_hpa,
                                               temperature_c=a.temperature_c,
                                               wavelength_nm=scene.optics.wavelength_nm)

    # ---- geometry helpers -------------------------------------------------------------------
    def alpha_max_rad(self) -> float:
        """A nadir angle beyond any ray of the format (half-diagonal + any tilt + 5 deg)."""
        cam = self.scene.camera
        half_diag = 0.5 * math.hypot(cam.width_px, cam.height_px) * cam.pixel_pitch_um * 1e-3
        a = math.atan(half_diag / self.f_mm)
        axis = self.geom.R_cam_from_local.T @ np.array([0.0, 0.0, 1.0])
        tilt = math.acos(max(-1.0, min(1.0, -float(axis @ self.up))))
        horizon = math.asin(self.r_top_m / float(np.linalg.norm(self.cam_geo)))
        amax = min(a + tilt + math.radians(5.0), horizon - 1e-3)
        if a + tilt >= horizon:
            raise ValueError("the format sees beyond the horizon")
        return amax

    # ---- truth direction --------------------------------------------------------------------
    def _psi_total(self, alpha, r_p):
        """Central angle from the camera to where the ray at nadir angle alpha reaches radius r_p."""
        rc = float(np.linalg.norm(self.cam_geo))
        n_top = 1.0 if self.table is None else self.table.n_top
        sa = np.sin(alpha)
        zt = np.arcsin(rc * sa / (n_top * self.r_top_m))
        psi = np.arcsin(rc * sa / self.r_top_m) - alpha
        if self.table is not None:
            psi = psi + self.table.interp(alpha)
        return psi + np.arcsin(self.r_top_m * np.sin(zt) / r_p) - zt

    def apparent_from_ground(self, p_local: np.ndarray) -> np.ndarray:
        """Unit directions (n, 3), local axes, in which the camera sees ground points (n, 3) before
        aberration (refraction only; straight lines in a vacuum)."""
        p = np.atleast_2d(np.asarray(p_local, float))
        pg = p - self.centre
        rp = np.linalg.norm(pg, axis=1)
        if np.any(rp > self.r_top_m + 1e-6):
            raise ValueError("a ground point lies above the top of the relief (h_top_m)")
        up = self.up
        pu = pg / rp[:, None]
        cpsi = pu @ up
        tang = pu - cpsi[:, None] * up
        spsi = np.linalg.norm(tang, axis=1)
        tang = tang / np.maximum(spsi, 1e-300)[:, None]
        psi_p = np.arctan2(spsi, cpsi)
        # vacuum start: the straight line from the camera
        dv = p - self.geom.camera_local_m
        dv /= np.linalg.norm(dv, axis=1)[:, None]
        alpha = np.arccos(np.clip(-(dv @ up), -1, 1))
        for _ in range(8):  # Newton with a central-difference slope (psi_total is smooth)
            h = 1e-7
            f = self._psi_total(alpha, rp) - psi_p
            df = (self._psi_total(alpha + h, rp) - self._psi_total(alpha - h, rp)) / (2 * h)
            step = f / df
            alpha = alpha - step
            if np.max(np.abs(step)) < 1e-15:
                break
        return -np.cos(alpha)[:, None] * up + np.sin(alpha)[:, None] * tang

    def plate_from_direction(self, d_local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plate coordinates (mm) of apparent (pre-aberration) directions (n, 3)."""
        d = np.atleast_2d(np.asarray(d_local, float))
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        if self.aberration:
            dx, dy, dz = lorentz_aberrate_xyz(dx, dy, dz, tuple(self.geom.beta), np)
        R = self.geom.R_cam_from_local
        X = R[0, 0] * dx + R[0, 1] * dy + R[0, 2] * dz
        Y = R[1, 0] * dx + R[1, 1] * dy + R[1, 2] * dz
        Z = R[2, 0] * dx + R[2, 1] * dy + R[2, 2] * dz
        if np.any(Z <= 0):
            raise ValueError("a point is behind the camera")
        xd, yd = distort_xy(X / Z, Y / Z, self.coeffs)
        return self.x0_mm + self.f_mm * xd, self.y0_mm - self.f_mm * yd

    def plate_from_ground(self, p_local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plate coordinates (mm) of ground points (n, 3) at mid-exposure."""
        return self.plate_from_direction(self.apparent_from_ground(p_local))

    def film_from_plate(self, x_mm, y_mm):
        return self.film.apply(x_mm, y_mm)

    def pixel_from_plate(self, x_mm, y_mm):
        return self.scanner.apply(*self.film.apply(x_mm, y_mm))

    def plate_from_pixel(self, u_px, v_px, iterations: int = 6, tol_px: float = 1e-9):
        """Invert film and scanner (Newton with the linear part's Jacobian: the nonlinear part's
        gradient is ~1e-4, so each step gains 4 digits); mm."""
        u = np.asarray(u_px, float)
        v = np.asarray(v_px, float)
        s = self.scanner
        c, sn = math.cos(s.rotation_rad), math.sin(s.rotation_rad)
        # pixel = c + A plate for the linear part: A = diag(1, -1) / pitch R(theta) diag(sx, sy)
        A = np.diag([1.0, -1.0]) / s.pitch_mm @ np.array([[c, -sn], [sn, c]]) @ np.diag(
            [self.film.scale_x, self.film.scale_y])
        Ai = np.linalg.inv(A)
        x = Ai[0, 0] * (u - s.cu) + Ai[0, 1] * (v - s.cv)
        y = Ai[1, 0] * (u - s.cu) + Ai[1, 1] * (v - s.cv)
        for _ in range(iterations):
            pu, pv = self.pixel_from_plate(x, y)
            du, dv = u - pu, v - pv
            x = x + Ai[0, 0] * du + Ai[0, 1] * dv
            y = y + Ai[1, 0] * du + Ai[1, 1] * dv
            if np.max(np.abs(du), initial=0.0) < tol_px and np.max(np.abs(dv), initial=0.0) < tol_px:
                break
        return x, y

    # ---- the camera interface (scenes/camera_model.py) ------------------------------------------
    def project(self, points_local) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ground points (N, 3), local axes, m -> scan pixels u, v at mid-exposure, and a mask (all seen;
        a point behind the camera or above the relief is refused with ValueError)."""
        x, y = self.plate_from_ground(points_local)
        u, v = self.pixel_from_plate(x, y)
        return u, v, np.ones(len(u), bool)

    def rays(self, u_px, v_px) -> tuple[np.ndarray, np.ndarray]:
        """Scan pixels -> the rays (origins (N, 3), unit directions (N, 3), local axes) that light them at
        mid-exposure: refracted above the relief, straight below it (:meth:`ray_from_plate`)."""
        x, y = self.plate_from_pixel(u_px, v_px)
        o, d = self.ray_from_plate(x, y, 0.5)
        return np.stack(np.broadcast_arrays(*o), -1), np.stack(d, -1)

    def ideal_from_pixel(self, u_px, v_px, cov_px2=None, *, step_px: float = 1e-3):
        """Scan pixels -> ideal (undistorted) plate coordinates of GOPSS eqs. 3.10-3.11 (mm, x right, y up):
        scanner and film inverted (the truth model), the lens distortion removed; with the pixel covariance
        (N, 2, 2) px^2, theirs (mm^2) through the map's Jacobian. That Jacobian is numerical (central
        differences of ``step_px``): the film's random field has no closed derivative here, and the map is
        smooth over tens of millimetres, so the step's truncation error is ~1e-12 of the result."""
        def ideal(u, v):
            x, y = self.plate_from_pixel(u, v)
            xn, yn = undistort_xy((x - self.x0_mm) / self.f_mm, -(y - self.y0_mm) / self.f_mm, self.coeffs)
            return self.x0_mm + self.f_mm * xn, self.y0_mm - self.f_mm * yn

        u = np.atleast_1d(np.asarray(u_px, float))
        v = np.atleast_1d(np.asarray(v_px, float))
        x, y = ideal(u, v)
        if cov_px2 is None:
            return x, y, None
        h = step_px
        J = np.empty((len(u), 2, 2))
        (ax, ay), (bx, by) = ideal(u + h, v), ideal(u - h, v)
        J[:, 0, 0], J[:, 1, 0] = (ax - bx) / (2 * h), (ay - by) / (2 * h)
        (ax, ay), (bx, by) = ideal(u, v + h), ideal(u, v - h)
        J[:, 0, 1], J[:, 1, 1] = (ax - bx) / (2 * h), (ay - by) / (2 * h)
        return x, y, J @ np.asarray(cov_px2, float) @ np.transpose(J, (0, 2, 1))

    def jacobian(self, points_local, *, step_m: float = 0.5) -> np.ndarray:
        """d(u, v) / d(ground point) at points (N, 3), local axes: (N, 2, 3) px per metre, by central
        differences of ``step_m`` (the refraction ray trace is an iterated solution without a closed
        derivative; at 300 km range the map is linear over metres to ~1e-9)."""
        p = np.atleast_2d(np.asarray(points_local, float))
        J = np.empty((len(p), 2, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = step_m
            up, vp, _ = self.project(p + e)
            um, vm, _ = self.project(p - e)
            J[:, 0, k], J[:, 1, k] = (up - um) / (2 * step_m), (vp - vm) / (2 * step_m)
        return J

    # ---- render direction (NumPy or Dr.Jit) ---------------------------------------------------
    def ray_from_plate(self, x_mm, y_mm, t, xp=np):
        """Rays (origin, direction), local axes, that light the plate point (x_mm, y_mm) at exposure
        fraction t in [0, 1): the origin lies at the top of the relief (or at the camera when the
        refraction is off, the same straight line). Components as 3-tuples of ``xp`` arrays."""
        # the camera's constants as kernel parameters in Dr.Jit (kernels.lift): one kernel for every exposure
        c = lift(xp)
        mx, my = (c(m) for m in self.motion_mm)
        # the image moves by m (t - 1/2) over the exposure: the terrain that lands on x at t was
        # at x - m (t - 1/2) in the mid-exposure (truth) geometry
        xs = x_mm - mx * (t - 0.5)
        ys = y_mm - my * (t - 0.5)
        f, x0, y0 = c(self.f_mm), c(self.x0_mm), c(self.y0_mm)
        xd = (xs - x0) / f
        yd = -(ys - y0) / f
        k = tuple(float(q) for q in self.coeffs)
        tilt = tilt_coefficients(k[12], k[13]) if (k[12] != 0.0 or k[13] != 0.0) else None
        xn, yn = undistort_xy(xd, yd, tuple(c(q) for q in k), tilt=None if tilt is None else tuple(c(q) for q in tilt))
        inv = 1.0 / xp.sqrt(xn * xn + yn * yn + 1.0)
        X, Y, Z = xn * inv, yn * inv, inv
        R = [[c(self.geom.R_cam_from_local[i, j]) for j in range(3)] for i in range(3)]
        dx = R[0][0] * X + R[1][0] * Y + R[2][0] * Z
        dy = R[0][1] * X + R[1][1] * Y + R[2][1] * Z
        dz = R[0][2] * X + R[1][2] * Y + R[2][2] * Z
        if self.aberration:
            dx, dy, dz = lorentz_aberrate_xyz(dx, dy, dz, tuple(-float(b) for b in self.geom.beta), xp)
        cam = tuple(c(q) for q in self.cam_geo)
        up = tuple(c(q) for q in self.up)
        point, direction = ray_at_top(cam, up, (dx, dy, dz), self.table, self.r_top_m, xp)
        e = self.centre
        origin = (point[0] + c(e[0]), point[1] + c(e[1]), point[2] + c(e[2]))
        return origin, direction

    def reseau_transmission(self, xc_mm, yc_mm, hx_mm, hy_mm, xp=np, gather=None):
        """Mean transmission of the reseau over pixel footprints (NumPy or Dr.Jit).

        A pixel's footprint on the plate is taken as the box of half-sizes (hx, hy) mm centred at
        (xc, yc) (the scanner and film maps are a scale and a rotation of < 1e-3 rad over a pixel);
        the cross is two rectangles, so the covered fraction is exact: the rendered crosses carry no
        sampling noise, and their centroids (noise-free) are their true positions. ``gather(index)``
        reads the true cross positions in Dr.Jit; NumPy indexes directly.
        """
        r = self.reseau
        f = self.scene.film
        if r is None:
            return 1.0 + 0.0 * xc_mm
        col = xp.round(xc_mm / r.pitch_mm + (r.n_cols - 1) / 2.0)
        row = xp.round((r.n_rows - 1) / 2.0 - yc_mm / r.pitch_mm)
        valid = (col >= 0) & (col <= r.n_cols - 1) & (row >= 0) & (row <= r.n_rows - 1)
        col_c = xp.minimum(xp.maximum(col, 0), r.n_cols - 1)
        row_c = xp.minimum(xp.maximum(row, 0), r.n_rows - 1)
        if gather is None:
            idx = (row_c * r.n_cols + col_c).astype(int)
            nx, ny = r.true_mm[idx, 0], r.true_mm[idx, 1]
        else:
            nx, ny = gather(row_c * r.n_cols + col_c)
        ax, ay = xc_mm - nx, yc_mm - ny  # pixel centre relative to the cross centre

        def ov(a, h, half):  # length of [a - h, a + h] within [-half, half]
            return xp.maximum(xp.minimum(a + h, half) - xp.maximum(a - h, -half), 0.0)

        arm, half = f.reseau_arm_mm, 0.5 * f.reseau_line_um * 1e-3
        covered = (ov(ax, hx_mm, arm) * ov(ay, hy_mm, half) + ov(ax, hx_mm, half) * ov(ay, hy_mm, arm)
                   - ov(ax, hx_mm, half) * ov(ay, hy_mm, half)) / (4.0 * hx_mm * hy_mm)
        return xp.where(valid, 1.0 - f.reseau_opacity * covered, 1.0)
