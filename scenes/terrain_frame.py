"""One terrain frame, assembled: camera model, ground, landmarks, and the truth of every mark.

:func:`terrain_frame` builds what both the renderer and the truth table need from a scene; the
ground footprint of any pixel window (:meth:`TerrainFrame.footprint_deg`) tells a tile which part
of the DEM and texture to load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .atmosphere import straight_to_radius
from .errors import SceneError
from .film import stream
from .frame_camera import FrameCamera
from .earth import ecef_from_geodetic, enu_basis, geodetic_from_ecef
from .frame_geometry import frame_geometry
from .model import Scene
from .terrain import TerrainSource, terrain_source

__all__ = ["Landmarks", "TerrainFrame", "terrain_frame", "landmarks_at", "ground_of_plate", "frame_footprint_deg",
           "height_bounds", "TOP_MARGIN_M"]

#: rays are handed to the renderer this far above the highest ground (landmark targets included)
TOP_MARGIN_M = 50.0
#: white targets float this far above the highest DEM node under them, their black surrounds half that
TARGET_LIFT_M = 1.0


@dataclass(frozen=True)
class Landmarks:
    """Ground control targets: centres (ECEF and local, m), geodetic place, and their tangent axes."""

    ids: list
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    h_m: np.ndarray
    ecef_m: np.ndarray   # (n, 3)
    local_m: np.ndarray  # (n, 3)
    east_local: np.ndarray   # (n, 3) unit
    north_local: np.ndarray  # (n, 3) unit
    size_m: float


@dataclass(frozen=True)
class TerrainFrame:
    scene: Scene
    camera: FrameCamera
    source: TerrainSource
    landmarks: Landmarks
    footprint: tuple  # (lat_min, lat_max, lon_min, lon_max) of the whole frame, deg

    def ground_of_pixels(self, u_px, v_px, h_m: float, t: float = 0.5) -> np.ndarray:
        """Local points (n, 3) where the rays of pixels (u, v) reach height ``h_m`` (straight below
        the top of the relief, as rendered)."""
        return _ground(self.camera, u_px, v_px, h_m, t)

    def footprint_deg(self, window: tuple, margin_m: float = 0.0) -> tuple:
        """(lat_min, lat_max, lon_min, lon_max) seen by pixel window (u0, v0, w, h), shadows included."""
        return _footprint(self.camera, self.source.h_min_m, self.source.h_max_m, window, margin_m)


def height_bounds(scene: Scene) -> tuple[float, float]:
    """(lowest, highest) ground height the terrain can have, m (before reading any crop)."""
    t = scene.terrain
    if t.flat:
        return t.mean_height_m, t.mean_height_m
    if t.dem == "fractal":
        return t.mean_height_m - 4.5 * t.relief_rms_m, t.mean_height_m + 4.5 * t.relief_rms_m
    # a file DEM: its own extrema (the footprint check comes later, in terrain_source)
    from .terrain import read_array  # local: file reading is terrain.py's business
    from pathlib import Path

    base = Path(scene.source).parent if not scene.source.startswith("<") else Path(".")
    arr, _ = read_array(base / t.dem if not Path(t.dem).is_absolute() else Path(t.dem), file=scene.source, key="dem")
    arr = np.asarray(arr, float)
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise SceneError(f"{t.dem}: the DEM has {int((~np.isfinite(arr)).sum())} holes (NaN or nodata), the first at "
                         f"row {bad[0]}, column {bad[1]}; fill them before rendering", file=scene.source,
                         table="terrain", key="dem")
    return float(arr.min()), float(arr.max())


def _ground(cam: FrameCamera, u, v, h_m: float, t: float = 0.5) -> np.ndarray:
    x, y = cam.plate_from_pixel(np.ravel(u), np.ravel(v))
    o, d = cam.ray_from_plate(x, y, t)
    e = cam.centre
    og = np.stack(o, axis=-1) - e
    return straight_to_radius(og, np.stack(d, axis=-1), cam.geom.r_surface_m + h_m) + e


def ground_of_plate(cam: FrameCamera, x_mm, y_mm, h_m: float) -> np.ndarray:
    """Local points (n, 3) at height ``h_m`` on the mid-exposure rays of plate points (n,) mm of the
    *nominal* camera (no refraction, aberration, distortion or film): where a target placed at that
    plate position lies, whichever effects a scene turns on."""
    nom = _nominal(cam)
    u, v = nom.pixel_from_plate(np.asarray(x_mm, float), np.asarray(y_mm, float))
    return _ground(nom, u, v, h_m)


def _nominal(cam: FrameCamera) -> FrameCamera:
    from dataclasses import replace

    sc = cam.scene
    off = replace(sc.effects, refraction=False, aberration=False, distortion=False, film_deformation=False)
    return FrameCamera(replace(sc, effects=off), cam.h_top_m, cam.geom)


def _shadow_margin_m(cam: FrameCamera, h_lo: float, h_hi: float) -> float:
    sun_up = float(cam.geom.sun_local[2])
    return (h_hi - h_lo) / max(math.tan(math.asin(min(max(sun_up, 1e-3), 1.0))), 1e-3)


def _footprint(cam: FrameCamera, h_lo: float, h_hi: float, window: tuple, margin_m: float) -> tuple:
    u0, v0, w, h = window
    n = 16
    us = np.linspace(u0 - 0.5, u0 + w - 0.5, n)
    vs = np.linspace(v0 - 0.5, v0 + h - 0.5, n)
    bu = np.concatenate([us, us, np.full(n, us[0]), np.full(n, us[-1])])
    bv = np.concatenate([np.full(n, vs[0]), np.full(n, vs[-1]), vs, vs])
    x, y = cam.plate_from_pixel(bu, bv)
    e = cam.centre
    pts = []
    for t in (0.0, 0.5, 1.0):  # the image motion sweeps the window over the ground
        o, d = cam.ray_from_plate(x, y, t)
        og = np.stack(o, axis=-1) - e
        dd = np.stack(d, axis=-1)
        pts.append(og)
        pts.append(straight_to_radius(og, dd, cam.geom.r_surface_m + h_lo - 10.0))
    local = np.concatenate(pts) + e
    lat, lon, _ = geodetic_from_ecef(cam.geom.ecef_from_local(local))
    m = margin_m + _shadow_margin_m(cam, h_lo, h_hi)
    dlat = math.degrees(m / 6.36e6)
    dlon = dlat / max(math.cos(float(np.mean(lat))), 1e-3)
    return (math.degrees(float(lat.min())) - dlat, math.degrees(float(lat.max())) + dlat,
            math.degrees(float(lon.min())) - dlon, math.degrees(float(lon.max())) + dlon)


def _landmarks(scene: Scene, frame_pixels, cam: FrameCamera, src: TerrainSource) -> Landmarks:
    """Targets on a jittered grid of the inner 84 % of the frame (in pixels), then on the ground."""
    t = scene.terrain
    n = t.landmarks
    rng = stream(scene, "landmarks")
    W, H = frame_pixels
    k = max(1, int(math.ceil(math.sqrt(n * W / H))))
    rows = int(math.ceil(n / k))
    cells = np.sort(rng.permutation(rows * k)[:n])
    ci, cj = cells // k, cells % k
    u = 0.08 * W + (cj + rng.uniform(0.25, 0.75, n)) * 0.84 * W / k
    v = 0.08 * H + (ci + rng.uniform(0.25, 0.75, n)) * 0.84 * H / rows
    # placed with the nominal camera (no refraction, aberration, distortion or film): the targets
    # stay on the same ground whichever effects a scene turns on
    ground = _ground(_nominal(cam), u, v, t.mean_height_m)
    lat_r, lon_r, _ = geodetic_from_ecef(cam.geom.ecef_from_local(ground))
    return landmarks_at(scene, cam, src, np.degrees(lat_r), np.degrees(lon_r), [f"gcp {i + 1}" for i in range(n)])


def landmarks_at(scene: Scene, cam: FrameCamera, src: TerrainSource, lat_deg, lon_deg, ids: list) -> Landmarks:
    """Targets at geodetic places (n,) deg on the ground of ``src``, in the frame of ``cam``: each floats
    :data:`TARGET_LIFT_M` above the highest DEM node under it and its surround (the same ground whichever
    frame sees it, so that several exposures can share one set)."""
    t = scene.terrain
    lat, lon = np.asarray(lat_deg, float), np.asarray(lon_deg, float)
    n = len(lat)
    dem = src.dem
    half = 1.6 * t.landmark_size_m  # beyond the black surround's radius (1.5 diameters), with room
    h = np.empty(n)
    for i in range(n):
        dr = half / (dem.dlat_deg * 111_132.954)
        dc = half / (dem.dlon_deg * 111_132.954 * math.cos(math.radians(lat[i])))
        fr, fc = dem.index_of(lat[i], lon[i])
        r0, r1 = int(math.floor(fr - dr)) - 1, int(math.ceil(fr + dr)) + 2
        c0, c1 = int(math.floor(fc - dc)) - 1, int(math.ceil(fc + dc)) + 2
        h[i] = float(np.max(dem.crop(r0, r1, c0, c1))) + TARGET_LIFT_M
    la, lo = np.radians(lat), np.radians(lon)
    ecef = ecef_from_geodetic(la, lo, h)
    g = cam.geom
    local = g.local_from_ecef(ecef)
    east_e, north_e, _ = enu_basis(la, lo)
    R = g.R_local_from_ecef
    return Landmarks(list(ids), lat, lon, h, ecef, local, east_e @ R.T, north_e @ R.T, t.landmark_size_m)


def _camera(scene: Scene) -> FrameCamera:
    _, h_hi = height_bounds(scene)
    geom = frame_geometry(scene)
    try:
        return FrameCamera(scene, h_hi + TOP_MARGIN_M, geom)
    except ValueError as exc:
        raise SceneError(f"degenerate geometry: {exc}", file=scene.source, table="attitude", key="omega_deg") from None


def frame_footprint_deg(scene: Scene) -> tuple:
    """(lat_min, lat_max, lon_min, lon_max) deg of the ground a terrain scene's whole frame sees (with the
    margin its terrain source is given)."""
    h_lo, h_hi = height_bounds(scene)
    c = scene.camera
    return _footprint(_camera(scene), h_lo, h_hi, (0, 0, c.width_px, c.height_px), 1000.0)


def terrain_frame(scene: Scene, *, ground_footprint_deg: tuple | None = None) -> TerrainFrame:
    """Assemble the frame of a terrain scene (camera, ground over the footprint, landmarks).

    ``ground_footprint_deg``: the extent of the ground grid (it must hold the frame's footprint); frames
    that share it see the same DEM and albedo nodes (a fractal grid is anchored at its extent's corner),
    as the exposures of one mission must."""
    cam = _camera(scene)
    c = scene.camera
    h_lo, h_hi = height_bounds(scene)
    fp = _footprint(cam, h_lo, h_hi, (0, 0, c.width_px, c.height_px), 1000.0)
    if ground_footprint_deg is not None:
        g = ground_footprint_deg
        if not (g[0] <= fp[0] and g[1] >= fp[1] and g[2] <= fp[2] and g[3] >= fp[3]):
            raise ValueError(f"the ground extent {g} does not hold the frame's footprint {fp}")
    src = terrain_source(scene, fp if ground_footprint_deg is None else tuple(ground_footprint_deg))
    lm = _landmarks(scene, (c.width_px, c.height_px), cam, src)
    return TerrainFrame(scene, cam, src, lm, fp)
