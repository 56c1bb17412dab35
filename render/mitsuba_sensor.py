"""The stellarframe sensor for Mitsuba 3: the analytic forward model's direction mapping in Dr.Jit.

World frame = the nominal canonical camera frame (OpenCV's: +x right, +y down, +z along the line
of sight), camera at the origin; so Mitsuba's own camera-frame convention (OpenCV's turned 180 deg
about z) never enters, and positions stay near the axis where float32 is fine (docs/conventions.md).

``sample_direction`` (used by the ``ptracer`` light tracer) maps a point on a star's emitter to the
film: its direction -> relativistic aberration -> refraction (ground sites) -> pinhole -> OpenCV
distortion -> pixel, with the *same* kernels as the NumPy truth (:mod:`stellarframe.scenes.kernels`).
Mitsuba's pixel centres are at i + 0.5 and OpenCV's at i: ``uv = (u + 0.5, v + 0.5)`` minus the crop
offset, converted here and nowhere else. The sensor's 2-D sample places the photon in the PSF, and
the film's ``box`` filter drops it into the pixel it lands in, which integrates the PSF over the
pixel exactly (in expectation):

- Gaussian PSF: a Box-Muller offset of standard deviation sigma;
- Airy PSF: a radius drawn from the Airy pattern's encircled energy (tabulated, truncated and
  renormalised at ``AIRY_X_MAX``) and a uniform angle.

(Mitsuba's ``gaussian`` reconstruction filter point-samples the Gaussian at pixel centres, does not
integrate over the pixel, and costs (8 sigma)^2 atomic adds per sample; a photon placed in the PSF
costs one, and for the same time gives ~5x less centroid variance.)

The importance weight ``1 / (dist^2 * crop_w * crop_h)`` (times cos^4 of the field angle when
vignetting is on) makes a star's splats add up to its electrons (see :mod:`.mitsuba_stars`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stellarframe.scenes import kernels

from .drjit_arrays import DrJitArrays

__all__ = ["SensorConfig", "sensor_class", "AIRY_X_MAX", "airy_radius_table"]

#: The Airy pattern is truncated at x = pi D r / (lambda f) = 60 (99.5 % of the energy) and
#: renormalised, in both renderers.
AIRY_X_MAX = 60.0


@dataclass(frozen=True)
class SensorConfig:
    """Everything the sensor needs, in the nominal camera frame (Python floats)."""

    f_px: float
    cx: float
    cy: float
    dist: tuple              # 14 OpenCV coefficients
    velocity_c: tuple | None  # observer velocity / c, camera axes (None: no aberration)
    w2: float                # SRS / s, aberration's gravitational term
    zenith: tuple | None     # unit zenith, camera axes (None: no refraction)
    refa: float
    refb: float
    psf: str                 # "gaussian" | "airy"
    sigma_px: float          # Gaussian PSF sigma
    airy_px_per_x: float     # film pixels per unit of x = pi D r / (lambda f)
    vignetting: bool


def airy_radius_table(n: int = 4096) -> np.ndarray:
    """x(EE) on a uniform grid of the encircled energy EE in [0, 1] (truncated at AIRY_X_MAX)."""
    from scipy.special import j0, j1

    x = np.linspace(0, AIRY_X_MAX, 200_001)
    ee = 1 - j0(x) ** 2 - j1(x) ** 2
    ee /= ee[-1]
    ee = np.maximum.accumulate(ee)
    return np.interp(np.linspace(0, 1, n), ee, x)


def sensor_class() -> type:
    """The stellarframe star sensor's class for the current Mitsuba variant.

    Register it through :class:`~stellarframe.render.mitsuba_plugins.PluginRegistry` with its
    :class:`SensorConfig`; its constructor takes ``(props, cfg)``.
    """
    import drjit as dr
    import mitsuba as mi

    class StellarframeSensor(mi.Sensor):
        def __init__(self, props, cfg: SensorConfig):
            mi.Sensor.__init__(self, props)
            self.cfg = cfg
            self.xp = DrJitArrays()
            self.m_needs_sample_3 = False
            film = self.film()
            self.crop_offset = [float(c) for c in film.crop_offset()]
            crop = film.crop_size()
            self.inv_crop_area = 1.0 / (float(crop[0]) * float(crop[1]))
            if self.cfg.psf == "airy":
                self.airy = mi.Float(airy_radius_table().astype(np.float32))
                self.airy_n = len(airy_radius_table())
            c = self.cfg
            self.tilt = kernels.tilt_coefficients(c.dist[12], c.dist[13]) if (c.dist[12] or c.dist[13]) else None

        def _to_normalised(self, dx, dy, dz):
            c = self.cfg
            if c.velocity_c is not None:
                dx, dy, dz = kernels.aberrate_xyz(dx, dy, dz, c.velocity_c, c.w2, self.xp)
            if c.zenith is not None:
                dx, dy, dz = kernels.refract_xyz(dx, dy, dz, c.zenith, c.refa, c.refb, self.xp)
            inv_z = dr.rcp(dz)
            xd, yd = kernels.distort_xy(dx * inv_z, dy * inv_z, c.dist, self.tilt)
            return xd, yd, dz

        def _to_pixel(self, dx, dy, dz):
            c = self.cfg
            xd, yd, cos_t = self._to_normalised(dx, dy, dz)
            return c.f_px * xd + c.cx, c.f_px * yd + c.cy, cos_t

        def sample_direction(self, it, sample, active=True):
            c = self.cfg
            p = it.p
            dist = dr.norm(p)
            d = p / dist
            # The mapping runs in float64: float32 would cost ~1.5e-4 px at f = 3000 px. Stars sit at
            # Z = D exactly with X, Y = D tan(angle), so their float32 positions are good to half an
            # ulp of X/Z (< 5e-5 px at f = 3000 px).
            x64, y64, z64 = mi.Float64(p.x), mi.Float64(p.y), mi.Float64(p.z)
            n64 = dr.sqrt(x64 * x64 + y64 * y64 + z64 * z64)
            u64, v64, cos_t = self._to_pixel(x64 / n64, y64 / n64, z64 / n64)
            u, v = mi.Float(u64), mi.Float(v64)
            if c.psf == "airy":
                t = sample.x * (self.airy_n - 1)
                i = dr.minimum(mi.UInt32(dr.floor(t)), self.airy_n - 2)
                fr = t - mi.Float(i)
                x0 = dr.gather(mi.Float, self.airy, i)
                x1 = dr.gather(mi.Float, self.airy, i + 1)
                r = (x0 + fr * (x1 - x0)) * c.airy_px_per_x
                phi = 2.0 * math.pi * sample.y
                ou, ov = r * dr.cos(phi), r * dr.sin(phi)
            else:  # Box-Muller: a Gaussian offset of the PSF's sigma
                r = c.sigma_px * dr.sqrt(-2.0 * dr.log(dr.maximum(1.0 - sample.x, 1e-30)))
                phi = 2.0 * math.pi * sample.y
                ou, ov = r * dr.cos(phi), r * dr.sin(phi)
            ds = dr.zeros(mi.DirectionSample3f)
            ds.uv = mi.Point2f(u + 0.5 + ou - self.crop_offset[0], v + 0.5 + ov - self.crop_offset[1])
            ds.p = mi.Point3f(0.0)
            ds.d = -d
            ds.dist = dist
            ds.n = mi.Vector3f(0.0, 0.0, 1.0)
            ds.pdf = dr.select(d.z > 0, 1.0, 0.0)
            ds.delta = mi.Bool(True)
            w = self.inv_crop_area / (dist * dist)
            if c.vignetting:
                w = w * mi.Float(dr.square(dr.square(cos_t)))
            return ds, mi.Spectrum(dr.select(d.z > 0, w, 0.0))

        def normalised_of_position(self, x, y, z):
            """Distorted normalised coordinates of emitter positions (float32 arrays), exactly as
            ``sample_direction`` computes them; for the tests."""
            x64, y64, z64 = mi.Float64(mi.Float(x)), mi.Float64(mi.Float(y)), mi.Float64(mi.Float(z))
            n64 = dr.sqrt(x64 * x64 + y64 * y64 + z64 * z64)
            return self._to_normalised(x64 / n64, y64 / n64, z64 / n64)[:2]

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            # Camera rays (path tracers): pixel -> ideal direction by fixed-point undistortion,
            # then the aberration undone to first order (O(v^2/c^2) ~ 1e-9 rad). Stars are rendered
            # by light tracing, which does not use this.
            c = self.cfg
            crop = self.film().crop_size()
            u = sample2.x * float(crop[0]) + self.crop_offset[0] - 0.5
            v = sample2.y * float(crop[1]) + self.crop_offset[1] - 0.5
            x, y = kernels.undistort_xy((u - c.cx) / c.f_px, (v - c.cy) / c.f_px, c.dist, tilt=self.tilt)
            d = dr.normalize(mi.Vector3f(x, y, 1.0))
            if c.velocity_c is not None:
                vx, vy, vz = c.velocity_c
                dx, dy, dz = kernels.aberrate_xyz(d.x, d.y, d.z, (-vx, -vy, -vz), c.w2, self.xp)
                d = mi.Vector3f(dx, dy, dz)
            ray = mi.Ray3f(mi.Point3f(0.0), d)
            ray.time = time
            return ray, mi.Spectrum(1.0)

        def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
            ray, w = self.sample_ray(time, sample1, sample2, sample3, active)
            return mi.RayDifferential3f(ray), w

        def bbox(self):
            return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(0.0))

        def to_string(self):
            return "StellarframeSensor"

    return StellarframeSensor
