"""The ground of a terrain scene: heights (DEM), albedo, landmarks, all on geographic grids.

Both grids are regular in WGS84 latitude and longitude (row 0 = north, as GeoTIFFs and SRTM tiles
are) and are read by *crop*: a tile asks for the rows and columns it sees, so no renderer ever
holds the whole terrain (docs/targets.md, Terrain frames: "each tile loads only the terrain it sees").

- ``fractal`` (the default) is value noise summed over octaves (amplitude 2^-H per octave, H = 0.8
  for heights, 0.5 for albedo) whose lattice values come from a hash of (octave, lattice index,
  seed): any crop evaluates to exactly the numbers of the whole grid, in any order, on any worker.
- A file: ``.npy`` (with ``terrain.dem_extent_deg``) or a GeoTIFF in EPSG:4326 (its tie point and
  pixel scale give the extent; a .npy is memory-mapped, a GeoTIFF read whole). Holes (NaN, or GDAL's nodata)
  are refused with the file named: a DEM with holes has no ground to render there.
- Albedo from a file (``.npy`` or any image file scenes/raster.py reads, one channel or RGB averaged) spans the
  DEM's extent; its aspect ratio must match the DEM's (a texture of the wrong shape is an error).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SceneError
from .pixel_hash import hash_uniform
from .raster import read_raster
from .model import Scene

__all__ = ["GeoGrid", "FractalGrid", "ArrayGrid", "TerrainSource", "terrain_source", "value_noise"]

M_PER_DEG_LAT = 111_132.954  # mean meridian degree (WGS84), for grid spacing only
#: value noise is evaluated this many grid rows at a time (a few hundred kB per temporary: cache-resident)
_NOISE_BLOCK_ROWS = 32


def value_noise(rows: np.ndarray, cols: np.ndarray, *, base_cells: float, octaves: int, persistence: float,
                seed: int) -> np.ndarray:
    """Fractal value noise at grid nodes (rows (R,), cols (C,)) -> (R, C), zero mean, unit-ish rms.

    Octave o has lattice spacing ``base_cells / 2^o`` grid cells and amplitude ``persistence^o``;
    lattice values are smoothstep-interpolated.
    """
    out = np.zeros((rows.size, cols.size))
    norm = 0.0
    for o in range(octaves):
        L = base_cells / 2**o
        if L < 1.0:
            break
        fr, fc = rows / L, cols / L
        ir, ic = np.floor(fr).astype(np.int64), np.floor(fc).astype(np.int64)
        tr, tc = fr - ir, fc - ic
        sr, sc = tr * tr * (3 - 2 * tr), tc * tc * (3 - 2 * tc)
        # hash each lattice node once, then gather (coarse octaves have far fewer nodes than the grid)
        r0, c0 = int(ir.min()), int(ic.min())
        lr = np.arange(r0, int(ir.max()) + 2, dtype=np.int64)
        lc = np.arange(c0, int(ic.max()) + 2, dtype=np.int64)
        lat = hash_uniform(lr[:, None], lc[None, :], o, seed)
        jr, jc = ir - r0, ic - c0
        # separable: interpolate along the columns at the lattice's rows first (few rows for a coarse octave),
        # then along the rows; the same operations in the same order per node as the four-corner form
        # a = v00 + (v01 - v00) sc, b = v10 + (v11 - v10) sc, a + (b - a) sr (bitwise equal), without its
        # four 2-D gathers of the whole crop (8 s of a 2048^2 tile's 12 s at 5 um)
        # (NumPy returns a column gather in column-major order: the row gathers below need it row-major)
        t = np.ascontiguousarray(lat[:, jc])
        t += (lat[:, jc + 1] - t) * sc[None, :]
        d = t[1:] - t[:-1]
        amp = persistence**o
        # in blocks of rows that stay in cache: one pass over the output per octave instead of seven
        a = np.empty((min(_NOISE_BLOCK_ROWS, rows.size), cols.size))
        b = np.empty_like(a)
        for s in range(0, rows.size, _NOISE_BLOCK_ROWS):
            e = min(s + _NOISE_BLOCK_ROWS, rows.size)
            ab, bb = a[:e - s], b[:e - s]
            np.take(t, jr[s:e], axis=0, out=ab, mode="clip")  # "clip": unbuffered (the indices are in range)
            np.take(d, jr[s:e], axis=0, out=bb, mode="clip")
            bb *= sr[s:e, None]
            ab += bb
            ab -= 0.5
            ab *= amp
            out[s:e] += ab
        norm += amp * amp
    # a smoothstep-interpolated uniform lattice has rms ~ 0.2 (of 1/sqrt(12) = 0.289 at the nodes)
    return out / (0.2 * math.sqrt(max(norm, 1e-300)))


@dataclass(frozen=True)
class GeoGrid:
    """A regular latitude/longitude grid: node (r, c) at (lat_north - r dlat, lon_west + c dlon), deg."""

    lat_north_deg: float
    lon_west_deg: float
    dlat_deg: float
    dlon_deg: float
    n_rows: int
    n_cols: int

    def crop(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def index_of(self, lat_deg, lon_deg):
        """Fractional (row, col) of geographic points."""
        return (self.lat_north_deg - np.asarray(lat_deg)) / self.dlat_deg, \
               (np.asarray(lon_deg) - self.lon_west_deg) / self.dlon_deg

    def latlon(self, rows, cols):
        return self.lat_north_deg - np.asarray(rows) * self.dlat_deg, self.lon_west_deg + np.asarray(cols) * self.dlon_deg


@dataclass(frozen=True)
class FractalGrid(GeoGrid):
    mean: float = 0.0
    rms: float = 1.0
    base_cells: float = 64.0
    persistence: float = 0.5
    seed: int = 0
    lo: float = -math.inf
    hi: float = math.inf

    def crop(self, r0, r1, c0, c1):
        v = value_noise(np.arange(r0, r1, dtype=float), np.arange(c0, c1, dtype=float),
                        base_cells=self.base_cells, octaves=12, persistence=self.persistence, seed=self.seed)
        return np.clip(self.mean + self.rms * v, self.lo, self.hi)


@dataclass(frozen=True)
class ArrayGrid(GeoGrid):
    data: np.ndarray | None = None  # (n_rows, n_cols), possibly a memory map

    def crop(self, r0, r1, c0, c1):
        return np.asarray(self.data[max(r0, 0):r1, max(c0, 0):c1], dtype=np.float64)


@dataclass(frozen=True)
class TerrainSource:
    """Heights and albedo of a scene, with the height bounds the renderer needs."""

    dem: GeoGrid
    albedo: GeoGrid
    h_min_m: float
    h_max_m: float


def read_array(path: Path, *, file: str, key: str) -> tuple[np.ndarray, tuple | None]:
    """(array, extent or None) of a .npy, GeoTIFF or image file."""
    if not path.exists():
        raise SceneError(f"file {path} does not exist", file=file, table="terrain", key=key)
    try:
        if path.suffix.lower() == ".npy":
            return np.load(path, mmap_mode="r"), None
        if path.suffix.lower() in (".tif", ".tiff"):
            r = read_raster(path)
            scale = r.tags.get("ModelPixelScaleTag")
            scale = None if scale is None else tuple(scale)
            tie = r.tags.get("ModelTiepointTag")
            tie = None if tie is None else tuple(tie)
            nodata = r.tags.get("GDAL_NODATA")
            arr = np.asarray(r.data, dtype=np.float64)
            if nodata is not None:
                arr[arr == float(str(nodata).strip("\x00"))] = np.nan
            extent = None
            if scale is not None and tie is not None:
                sx, sy = scale[0], scale[1]
                lon_w, lat_n = tie[3], tie[4]
                # PixelIsArea corners -> node centres
                extent = (lat_n - sy * (arr.shape[0] - 0.5), lat_n - 0.5 * sy, lon_w + 0.5 * sx,
                          lon_w + sx * (arr.shape[1] - 0.5))
            return arr, extent
        arr = np.asarray(read_raster(path).data, dtype=np.float64)
        if arr.ndim == 3:
            arr = arr[..., :3].mean(axis=2) / (255.0 if arr.max() > 1 else 1.0)
        elif arr.max() > 1:
            arr = arr / 255.0
        return arr, None
    except (OSError, ValueError) as exc:
        raise SceneError(f"cannot read {path}: {exc}", file=file, table="terrain", key=key) from None


def terrain_source(scene: Scene, footprint_deg: tuple[float, float, float, float]) -> TerrainSource:
    """The terrain of ``scene`` over ``footprint_deg`` = (lat_min, lat_max, lon_min, lon_max)."""
    t, file = scene.terrain, scene.source
    lat_min, lat_max, lon_min, lon_max = footprint_deg
    lat_c = math.radians(0.5 * (lat_min + lat_max))
    base = Path(scene.source).parent if scene.source and not scene.source.startswith("<") else Path(".")
    seed = scene.scene.seed

    def fractal_grid(spacing_m, **kw):
        dlat = spacing_m / M_PER_DEG_LAT
        dlon = spacing_m / (M_PER_DEG_LAT * math.cos(lat_c))
        n_rows = int(math.ceil((lat_max - lat_min) / dlat)) + 1
        n_cols = int(math.ceil((lon_max - lon_min) / dlon)) + 1
        return FractalGrid(lat_max, lon_min, dlat, dlon, n_rows, n_cols, **kw)

    if t.flat:
        dem = fractal_grid(t.dem_spacing_m, mean=t.mean_height_m, rms=0.0, seed=seed)
        alb = fractal_grid(t.albedo_spacing_m, mean=0.5, rms=0.0, seed=seed)
        return TerrainSource(dem, alb, t.mean_height_m, t.mean_height_m)
    if t.dem == "fractal":
        # octave 0 spans ~40 km: mountain ranges; 12 octaves reach the grid spacing
        dem = fractal_grid(t.dem_spacing_m, mean=t.mean_height_m, rms=t.relief_rms_m,
                           base_cells=40_000.0 / t.dem_spacing_m, persistence=2**-0.8, seed=seed * 2 + 1,
                           lo=t.mean_height_m - 4.5 * t.relief_rms_m, hi=t.mean_height_m + 4.5 * t.relief_rms_m)
        h_min, h_max = dem.lo, dem.hi
    else:
        path = base / t.dem if not Path(t.dem).is_absolute() else Path(t.dem)
        arr, extent = read_array(path, file=file, key="dem")
        if arr.ndim != 2 or min(arr.shape) < 2:
            raise SceneError(f"{path}: a DEM must be a 2-D array of heights, got shape {arr.shape}", file=file,
                             table="terrain", key="dem")
        if extent is None:
            extent = t.dem_extent_deg
        if extent is None:
            raise SceneError(f"{path}: no georeference; give terrain.dem_extent_deg = [lat_min, lat_max, "
                             "lon_min, lon_max]", file=file, table="terrain", key="dem_extent_deg")
        finite = np.isfinite(np.asarray(arr))
        if not finite.all():
            bad = np.argwhere(~finite)[0]
            raise SceneError(f"{path}: the DEM has {int((~finite).sum())} holes (NaN or nodata), the first at "
                             f"row {bad[0]}, column {bad[1]}; fill them before rendering", file=file,
                             table="terrain", key="dem")
        elat0, elat1, elon0, elon1 = extent
        if not (elat0 <= lat_min and elat1 >= lat_max and elon0 <= lon_min and elon1 >= lon_max):
            raise SceneError(f"{path}: the DEM covers lat {elat0:.3f}..{elat1:.3f}, lon {elon0:.3f}..{elon1:.3f} "
                             f"deg but the frame sees lat {lat_min:.3f}..{lat_max:.3f}, lon {lon_min:.3f}.."
                             f"{lon_max:.3f}", file=file, table="terrain", key="dem")
        dem = ArrayGrid(elat1, elon0, (elat1 - elat0) / (arr.shape[0] - 1), (elon1 - elon0) / (arr.shape[1] - 1),
                        arr.shape[0], arr.shape[1], data=arr)
        h_min, h_max = float(np.min(arr)), float(np.max(arr))
    if t.albedo == "fractal":
        alb = fractal_grid(t.albedo_spacing_m, mean=0.25, rms=0.08, base_cells=8000.0 / t.albedo_spacing_m,
                           persistence=2**-0.5, seed=seed * 2 + 2, lo=0.03, hi=0.6)
        if t.dem != "fractal":  # a procedural texture over a file DEM spans the DEM's extent
            alb = FractalGrid(dem.lat_north_deg, dem.lon_west_deg, alb.dlat_deg, alb.dlon_deg,
                              int(math.ceil((dem.n_rows - 1) * dem.dlat_deg / alb.dlat_deg)) + 1,
                              int(math.ceil((dem.n_cols - 1) * dem.dlon_deg / alb.dlon_deg)) + 1,
                              mean=0.25, rms=0.08, base_cells=alb.base_cells, persistence=alb.persistence,
                              seed=alb.seed, lo=0.03, hi=0.6)
    else:
        path = base / t.albedo if not Path(t.albedo).is_absolute() else Path(t.albedo)
        arr, _ = read_array(path, file=file, key="albedo")
        if arr.ndim != 2 or min(arr.shape) < 2:
            raise SceneError(f"{path}: an albedo texture must be a 2-D image (one channel or RGB), got shape "
                             f"{arr.shape}", file=file, table="terrain", key="albedo")
        h_deg = (dem.n_rows - 1) * dem.dlat_deg
        w_deg = (dem.n_cols - 1) * dem.dlon_deg
        want = (w_deg / dem.dlon_deg) / max(h_deg / dem.dlat_deg, 1e-300)  # DEM aspect in nodes
        got = (arr.shape[1] - 1) / (arr.shape[0] - 1)
        if abs(got / want - 1) > 0.01:
            raise SceneError(f"{path}: texture of shape {arr.shape} (aspect {got:.3f}) does not match the DEM's "
                             f"{dem.n_rows} x {dem.n_cols} nodes (aspect {want:.3f}); it must span the DEM's extent",
                             file=file, table="terrain", key="albedo")
        if not np.isfinite(arr).all() or arr.min() < 0 or arr.max() > 1:
            raise SceneError(f"{path}: albedo values must be finite and in [0, 1]", file=file, table="terrain",
                             key="albedo")
        alb = ArrayGrid(dem.lat_north_deg, dem.lon_west_deg, h_deg / (arr.shape[0] - 1), w_deg / (arr.shape[1] - 1),
                        arr.shape[0], arr.shape[1], data=arr)
    return TerrainSource(dem, alb, h_min, h_max)
