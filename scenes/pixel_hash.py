"""Random numbers addressed by place: a deviate is a function of (key, integer coordinates, salt), not of the
order it is drawn in.

A frame rendered in tiles on many workers, or read out in small windows, draws the same number for the same
pixel: the ground's value noise (scenes/terrain.py) by its lattice node, a terrain frame's film grain and its
render's sample places (render/tiles.py, render/mitsuba_frame.py) by the scan pixel. NumPy's generators are
sequential streams (a window cannot ask for the numbers of its pixels within a frame's stream), so the hash is
written here: SplitMix64's finaliser (Steele, Lea & Flood 2014) of the coordinates spread by odd 64-bit
constants, whose outputs pass BigCrush as a counter-based generator.
"""

from __future__ import annotations

import numpy as np

__all__ = ["hash_uniform", "hash_normal"]


def hash_uniform(ix: np.ndarray, iy: np.ndarray, salt: int, key: int) -> np.ndarray:
    """Uniform deviates in [0, 1) (float64, 53 bits) of integer coordinates ``ix``, ``iy`` (broadcast together),
    one independent set per ``salt`` and ``key`` (wrap-around of the 64-bit products is intended)."""
    with np.errstate(over="ignore"):
        # in place after the one broadcast: the same operations, without a temporary per step
        z = (ix.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) ^ (iy.astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F))
        z ^= np.uint64((salt * 0x165667B19E3779F9 + key * 0x27D4EB2F165667C5) & 0xFFFFFFFFFFFFFFFF)
        z ^= z >> np.uint64(30)
        z *= np.uint64(0xBF58476D1CE4E5B9)
        z ^= z >> np.uint64(27)
        z *= np.uint64(0x94D049BB133111EB)
        z ^= z >> np.uint64(31)
    return (z >> np.uint64(11)).astype(np.float64) * (1.0 / 2**53)


def hash_normal(ix: np.ndarray, iy: np.ndarray, salt: int, key: int) -> np.ndarray:
    """Standard normal deviates (float64) of integer coordinates, by Box-Muller from the uniforms of salts
    ``2 salt`` and ``2 salt + 1`` (the cosine branch: one deviate per place)."""
    u1 = hash_uniform(ix, iy, 2 * salt, key)
    u2 = hash_uniform(ix, iy, 2 * salt + 1, key)
    # 1 - u1 lies in (0, 1]: the logarithm is finite
    return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)
