"""The array functions of the :mod:`stellarframe.scenes.kernels`, mapped to Dr.Jit.

The kernels are written once against a small NumPy-like namespace (``xp.sqrt``, ``xp.where`` ...)
so that the truth model (NumPy, float64) and the Mitsuba sensors (Dr.Jit Float or Float64 arrays)
run the same code. This is the one adapter; each sensor instance owns one, and with it the Dr.Jit
copies of the tables it interpolates (freed with the sensor).
"""

from __future__ import annotations

import numpy as np

__all__ = ["DrJitArrays"]


class DrJitArrays:
    """Dr.Jit versions of the functions the kernels call (works on Float and Float64 arrays)."""

    def __init__(self):
        import drjit as dr
        import mitsuba as mi

        self.dr, self.mi = dr, mi
        self.sqrt, self.maximum, self.minimum = dr.sqrt, dr.maximum, dr.minimum
        self.arctan2, self.arcsin = dr.atan2, dr.asin
        self.cos, self.sin, self.abs, self.round = dr.cos, dr.sin, dr.abs, dr.round
        self.where = dr.select
        self._tables: dict[int, tuple[np.ndarray, object]] = {}

    def opaque(self, value: float):
        """A Python float as an opaque Float64: a kernel parameter instead of a literal in its code, so that
        kernels that differ only in such constants (one camera's pose or calibration and another's) are one
        kernel to Dr.Jit, built once. NumPy's side of the same code leaves the float as it is (:func:`lift`)."""
        return self.dr.opaque(self.mi.Float64, float(value))

    def _table(self, arr: np.ndarray):
        # keyed by the array's identity and holding it, so the id cannot be reused while cached
        hit = self._tables.get(id(arr))
        if hit is None:
            hit = (arr, self.mi.Float64(np.ascontiguousarray(arr, dtype=np.float64)))
            self._tables[id(arr)] = hit
        return hit[1]

    def interp_table(self, table_arr: np.ndarray, x):
        """Linear interpolation of ``table_arr`` (n,) at fractional indices ``x`` (clamped), Float64."""
        dr, mi = self.dr, self.mi
        n = len(table_arr)
        tab = self._table(table_arr)
        i = dr.clip(dr.floor(x), 0, n - 2)
        f = x - i
        ii = mi.UInt32(i)
        a = dr.gather(mi.Float64, tab, ii)
        b = dr.gather(mi.Float64, tab, ii + 1)
        return a + (b - a) * f
