"""Terrain frames in Mitsuba 3: a frame-camera sensor that runs the forward model backwards.

The sensor (``stellarframe_frame``) maps each film sample to a world ray:

    Mitsuba film sample -> scan pixel (u, v) (OpenCV convention: minus 0.5, plus the tile offset)
      -> plate (x, y) mm: scanner and film deformation inverted exactly on a pixel grid (NumPy,
         :meth:`FrameCamera.plate_from_pixel`) and interpolated bilinearly (error < 1e-6 um for
         fields that vary over millimetres)
      -> reseau transmission at (x, y) (the register glass lies in the focal plane)
      -> (x, y) minus the image motion at the sample's exposure time (the shutter spans [0, 1))
      -> :meth:`FrameCamera.ray_from_plate` in Dr.Jit float64: undistortion, camera -> local,
         inverse Lorentz aberration, refraction (ray trace table) -> a ray from the top of the relief

so that the rendered ground, landmarks and reseau and their ``truth.csv`` rows share one model.
The scene is a heightfield mesh of the DEM crop the tile sees (WGS84 ellipsoid + height, in the
local frame), a ``bitmap`` albedo of the matching texture crop, disk landmark targets (white on a black disk of 3x the diameter),
and the
Sun as a ``directional`` emitter of irradiance pi, so a pixel's value is albedo x cos(incidence) x
reseau transmission (1 = a white Lambertian surface under a zenith Sun). The ``direct`` integrator
with one emitter sample has no Monte Carlo noise on the lighting (the Sun is a delta light); the
samples integrate over the pixel (box filter) and the exposure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stellarframe.scenes.errors import SceneError
from stellarframe.scenes.earth import ecef_from_geodetic
from stellarframe.scenes.terrain_frame import TARGET_LIFT_M, TerrainFrame  # noqa: F401
from .drjit_arrays import DrJitArrays
from .mitsuba_plugins import PluginRegistry
from .variant import use_vector_variant

__all__ = ["GRID_PX", "render_tile"]

#: spacing of the pixel grid on which scanner and film are inverted: bilinear interpolation of
#: fields that vary over >= 20 mm errs by < 1e-3 um at 16 px of 100 um (tested at 5 um too)
GRID_PX = 16


@dataclass(frozen=True, eq=False)
class TileConfig:
    """What the frame sensor needs for one tile: the frame model, the window and the inverted pixel grid."""

    frame: TerrainFrame
    u0: int
    v0: int
    width: int
    height: int
    grid_u0: float
    grid_v0: float
    grid_nx: int
    grid_ny: int
    plate_x: np.ndarray  # (ny * nx,) mm
    plate_y: np.ndarray
    vignetting: bool


def frame_sensor_class() -> type:
    """The frame sensor's class for the current variant (constructor ``(props, cfg)``, cfg a
    :class:`TileConfig`); register it through :class:`~stellarframe.render.mitsuba_plugins.PluginRegistry`."""
    import drjit as dr
    import mitsuba as mi

    class FrameSensor(mi.Sensor):
        def __init__(self, props, cfg: TileConfig):
            mi.Sensor.__init__(self, props)
            self.cfg = cfg
            self.xp = DrJitArrays()
            self.m_needs_sample_3 = False
            c = self.cfg
            self.px = mi.Float64(c.plate_x)
            self.py = mi.Float64(c.plate_y)
            # the window's grid as opaque variables, not literals: every window of a frame then traces the same
            # kernel, which Dr.Jit compiles once (a literal per window cost a ~1 s LLVM build per window)
            self.grid_u0 = dr.opaque(mi.Float64, c.grid_u0)
            self.grid_v0 = dr.opaque(mi.Float64, c.grid_v0)
            self.grid_nx = dr.opaque(mi.UInt32, c.grid_nx)
            self.grid_ix_max = dr.opaque(mi.Float64, c.grid_nx - 2)
            self.grid_iy_max = dr.opaque(mi.Float64, c.grid_ny - 2)
            r = c.frame.camera.reseau
            if r is not None:
                self.rx = mi.Float64(np.ascontiguousarray(r.true_mm[:, 0]))
                self.ry = mi.Float64(np.ascontiguousarray(r.true_mm[:, 1]))

        def _gather_reseau(self, idx):
            ii = mi.UInt32(idx)
            return dr.gather(mi.Float64, self.rx, ii), dr.gather(mi.Float64, self.ry, ii)

        def _plate(self, u, v):
            gx = (u - self.grid_u0) / GRID_PX
            gy = (v - self.grid_v0) / GRID_PX
            ix = dr.clip(dr.floor(gx), 0, self.grid_ix_max)
            iy = dr.clip(dr.floor(gy), 0, self.grid_iy_max)
            fx, fy = gx - ix, gy - iy
            i00 = mi.UInt32(iy) * self.grid_nx + mi.UInt32(ix)
            i01, i10 = i00 + 1, i00 + self.grid_nx
            i11 = i10 + 1
            out = []
            for arr in (self.px, self.py):
                a = dr.gather(mi.Float64, arr, i00)
                b = dr.gather(mi.Float64, arr, i01)
                cc = dr.gather(mi.Float64, arr, i10)
                d = dr.gather(mi.Float64, arr, i11)
                top = a + (b - a) * fx
                bot = cc + (d - cc) * fx
                out.append(top + (bot - top) * fy)
            return out

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            c = self.cfg
            # Mitsuba film samples span the tile; its pixel centres are at i + 0.5, OpenCV's at i
            u = mi.Float64(sample2.x) * c.width + (c.u0 - 0.5)
            v = mi.Float64(sample2.y) * c.height + (c.v0 - 0.5)
            return self.ray_at(u, v, time)

        def ray_at(self, u, v, time):
            """The ray and its weight (reseau transmission, vignetting) of scan place (u, v) (Float64, OpenCV
            pixels of the whole frame) at exposure time ``time`` (Float, [0, 1))."""
            c = self.cfg
            cam = c.frame.camera
            x, y = self._plate(u, v)
            if cam.reseau is not None:
                # the reseau's exact coverage of this sample's pixel (see FrameCamera.reseau_transmission)
                iu, iv = dr.floor(u + 0.5), dr.floor(v + 0.5)
                xl, yl = self._plate(iu - 0.5, iv)
                xr, yr = self._plate(iu + 0.5, iv)
                xt, yt = self._plate(iu, iv - 0.5)
                xb, yb = self._plate(iu, iv + 0.5)
                hx = 0.5 * dr.sqrt(dr.square(xr - xl) + dr.square(yr - yl))
                hy = 0.5 * dr.sqrt(dr.square(xb - xt) + dr.square(yb - yt))
                trans = cam.reseau_transmission(0.5 * (xl + xr), 0.5 * (yt + yb), hx, hy, self.xp, self._gather_reseau)
            else:
                trans = mi.Float64(1.0)
            # the exposure time: the shutter is open over [0, 1) (Mitsuba draws it only when the
            # shutter time is positive; ``sample1`` is the wavelength sample, 0 in mono variants)
            t = mi.Float64(time)
            (ox, oy, oz), (dx, dy, dz) = cam.ray_from_plate(x, y, t, self.xp)
            ray = mi.Ray3f(mi.Point3f(mi.Float(ox), mi.Float(oy), mi.Float(oz)),
                           mi.Vector3f(mi.Float(dx), mi.Float(dy), mi.Float(dz)))
            ray.time = time
            w = mi.Float(trans)
            if c.vignetting:
                xn = (x - cam.x0_mm) / cam.f_mm
                yn = (y - cam.y0_mm) / cam.f_mm
                c2 = 1.0 / (1.0 + xn * xn + yn * yn)
                w = w * mi.Float(c2 * c2)
            return ray, mi.Spectrum(w)

        def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
            ray, w = self.sample_ray(time, sample1, sample2, sample3, active)
            return mi.RayDifferential3f(ray), w

        def bbox(self):
            return mi.ScalarBoundingBox3f()

        def to_string(self):
            return "StellarframeFrameSensor"

    return FrameSensor


def _grid(frame: TerrainFrame, u0, v0, w, h):
    gu0, gv0 = u0 - 0.5 - GRID_PX, v0 - 0.5 - GRID_PX
    nx = int(math.ceil((w + 2 * GRID_PX) / GRID_PX)) + 1
    ny = int(math.ceil((h + 2 * GRID_PX) / GRID_PX)) + 1
    gu = gu0 + GRID_PX * np.arange(nx)
    gv = gv0 + GRID_PX * np.arange(ny)
    U, V = np.meshgrid(gu, gv)
    x, y = frame.camera.plate_from_pixel(U.ravel(), V.ravel())
    return gu0, gv0, nx, ny, x, y


def _mesh(frame: TerrainFrame, fp: tuple):
    """The DEM crop over footprint ``fp`` as a Mitsuba mesh with albedo texture coordinates."""
    import mitsuba as mi

    src, g = frame.source, frame.camera.geom
    dem, alb = src.dem, src.albedo
    lat_min, lat_max, lon_min, lon_max = fp
    r0f, c0f = dem.index_of(lat_max, lon_min)
    r1f, c1f = dem.index_of(lat_min, lon_max)
    r0, r1 = int(math.floor(r0f)) - 1, int(math.ceil(r1f)) + 2
    c0, c1 = int(math.floor(c0f)) - 1, int(math.ceil(c1f)) + 2
    if hasattr(dem, "data") and dem.data is not None:
        if r0 < 0 or c0 < 0 or r1 > dem.n_rows or c1 > dem.n_cols:
            raise SceneError("the DEM does not cover the ground this tile sees (its shadow margin included)",
                             file=frame.scene.source, table="terrain", key="dem")
    hgt = dem.crop(r0, r1, c0, c1)
    rows = np.arange(r0, r1)
    cols = np.arange(c0, c1)
    lat, lon = dem.latlon(rows, cols)
    LAT, LON = np.meshgrid(np.radians(lat), np.radians(lon), indexing="ij")
    ecef = ecef_from_geodetic(LAT, LON, hgt)
    local = g.local_from_ecef(ecef.reshape(-1, 3))
    nr, nc = hgt.shape
    idx = np.arange(nr * nc).reshape(nr, nc)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)]).astype(np.uint32)
    # albedo crop covering the DEM crop (+1 texel each side for bilinear filtering)
    ar0f, ac0f = alb.index_of(lat[0], lon[0])
    ar1f, ac1f = alb.index_of(lat[-1], lon[-1])
    ar0, ar1 = int(math.floor(ar0f)) - 1, int(math.ceil(ar1f)) + 2
    ac0, ac1 = int(math.floor(ac0f)) - 1, int(math.ceil(ac1f)) + 2
    if hasattr(alb, "data") and alb.data is not None:
        ar0, ac0 = max(ar0, 0), max(ac0, 0)
        ar1, ac1 = min(ar1, alb.n_rows), min(ac1, alb.n_cols)
    tex = alb.crop(ar0, ar1, ac0, ac1).astype(np.float32)
    th, tw = tex.shape
    fr, fc = alb.index_of(LAT.ravel() * 0 + np.repeat(lat, nc), np.tile(lon, nr))
    # Mitsuba's bitmap puts texel (i, j) centre at uv = ((j + 0.5) / W, (i + 0.5) / H), row 0 at v = 0
    uv = np.stack([(fc - ac0 + 0.5) / tw, (fr - ar0 + 0.5) / th], axis=1)
    bsdf = mi.load_dict({"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {
        "type": "bitmap", "bitmap": mi.Bitmap(tex), "raw": True, "filter_type": "bilinear", "wrap_mode": "clamp"}}})
    props = mi.Properties()
    props["bsdf"] = bsdf
    # two vertices no face uses, at the corners of the whole frame's ground box: every tile's and window's scene
    # then has the frame's bounds, which Mitsuba's directional emitter bakes into the kernel (its bounding
    # sphere): one kernel for all of a frame's tiles and windows instead of an LLVM build (~1 s) for each
    local = np.concatenate([local, _frame_ground_box_local(frame)])
    uv = np.concatenate([uv, np.full((2, 2), 0.5)])
    mesh = mi.Mesh("terrain", nr * nc + 2, faces.shape[0], props, has_vertex_normals=False, has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(local.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(faces.ravel())
    params["vertex_texcoords"] = mi.Float(uv.astype(np.float32).ravel())
    params.update()
    return mesh, tex


#: the frame's ground box: this many DEM spacings beyond the whole frame's footprint (a tile's crop reaches 2 spacings
#: and its cells' rounding 2 more) ...
GROUND_BOX_MARGIN_SPACINGS = 6.0
#: ... and this far below and above the ground's lowest and highest heights, m
GROUND_BOX_PAD_M = 1000.0


def _frame_ground_box_local(frame: TerrainFrame) -> np.ndarray:
    """(2, 3) float: the lowest and highest corner, in the frame's local system (m), of a cube about its origin
    that holds every tile's DEM crop: the whole frame's footprint (:data:`GROUND_BOX_MARGIN_SPACINGS` beyond)
    from the lowest to the highest ground height (:data:`GROUND_BOX_PAD_M` beyond), the Earth's curvature
    included (a 5 x 5 grid of the footprint at both heights), its half-side rounded up to a power of two."""
    cam = frame.scene.camera
    lat_min, lat_max, lon_min, lon_max = frame.footprint_deg(
        (0, 0, cam.width_px, cam.height_px), margin_m=GROUND_BOX_MARGIN_SPACINGS * frame.scene.terrain.dem_spacing_m)
    lat, lon = np.meshgrid(np.linspace(lat_min, lat_max, 5), np.linspace(lon_min, lon_max, 5), indexing="ij")
    corners = [ecef_from_geodetic(np.radians(lat), np.radians(lon), np.full(lat.shape, h))
               for h in (frame.source.h_min_m - GROUND_BOX_PAD_M, frame.source.h_max_m + GROUND_BOX_PAD_M)]
    local = frame.camera.geom.local_from_ecef(np.concatenate(corners).reshape(-1, 3))
    # a cube about the local origin whose half-side is the next power of two: the same for every exposure and
    # trial of a scene (their boxes differ by kilometres), so the same kernel
    half_m = 2.0 ** math.ceil(math.log2(float(np.max(np.abs(local))) + GROUND_BOX_PAD_M))
    return np.array([[-half_m] * 3, [half_m] * 3])


#: sides of the polygon a landmark's disk is rendered as: its edge is within 5e-5 of the radius of the disk of the
#: same area (1.8 cm on a 700 m target, 0.004 px at a 5 um scan)
TARGET_POLYGON_SIDES = 256


def _disks_mesh(name: str, centres: np.ndarray, e1: np.ndarray, e2: np.ndarray, radius_m: float, albedo: float):
    """Flat disks (centres (n, 3) m, in-plane unit axes e1, e2 (n, 3)) as one Mitsuba mesh: regular polygons of
    :data:`TARGET_POLYGON_SIDES` with the disk's area, a fan about each centre, two-sided diffuse ``albedo``.

    Why a mesh and not Mitsuba's ``disk``: a disk's placement is compiled into the kernel as constants, so every
    trial's landmarks (and every set of them a window sees) would need its own LLVM build (~1 s); a mesh's
    vertices are data, and one kernel serves every trial."""
    import mitsuba as mi

    n, k = len(centres), TARGET_POLYGON_SIDES
    r_poly = radius_m * math.sqrt(2.0 * math.pi / (k * math.sin(2.0 * math.pi / k)))
    ang = 2.0 * math.pi * np.arange(k) / k
    rim = (centres[:, None, :] + r_poly * (np.cos(ang)[None, :, None] * e1[:, None, :]
                                           + np.sin(ang)[None, :, None] * e2[:, None, :]))
    verts = np.concatenate([centres[:, None, :], rim], axis=1).reshape(-1, 3)
    base = (k + 1) * np.arange(n)[:, None]
    j = np.arange(k)[None, :]
    faces = np.stack([base + 0 * j, base + 1 + j, base + 1 + (j + 1) % k], axis=-1).reshape(-1, 3).astype(np.uint32)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {
        "type": "uniform", "value": float(albedo)}}})
    mesh = mi.Mesh(name, verts.shape[0], faces.shape[0], props, has_vertex_normals=False, has_vertex_texcoords=False)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(verts.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(faces.ravel())
    params.update()
    return mesh


def render_tile(frame: TerrainFrame, window: tuple, *, spp: int | None = None, seed: int = 0,
                sampler: str | None = None, timings: dict | None = None) -> tuple[np.ndarray, str]:
    """Noise-free relative exposure of a pixel window (u0, v0, w, h), (h, w) float32, and the variant.

    ``timings``, when given, receives ``setup_s`` (grid inversion, DEM/texture crop, mesh, scene)
    and ``render_s`` (Mitsuba's render).
    """
    import time

    t_start = time.perf_counter()
    scene = frame.scene
    variant = use_vector_variant(scene)
    import mitsuba as mi

    u0, v0, w, h = (int(x) for x in window)
    gu0, gv0, nx, ny, px, py = _grid(frame, u0, v0, w, h)
    tile_cfg = TileConfig(frame, u0, v0, w, h, gu0, gv0, nx, ny, px, py, scene.optics.vignetting == "cos4")
    fp = frame.footprint_deg((u0, v0, w, h), margin_m=2.0 * scene.terrain.dem_spacing_m)
    mesh, tex = _mesh(frame, fp)
    g = frame.camera.geom
    d = {
        "type": "scene",
        "integrator": {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0},
        "sensor": {"shutter_open": 0.0, "shutter_close": 1.0,
                   "film": {"type": "hdrfilm", "width": w, "height": h, "pixel_format": "luminance",
                            "component_format": "float32", "rfilter": {"type": "box"}, "sample_border": False},
                   "sampler": {"type": sampler or scene.render.sampler, "sample_count": int(spp or scene.render.spp)}},
        "sun": {"type": "directional", "direction": (-g.sun_local).tolist(), "irradiance": {"type": "uniform",
                                                                                          "value": math.pi}},
        "terrain": mesh,
    }
    lm = frame.landmarks
    t = scene.terrain
    if len(lm.ids):
        # every landmark in every tile and window (not only those it may see): the same shapes, so the same kernel
        e1, e2 = np.asarray(lm.east_local, float), np.asarray(lm.north_local, float)
        up = np.cross(e1, e2)
        c = np.asarray(lm.local_m, float)
        d["targets"] = _disks_mesh("targets", c, e1, e2, 0.5 * lm.size_m, t.landmark_albedo)
        d["surrounds"] = _disks_mesh("surrounds", c - 0.5 * TARGET_GAP_M * up, e1, e2, 1.5 * lm.size_m,
                                     t.surround_albedo)
    with PluginRegistry() as plugins:
        d["sensor"]["type"] = plugins.add("sensor", frame_sensor_class, tile_cfg)
        mscene = mi.load_dict(d)
        t_setup = time.perf_counter()
        out = _render_pixels(mscene, (u0, v0, w, h), int(spp or scene.render.spp), int(seed) % 2**32,
                             sampler or scene.render.sampler, scene)
    if timings is not None:
        timings.update(setup_s=t_setup - t_start, render_s=time.perf_counter() - t_setup)
    return out, variant


#: the terrain's pixel samplers: samples drawn independently, or jittered in strata (a square sample count: strata
#: of the pixel, and the exposure time in as many strata visited in a scrambled order)
PIXEL_SAMPLERS = ("independent", "stratified")
#: TEA rounds of the sample hash (Mitsuba seeds its samplers with 4; 8 pass the avalanche tests of Zafar et al.)
TEA_ROUNDS = 8
#: the prime stride of the exposure-time strata (stratified sampler)
TIME_STRATUM_STRIDE = 7919
#: odd 32-bit constants that spread the sample index over the hash's inputs
_SPREAD = (0x9E3779B9, 0x85EBCA6B, 0xC2B2AE35)


def _render_pixels(mscene, window: tuple, spp: int, key: int, sampler: str, scene) -> np.ndarray:
    """The developed image (h, w) float32 of a terrain scene over scan ``window`` (u0, v0, w, h): the mean of
    ``spp`` samples per pixel (a box filter; what ``mi.render`` gives with this film), each sample's place in its
    pixel and its exposure time a hash of (``key``, the scan pixel, the sample's index).

    Why not ``mi.render``: Mitsuba's samplers number a render's samples by their place in the film, so a window
    and the tile that holds the same pixels draw different sample places. Addressed by the frame's own pixel,
    a window read out with the frame's key, sampler and sample count has the frame's pixels exactly, noise
    and all (docs/targets.md "Terrain frames"), and tiles, windows and workers agree in any order. The light is
    Mitsuba's: each ray comes from the frame sensor (``ray_at``, float64) and its radiance from the scene's
    ``direct`` integrator; the Sun is a delta light, so the integrator's own sampler draws nothing that matters
    (it is seeded with ``key`` all the same)."""
    import drjit as dr
    import mitsuba as mi

    if sampler not in PIXEL_SAMPLERS:
        raise SceneError(f"render.sampler {sampler!r}: a terrain frame is sampled pixel by pixel, with one of "
                         f"{', '.join(PIXEL_SAMPLERS)}", file=scene.source, table="render", key="sampler")
    u0, v0, w, h = (int(x) for x in window)
    sensor = mscene.sensors()[0]
    n = w * h * spp
    lane = dr.arange(mi.UInt32, n)
    pixel, s = lane // spp, lane % spp
    # the window's place, width and key as opaque variables: one kernel for every window of a frame (literals
    # would make Dr.Jit build a kernel per window, ~1 s of LLVM each)
    width = dr.opaque(mi.UInt32, w)
    col = pixel % width + dr.opaque(mi.UInt32, u0 % 2**32)
    row = pixel // width + dr.opaque(mi.UInt32, v0 % 2**32)
    # the pixel's own two words: its row under the key, then its column under that
    r0, r1 = mi.sample_tea_32(row, dr.opaque(mi.UInt32, key), TEA_ROUNDS)
    p0, p1 = mi.sample_tea_32(col ^ r1, r0, TEA_ROUNDS)
    a0, a1 = mi.sample_tea_32(p0 ^ (s * _SPREAD[0]), p1, TEA_ROUNDS)
    t0, _ = mi.sample_tea_32(p1 ^ (s * _SPREAD[1]), p0 ^ _SPREAD[2], TEA_ROUNDS)

    def unit(x):  # 24 bits: exactly representable in float32, in [0, 1)
        return mi.Float(x >> 8) * (1.0 / 2**24)

    ju, jv, jt = unit(a0), unit(a1), unit(t0)
    if sampler == "stratified":
        m = int(round(math.sqrt(spp)))
        if m * m != spp:
            raise SceneError(f"render.spp = {spp}: the stratified sampler needs a square sample count (4, 16, 64, "
                             "256, 1024, ...)", file=scene.source, table="render", key="spp")
        ju = (mi.Float(s % m) + ju) / m
        jv = (mi.Float(s // m) + jv) / m
        # the time strata visited in an order that is not the place strata's: a prime stride of the sample index
        # (a permutation of the strata for any count it does not divide; s x stride stays below 2^32)
        jt = (mi.Float((s * TIME_STRATUM_STRIDE) % spp) + jt) / spp
    u = mi.Float64(col) - 0.5 + mi.Float64(ju)
    v = mi.Float64(row) - 0.5 + mi.Float64(jv)
    ray, weight = sensor.ray_at(u, v, jt)
    isampler = sensor.sampler().clone()
    isampler.set_sample_count(spp)
    isampler.set_samples_per_wavefront(spp)
    isampler.seed(key, n)
    radiance, _, _ = mscene.integrator().sample(mscene, isampler, mi.RayDifferential3f(ray), None, True)
    value = radiance[0] * weight[0]
    image = dr.block_reduce(dr.ReduceOp.Add, value, spp) * (1.0 / spp)
    return np.asarray(image.numpy(), np.float32).reshape(h, w)


#: the black surround lies this far below its white target (TARGET_LIFT_M above the ground)
TARGET_GAP_M = 0.2
