"""``stellarlight``: a light-tracing integrator for star fields, written in Python on Mitsuba's API.

Mitsuba's ``ptracer`` picks an emitter at random for each light path, so a star's flux carries
binomial noise (~1/sqrt(paths per star)), and places the path's sensor sample independently, so the
centroid carries sigma/sqrt(paths) noise; it also traces a ray per path that a star field never
needs. This integrator keeps the physics of ``ptracer``'s directly-visible-emitter step (sample a
point on an emitter, connect it to the sensor with ``Sensor.sample_direction``, splat into the
``ImageBlock``) and changes only how paths are allotted:

- path k belongs to emitter k mod n: every star gets the same number of paths and its flux is
  exact (each path carries flux / paths);
- the sensor's 2-D sample for path k is point j = k div n of a rank-1 lattice (the R2 sequence,
  Roberts 2018, in 32-bit fixed point) with a random Cranley-Patterson shift per star: the PSF of
  every star is sampled by a low-discrepancy set, so the centroid error falls about as 1/paths
  rather than 1/sqrt(paths). A smeared frame needs a third coordinate (the sub-exposure,
  scenes/smear.py): then the three come from the R3 sequence (the same construction with the root of
  x^4 = x + 1), so PSF place and time are spread jointly.

The emitters are the scene's ``disk`` area emitters; their positions come from
``Emitter.sample_position`` (a vectorised virtual call). The integrator's total: each star's splats
add up to its flux (the sensor's importance 1 / (dist^2 crop area) times the emitter's radiance
times its area gives flux per unit path, divided here by the star's path count).

Each star's place is mapped once: its emitter's centre goes through the sensor's float64 forward
model (``pixel_of_points``), with the map's gradient by central differences, and each path's point
(``Emitter.sample_position``) moves from there by the gradient times its offset from the centre (a
disk of 0.01 px, over which the first-order term is exact to ~1e-8 px). The forward model per path,
``Sensor.sample_direction``, stays as the reference route (``StellarLightConfig.per_path_mapping``);
the tests hold the two to the same centroids and fluxes.

Its ``render`` (what ``mi.render`` calls) runs the same paths as ``sample`` but accumulates them
into a one-channel image with ``dr.scatter_reduce`` instead of the film's ``ImageBlock``: the block
keeps four channels per pixel and adds them atomically, which cost 3/4 of a 2048^2 frame's light
tracing (kernel 330 ms of the 16.8 M paths at spp 4; 120 ms with the same block expanded). The
image is expanded per thread (``dr.ReduceMode.Expand``: no atomics) while its copies fit
``EXPAND_BUDGET_BYTES``, else added atomically; either way each photon lands in the pixel that
contains it, as the film's ``box`` filter puts it (Dr.Jit's reduction modes: drjit's ``ReduceMode``
documentation). A photon outside the crop is dropped, as the block drops it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["StellarLightConfig", "integrator_class", "R2_A1", "R2_A2", "R3_A", "EXPAND_BUDGET_BYTES"]

#: the most memory the per-thread copies of the image may take (a 4096^2 float32 frame on 2 threads:
#: 134 MB; on 16 threads the copies would take 1.1 GB and the reduction goes atomic instead)
EXPAND_BUDGET_BYTES = 256 * 2**20

_PLASTIC = 1.324717957244746025960908854
R2_A1 = 1.0 / _PLASTIC
R2_A2 = 1.0 / _PLASTIC**2
#: the R3 sequence's generalised golden ratio, the real root of x^4 = x + 1
_PHI3 = 1.220744084605759475361685349
R3_A = (1.0 / _PHI3, 1.0 / _PHI3**2, 1.0 / _PHI3**3)


@dataclass(frozen=True, eq=False)
class StellarLightConfig:
    """``shifts_u32`` (n, 2 or 3): each star's Cranley-Patterson shift in 32-bit fixed point, one per
    sample coordinate (3: the sensor needs a sub-exposure coordinate too);
    ``star_flux_e`` (n,): each star's electrons, in the order of the scene's emitters."""

    shifts_u32: np.ndarray
    star_flux_e: np.ndarray
    #: map every path's point through ``Sensor.sample_direction`` (the float64 forward model per path)
    #: instead of each star's linearised place: the reference the tests hold the fast route to
    per_path_mapping: bool = False


def integrator_class() -> type:
    """The ``stellarlight`` integrator's class for the current variant (constructor ``(props, cfg)``,
    cfg a :class:`StellarLightConfig`); register it through
    :class:`~stellarframe.render.mitsuba_plugins.PluginRegistry`."""
    import drjit as dr
    import mitsuba as mi

    def fixed(a):
        return int(round(a * 2**32)) & 0xFFFFFFFF

    class StellarLight(mi.AdjointIntegrator):
        def __init__(self, props, cfg: StellarLightConfig):
            mi.AdjointIntegrator.__init__(self, props)
            shifts = np.asarray(cfg.shifts_u32, np.uint32)
            flux = np.asarray(cfg.star_flux_e, np.float64)
            self.dims = shifts.shape[1]
            self.shifts = [mi.UInt32(shifts[:, k]) for k in range(self.dims)]
            self.steps = [fixed(a) for a in ((R2_A1, R2_A2) if self.dims == 2 else R3_A)]
            self.flux = mi.Float(flux.astype(np.float32))
            self.per_path_mapping = bool(cfg.per_path_mapping)

        def _star_places(self, scene, sensor, time):
            """Each star's place, linearised about its emitter's centre (one entry per star, or per star and
            sub-exposure of a smeared frame: index star * K + sub): (centre Point3f, u and v as integral part
            and fraction, their gradients (3,) in px per world unit, the field ring's place, cos of the field
            angle). The emitter disk subtends 0.01 px, over which the first-order term is exact to ~1e-8 px,
            so the float64 forward model runs once per star instead of once per path."""
            n = len(scene.emitters())
            k_sub = sensor.n_sub if sensor.cfg.smeared else 1
            i = dr.arange(mi.UInt32, n * k_sub)
            star = i // k_sub
            emitter = dr.gather(mi.EmitterPtr, scene.emitters_dr(), star)
            # the disk's centre: its sample (0.5, 0.5) (the concentric map's origin)
            centre = emitter.sample_position(time, mi.Point2f(0.5, 0.5))[0].p
            x, y, z = mi.Float64(centre.x), mi.Float64(centre.y), mi.Float64(centre.z)
            sub = (i % k_sub) if k_sub > 1 else None
            u, v, cos_t = sensor.pixel_of_points(x, y, z, sub)
            ring_u, ring_v = (mi.Float(a) for a in sensor.pixel_of_points(x, y, z)[:2])
            h = 1e-4 * dr.sqrt(x * x + y * y + z * z)  # central differences; the map's scale is the distance
            grads = []
            for e in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
                up, vp, _ = sensor.pixel_of_points(x + e[0] * h, y + e[1] * h, z + e[2] * h, sub)
                um, vm, _ = sensor.pixel_of_points(x - e[0] * h, y - e[1] * h, z - e[2] * h, sub)
                grads.append((mi.Float((up - um) / (2 * h)), mi.Float((vp - vm) / (2 * h))))
            uw, vw = dr.floor(u), dr.floor(v)
            places = (centre, mi.Float(uw), mi.Float(u - uw), mi.Float(vw), mi.Float(v - vw),
                      [g[0] for g in grads], [g[1] for g in grads], ring_u, ring_v, mi.Float(cos_t))
            dr.eval(places)
            return places

        def _paths(self, scene, sensor, sampler):
            """Every light path of the wavefront: (film position, value in e-, active)."""
            n = len(scene.emitters())
            pos_sample = sampler.next_2d()
            n_paths = dr.width(pos_sample.x)  # the wavefront: film pixels x spp
            k = dr.arange(mi.UInt32, n_paths)
            star = k % n
            j = k // n
            per_star = n_paths // n + dr.select(star < (n_paths % n), 1, 0)
            # rank-1 lattice in 32-bit fixed point: integer products wrap modulo 2^32
            q = [mi.Float((dr.gather(mi.UInt32, sh, star) + j * a) >> 8) * (1.0 / 2**24)
                 for sh, a in zip(self.shifts, self.steps)]
            time = sensor.shutter_open()
            if self.per_path_mapping:
                emitter = dr.gather(mi.EmitterPtr, scene.emitters_dr(), star)
                ps = emitter.sample_position(time, pos_sample)[0]
                si = dr.zeros(mi.SurfaceInteraction3f)
                si.p, si.n, si.time = ps.p, ps.n, ps.time
                ds, weight = sensor.sample_direction(si, mi.Point3f(q[0], q[1], q[2] if self.dims == 3 else 0.0))
                # the sensor's weight is 1 / (dist^2 crop area) x (fill, vignetting): keep the latter
                crop = sensor.film().crop_size()
                geom = ds.dist * ds.dist * float(crop[0]) * float(crop[1])
                return ds.uv, dr.gather(mi.Float, self.flux, star) / mi.Float(per_star) * weight[0] * geom, ds.pdf > 0
            centre, uw, uf, vw, vf, du, dv, ring_u, ring_v, cos_t = self._star_places(scene, sensor, time)
            idx = star
            if sensor.cfg.smeared:  # the third coordinate picks the sub-exposure (scenes/smear.py)
                idx = star * sensor.n_sub + dr.minimum(mi.UInt32(dr.floor(q[2] * sensor.n_sub)), sensor.n_sub - 1)
            emitter = dr.gather(mi.EmitterPtr, scene.emitters_dr(), star)
            p = emitter.sample_position(time, pos_sample)[0].p
            # the sampled point's offset from its disk's centre: a difference of nearby float32s, exact
            c = dr.gather(mi.Point3f, centre, idx)
            off = [p.x - c.x, p.y - c.y, p.z - c.z]
            g_u = [dr.gather(mi.Float, a, idx) for a in du]
            g_v = [dr.gather(mi.Float, a, idx) for a in dv]
            u_frac = dr.gather(mi.Float, uf, idx) + g_u[0] * off[0] + g_u[1] * off[1] + g_u[2] * off[2]
            v_frac = dr.gather(mi.Float, vf, idx) + g_v[0] * off[0] + g_v[1] * off[1] + g_v[2] * off[2]
            cos_i = dr.gather(mi.Float, cos_t, idx)
            uv, w = sensor.photon_place(dr.gather(mi.Float, uw, idx), u_frac, dr.gather(mi.Float, vw, idx), v_frac,
                                        dr.gather(mi.Float, ring_u, idx), dr.gather(mi.Float, ring_v, idx), cos_i,
                                        mi.Point2f(q[0], q[1]))
            # each path carries its share of the star's flux (the sensor's importance, 1 / (dist^2 crop area),
            # times the emitter's L A gives flux per unit path: sample_direction's weight, without its geometry)
            value = dr.gather(mi.Float, self.flux, star) / mi.Float(per_star) * w
            return uv, value, cos_i > 0

        def sample(self, scene, sensor, sampler, block, sample_scale):
            uv, value, active = self._paths(scene, sensor, sampler)
            block.put(uv + mi.Vector2f(block.offset()), dr.zeros(mi.SurfaceInteraction3f).wavelengths,
                      mi.Spectrum(value), mi.Float(1.0), mi.Float(0.0), active)

        def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
            """The crop's expected electrons, TensorXf (crop height, crop width, 1), as the film develops it."""
            if not develop:
                raise ValueError("StellarLight renders developed images only")
            if isinstance(sensor, int):
                sensor = scene.sensors()[sensor]
            w, h = (int(c) for c in sensor.film().crop_size())
            sampler = sensor.sampler().clone()
            if spp:
                sampler.set_sample_count(int(spp))
            spp = sampler.sample_count()
            sampler.set_samples_per_wavefront(spp)
            sampler.seed(seed, w * h * spp)
            uv, value, active = self._paths(scene, sensor, sampler)
            inside = active & (uv.x >= 0) & (uv.x < w) & (uv.y >= 0) & (uv.y < h)
            pixel = mi.UInt32(dr.clip(dr.floor(uv.y), 0, h - 1)) * w + mi.UInt32(dr.clip(dr.floor(uv.x), 0, w - 1))
            image = dr.zeros(mi.Float, w * h)
            mode = (dr.ReduceMode.Expand if 4 * w * h * dr.thread_count() <= EXPAND_BUDGET_BYTES
                    else dr.ReduceMode.Auto)
            dr.scatter_reduce(dr.ReduceOp.Add, image, value, pixel, inside, mode=mode)
            out = mi.TensorXf(image, shape=(h, w, 1))
            if evaluate:
                dr.eval(out)
            return out

        def to_string(self):
            return "StellarLight"

    return StellarLight
