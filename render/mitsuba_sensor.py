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
- any other PSF (diffraction, defocus, jitter, field-varying; :mod:`stellarframe.scenes.psf_profile`):
  a cell of the star's field-ring table drawn by ``mi.DiscreteDistribution2D`` and a uniform place in
  the cell (the sample the distribution hands back, reused);
- intra-pixel response (pixel fill factor f < 1): the photon's weight is 1 / f^2 where it lands on the
  pixel's sensitive central square and 0 elsewhere;
- motion smear (:mod:`stellarframe.scenes.smear`): a third sample coordinate picks the sub-exposure,
  whose rotation turns the direction just before the pinhole.

(Mitsuba's ``gaussian`` reconstruction filter point-samples the Gaussian at pixel centres, does not
integrate over the pixel, and costs (8 sigma)^2 atomic adds per sample; a photon placed in the PSF
costs one, and for the same time gives ~5x less centroid variance.)

The importance weight ``1 / (dist^2 * crop_w * crop_h)`` (times cos^4 of the field angle when
vignetting is on) makes a star's splats add up to its electrons (see :mod:`.mitsuba_stars`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from stellarframe.scenes import kernels

from .drjit_arrays import DrJitArrays

__all__ = ["SensorConfig", "sensor_class"]


@dataclass(frozen=True, eq=False)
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
    sigma_px: float          # Gaussian PSF sigma (used when ``psf`` is None)
    vignetting: bool
    psf: object = None       # scenes.psf_profile.PsfModel, or None for the Gaussian
    rotations: np.ndarray = field(default_factory=lambda: np.eye(3)[None])  # (K, 3, 3) smear sub-exposures

    @property
    def smeared(self) -> bool:
        return len(self.rotations) > 1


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
            c = self.cfg
            if c.psf is not None:
                self.tables = [mi.DiscreteDistribution2D(t.mass.astype(np.float32)) for t in c.psf.tables]
                self.table_half = [float(t.half_px) for t in c.psf.tables]
                self.cell_px = float(c.psf.tables[0].cell_px)
            if c.smeared:
                self.rot = mi.Float(np.asarray(c.rotations, np.float64).reshape(-1).astype(np.float32))
                self.n_sub = len(c.rotations)
            self.tilt = kernels.tilt_coefficients(c.dist[12], c.dist[13]) if (c.dist[12] or c.dist[13]) else None

        def _to_normalised(self, dx, dy, dz, sub=None):
            c = self.cfg
            if c.velocity_c is not None:
                dx, dy, dz = kernels.aberrate_xyz(dx, dy, dz, c.velocity_c, c.w2, self.xp)
            if c.zenith is not None:
                dx, dy, dz = kernels.refract_xyz(dx, dy, dz, c.zenith, c.refa, c.refb, self.xp)
            if sub is not None:  # the smear sub-exposure's rotation (scenes/smear.py)
                m = [mi.Float64(dr.gather(mi.Float, self.rot, sub * 9 + k)) for k in range(9)]
                dx, dy, dz = (m[0] * dx + m[1] * dy + m[2] * dz, m[3] * dx + m[4] * dy + m[5] * dz,
                              m[6] * dx + m[7] * dy + m[8] * dz)
            inv_z = dr.rcp(dz)
            xd, yd = kernels.distort_xy(dx * inv_z, dy * inv_z, c.dist, self.tilt)
            return xd, yd, dz

        def _to_pixel(self, dx, dy, dz, sub=None):
            c = self.cfg
            xd, yd, cos_t = self._to_normalised(dx, dy, dz, sub)
            return c.f_px * xd + c.cx, c.f_px * yd + c.cy, cos_t

        def _table_offset(self, u, v, sample):
            """A PSF offset drawn from the star's field-ring table (px)."""
            c = self.cfg
            ou, ov = mi.Float(0.0), mi.Float(0.0)
            r2 = dr.square(u - c.cx) + dr.square(v - c.cy)
            ring = mi.Int32(dr.floor(r2 / c.psf.ring_r2_px2))
            for z, (dist, half) in enumerate(zip(self.tables, self.table_half)):
                idx, _, rest = dist.sample(mi.Point2f(sample.x, sample.y))
                mine = (ring == z) if z < len(self.tables) - 1 else (ring >= z)
                if z == 0:
                    mine = mine | (ring < 0)
                ou = dr.select(mine, (mi.Float(idx.x) + rest.x) * self.cell_px - half, ou)
                ov = dr.select(mine, (mi.Float(idx.y) + rest.y) * self.cell_px - half, ov)
            return ou, ov

        def pixel_of_points(self, x64, y64, z64, sub=None):
            """Pixel places (Float64 u, v; OpenCV's convention) and the cosine of the field angle of points
            (Float64 x, y, z, camera frame) seen from the camera: the forward model in float64."""
            n64 = dr.sqrt(x64 * x64 + y64 * y64 + z64 * z64)
            return self._to_pixel(x64 / n64, y64 / n64, z64 / n64, sub)

        def photon_place(self, u_whole, u_frac, v_whole, v_frac, ring_u, ring_v, cos_t, sample):
            """Where a photon of a star at pixel (u_whole + u_frac, v_whole + v_frac) lands on the crop (Mitsuba's
            film coordinates, Point2f) and its weight (fill factor x vignetting).

            The place is split into an integral part (exact in float32) and a fraction so that the float32 sum
            rounds differently for every photon instead of moving the star: a star at u ~ 4000 px held as one
            float32 would move by up to 2.4e-4 px. ``ring_u, ring_v``: the place that picks the PSF's field ring
            (the star's mid-exposure place); ``sample``: the PSF's 2-D sample (x, y)."""
            c = self.cfg
            if c.psf is not None:
                ou, ov = self._table_offset(ring_u, ring_v, sample)
            else:  # Box-Muller: a Gaussian offset of the PSF's sigma
                r = c.sigma_px * dr.sqrt(-2.0 * dr.log(dr.maximum(1.0 - sample.x, 1e-30)))
                phi = 2.0 * math.pi * sample.y
                ou, ov = r * dr.cos(phi), r * dr.sin(phi)
            uv = mi.Point2f((u_frac + ou + 0.5) + (u_whole - self.crop_offset[0]),
                            (v_frac + ov + 0.5) + (v_whole - self.crop_offset[1]))
            w = mi.Float(1.0)
            if c.psf is not None and c.psf.fill_factor < 1.0:
                # Mitsuba's pixel i spans [i, i + 1): the sensitive square is its middle f x f
                half_f = 0.5 * c.psf.fill_factor
                fu = uv.x - dr.floor(uv.x) - 0.5
                fv = uv.y - dr.floor(uv.y) - 0.5
                live = (dr.abs(fu) < half_f) & (dr.abs(fv) < half_f)
                w = dr.select(live, 1.0 / (c.psf.fill_factor * c.psf.fill_factor), 0.0)
            if c.vignetting:
                w = w * dr.square(dr.square(cos_t))
            return uv, w

        def sample_direction(self, it, sample, active=True):
            c = self.cfg
            p = it.p
            dist = dr.norm(p)
            d = p / dist
            # The mapping runs in float64: float32 would cost ~1.5e-4 px at f = 3000 px. Stars sit at
            # Z = D exactly with X, Y = D tan(angle), so their float32 positions are good to half an
            # ulp of X/Z (< 5e-5 px at f = 3000 px).
            x64, y64, z64 = mi.Float64(p.x), mi.Float64(p.y), mi.Float64(p.z)
            u64, v64, cos_t = self.pixel_of_points(x64, y64, z64)
            ring_u, ring_v = mi.Float(u64), mi.Float(v64)  # the field ring: the star's mid-exposure place
            if c.smeared:
                sub = dr.minimum(mi.UInt32(dr.floor(sample.z * self.n_sub)), self.n_sub - 1)
                u64, v64, cos_t = self.pixel_of_points(x64, y64, z64, sub)
            uw, vw = dr.floor(u64), dr.floor(v64)
            uv, w = self.photon_place(mi.Float(uw), mi.Float(u64 - uw), mi.Float(vw), mi.Float(v64 - vw), ring_u, ring_v,
                                      mi.Float(cos_t), sample)
            ds = dr.zeros(mi.DirectionSample3f)
            ds.uv = uv
            ds.p = mi.Point3f(0.0)
            ds.d = -d
            ds.dist = dist
            ds.n = mi.Vector3f(0.0, 0.0, 1.0)
            ds.pdf = dr.select(d.z > 0, 1.0, 0.0)
            ds.delta = mi.Bool(True)
            w = w * self.inv_crop_area / (dist * dist)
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
