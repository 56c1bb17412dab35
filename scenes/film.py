"""Film deformation, the reseau register glass and the scanner (comparator): GOPSS 3.2.1.

Plate coordinates (mm, x right, y up, origin at the format centre) are where light meets the focal
plane at the exposure; the reseau crosses sit there. Film coordinates are the same points on the
processed film at scanning; scan pixels are the scanner's view of the film. All three maps are
smooth, so the renderer inverts them on a grid (``frame_camera.py``) and the truth evaluates them
directly.

Film (plate -> film), docs/conventions.md "Physics":
- uniform scale: -(processing + copy shrinkage) + thermal (15e-6 / degF) + humidity (35e-6 / %RH);
  an extra along-x shrinkage for the anisotropy of the base;
- irregular distortion: a Gaussian random field per axis with rms ``random_distortion_um`` and a
  Gaussian covariance of length ``random_correlation_mm`` (random Fourier features, 256 modes:
  stationary, smooth, evaluable anywhere, the same at any tile);
- unflatness: a random height dz (towards the lens positive) moves an image point radially by
  dr = -dz r / f (GOPSS 3.2.1's dr = dz r / f, with its sign).
Scanner (film -> pixel): the film's rotation on the stage and a smooth geometric error field of
rms ``scanner_error_um`` (~0.5 um, GOPSS Table 3-3's comparator calibration), then the pixel grid.
"""

from __future__ import annotations


import math
from dataclasses import dataclass

import numpy as np

from . import streams
from .model import Scene

__all__ = ["RandomField", "FilmModel", "Scanner", "ReseauLayout", "reseau_layout", "stream", "exposure_key",
           "PER_EXPOSURE_STREAMS"]

#: sub-streams of the scene seed (numpy SeedSequence spawn keys), one per random part of a frame
#: the random parts of a terrain frame that belong to one exposure (a new piece of film, pressed flat again and
#: scanned again: docs/mission.md "One camera, many exposures"); the reseau, the scanner's error and the ground
#: belong to the camera and the world, the same in every exposure
PER_EXPOSURE_STREAMS = frozenset({"film", "unflatness", "noise"})


def exposure_key(scene: Scene, name: str) -> tuple[int, ...]:
    """The extra stream key of random part ``name`` in ``scene``'s exposure: ``(exposure,)`` for a per-exposure
    part of an exposure after the first (:data:`PER_EXPOSURE_STREAMS`), else none (a single frame's draws and a
    sequence's first exposure are the same)."""
    return (int(scene.scene.exposure),) if name in PER_EXPOSURE_STREAMS and scene.scene.exposure > 0 else ()


def stream(scene: Scene, name: str, *extra: int) -> np.random.Generator:
    """The generator of one random part of a terrain frame (scenes/streams.py), per exposure where the part is
    (:func:`exposure_key`)."""
    return streams.stream(scene.scene.seed, name, *exposure_key(scene, name), *extra)


@dataclass(frozen=True)
class RandomField:
    """A zero-mean Gaussian random field with covariance rms^2 exp(-r^2 / (2 L^2)) (random Fourier
    features: sum of M cosines with wavevectors ~ N(0, 1/L^2) and uniform phases)."""

    k_per_mm: np.ndarray  # (M, 2)
    phase: np.ndarray     # (M,)
    amp: float            # rms * sqrt(2 / M)

    @classmethod
    def draw(cls, rng: np.random.Generator, rms: float, length_mm: float, modes: int = 256) -> "RandomField":
        k = rng.normal(0.0, 1.0 / length_mm, size=(modes, 2))
        ph = rng.uniform(0.0, 2 * math.pi, size=modes)
        return cls(k, ph, rms * math.sqrt(2.0 / modes))

    def __call__(self, x, y) -> np.ndarray:
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        out = np.zeros(np.broadcast(x, y).shape)
        # chunked over modes to bound memory for large grids
        for s in range(0, self.phase.size, 32):
            k = self.k_per_mm[s:s + 32]
            arg = x[..., None] * k[:, 0] + y[..., None] * k[:, 1] + self.phase[s:s + 32]
            out += np.cos(arg).sum(axis=-1)
        return self.amp * out


@dataclass(frozen=True)
class FilmModel:
    """Plate -> film, mm (see the module docstring)."""

    scale_x: float
    scale_y: float
    field_x: RandomField | None
    field_y: RandomField | None
    unflat: RandomField | None
    focal_length_mm: float

    @classmethod
    def from_scene(cls, scene: Scene) -> "FilmModel":
        f = scene.film
        if not scene.effects.film_deformation:
            return cls(1.0, 1.0, None, None, None, scene.camera.focal_length_mm)
        common = (-(f.shrinkage_ppm + f.copy_shrinkage_ppm) + f.thermal_ppm_per_f * f.thermal_delta_f
                  + f.humidity_ppm_per_pct * f.humidity_delta_pct) * 1e-6
        rng = stream(scene, "film")
        fx = fy = un = None
        if f.random_distortion_um > 0:
            fx = RandomField.draw(rng, f.random_distortion_um * 1e-3, f.random_correlation_mm)
            fy = RandomField.draw(rng, f.random_distortion_um * 1e-3, f.random_correlation_mm)
        if f.unflatness_um > 0:
            un = RandomField.draw(stream(scene, "unflatness"), f.unflatness_um * 1e-3, f.unflatness_correlation_mm)
        return cls(1.0 + common - f.shrinkage_anisotropy_ppm * 1e-6, 1.0 + common, fx, fy, un,
                   scene.camera.focal_length_mm)

    def apply(self, x_mm, y_mm) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x_mm, float)
        y = np.asarray(y_mm, float)
        xf, yf = x * self.scale_x, y * self.scale_y
        if self.field_x is not None:
            xf = xf + self.field_x(x, y)
            yf = yf + self.field_y(x, y)
        if self.unflat is not None:
            dz = self.unflat(x, y)
            xf = xf - dz * x / self.focal_length_mm
            yf = yf - dz * y / self.focal_length_mm
        return xf, yf


@dataclass(frozen=True)
class Scanner:
    """Film (mm) -> scan pixels (u, v): stage rotation, geometric error field, pixel grid."""

    pitch_mm: float
    cu: float
    cv: float
    rotation_rad: float
    err_x: RandomField | None
    err_y: RandomField | None

    @classmethod
    def from_scene(cls, scene: Scene) -> "Scanner":
        cam, f = scene.camera, scene.film
        ex = ey = None
        if scene.effects.film_deformation and f.scanner_error_um > 0:
            rng = stream(scene, "scanner")
            ex = RandomField.draw(rng, f.scanner_error_um * 1e-3, f.scanner_correlation_mm)
            ey = RandomField.draw(rng, f.scanner_error_um * 1e-3, f.scanner_correlation_mm)
        rot = math.radians(f.scanner_rotation_deg) if scene.effects.film_deformation else 0.0
        return cls(cam.pixel_pitch_um * 1e-3, (cam.width_px - 1) / 2.0, (cam.height_px - 1) / 2.0, rot, ex, ey)

    def apply(self, x_mm, y_mm) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x_mm, float)
        y = np.asarray(y_mm, float)
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        xs, ys = c * x - s * y, s * x + c * y
        if self.err_x is not None:
            xs = xs + self.err_x(x, y)
            ys = ys + self.err_y(x, y)
        return self.cu + xs / self.pitch_mm, self.cv - ys / self.pitch_mm


@dataclass(frozen=True)
class ReseauLayout:
    """The crosses of the register glass.

    Attributes
    ----------
    rows, cols : ndarray (n,) int
        Row 0 is the top (largest y), column 0 the left.
    nominal_mm, true_mm, calibrated_mm : ndarray (n, 2)
        Design positions; as manufactured (nominal + error); as stated by the calibration file
        (true + calibration error).
    """

    rows: np.ndarray
    cols: np.ndarray
    n_rows: int
    n_cols: int
    pitch_mm: float
    nominal_mm: np.ndarray
    true_mm: np.ndarray
    calibrated_mm: np.ndarray

    def ids(self) -> list[str]:
        return [f"reseau r{r:02d}c{c:02d}" for r, c in zip(self.rows, self.cols)]


def reseau_layout(scene: Scene) -> ReseauLayout:
    """The reseau of a scene: a grid centred on the format, as many crosses as fit."""
    cam, f = scene.camera, scene.film
    w_mm = cam.width_px * cam.pixel_pitch_um * 1e-3
    h_mm = cam.height_px * cam.pixel_pitch_um * 1e-3
    n_cols = int(math.floor(w_mm / f.reseau_pitch_mm + 1e-9)) + 1
    n_rows = int(math.floor(h_mm / f.reseau_pitch_mm + 1e-9)) + 1
    # keep the outermost arms on the format
    while n_cols > 1 and (n_cols - 1) * f.reseau_pitch_mm / 2 + f.reseau_arm_mm > w_mm / 2:
        n_cols -= 1
    while n_rows > 1 and (n_rows - 1) * f.reseau_pitch_mm / 2 + f.reseau_arm_mm > h_mm / 2:
        n_rows -= 1
    rr, cc = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
    rows, cols = rr.ravel(), cc.ravel()
    nominal = np.stack([(cols - (n_cols - 1) / 2) * f.reseau_pitch_mm,
                        ((n_rows - 1) / 2 - rows) * f.reseau_pitch_mm], axis=1)
    rng = stream(scene, "reseau")
    true = nominal + rng.normal(0.0, f.reseau_error_um * 1e-3, nominal.shape)
    calibrated = true + rng.normal(0.0, f.reseau_calibration_um * 1e-3, nominal.shape)
    return ReseauLayout(rows, cols, n_rows, n_cols, f.reseau_pitch_mm, nominal, true, calibrated)
