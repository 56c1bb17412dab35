"""A terrain frame's windowed read-out: small windows of the scan around the points a team measures (landmark
targets, reseau crosses), for Monte Carlo trials where a whole 4572 x 2286 frame per trial is out of reach.

Each window is rendered by the tile renderer of a full frame (render/mitsuba_frame.py ``render_tile``: the same
ground, targets, reseau shadow, film, lens and scanner) and finished with the same film grain
(render/tiles.py ``finish_tile``). Grain and sample places are functions of the scan pixel under the exposure's
key (render/tiles.py ``noise_key``), so a window read out with the frame's sampler and sample count is the frame's
pixels, noise and all (``./dev bench windows``). A trial's windows are rendered with ``sampler`` stratified at
``spp`` samples per pixel instead, so that the render's own sampling noise stays far below the grain: there
they are the frame's grain over an almost noise-free render (tests/render/test_terrain_windows.py). A digital
frame's detector noise comes from the window's own stream (``noise``, window index +
:data:`WINDOW_STREAM_BASE`): statistically, not pixel for pixel, the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stellarframe.scenes.terrain_frame import TerrainFrame

from .tiles import finish_tile, noise_key

__all__ = ["ScanWindow", "render_window", "WINDOW_STREAM_BASE"]

#: the first grain stream index of windows (tiles use their row, col from 0: a frame has < 10^5 tile rows)
WINDOW_STREAM_BASE = 100_000


@dataclass(frozen=True)
class ScanWindow:
    """Scan pixels ``pixels`` (h, w) float32 whose top-left pixel is (``u0``, ``v0``) of the full frame
    (pixel centres at integers, docs/conventions.md)."""

    u0: int
    v0: int
    pixels: np.ndarray

    def contains(self, u_px: float, v_px: float, margin_px: float = 0.0) -> bool:
        h, w = self.pixels.shape
        return (self.u0 + margin_px <= u_px <= self.u0 + w - 1 - margin_px
                and self.v0 + margin_px <= v_px <= self.v0 + h - 1 - margin_px)


def render_window(frame: TerrainFrame, u_centre: int, v_centre: int, half_px: int, index: int, *,
                  spp: int, sampler: str = "stratified") -> ScanWindow:
    """The (2 half + 1)^2 window centred on pixel (u_centre, v_centre) at ``spp`` samples per pixel of
    ``sampler``; ``index`` numbers a digital frame's detector-noise stream."""
    from .mitsuba_frame import render_tile

    u0, v0 = int(u_centre) - int(half_px), int(v_centre) - int(half_px)
    side = 2 * int(half_px) + 1
    exposure, _ = render_tile(frame, (u0, v0, side, side), spp=spp, seed=noise_key(frame.scene), sampler=sampler)
    return ScanWindow(u0, v0, finish_tile(frame.scene, exposure, (u0, v0), (WINDOW_STREAM_BASE + index, 0)))
