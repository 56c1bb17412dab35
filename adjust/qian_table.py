"""Qian et al.'s table of estimated precision (docs/references.md), and its reproduction cell by cell.

The paper gives alpha0 = 120, delta0 = 25, kappa0 = 3 deg and m0 = 5 um, but not f, d or the star layouts.
What reproduces it (fitted by ``tests/adjust/test_qian_table.py``, which holds every reproducible cell to
0.0005" + 0.1 %): d = f/6; each row's effective f (as if its m0 were an a-posteriori estimate) of
:data:`EFFECTIVE_F_MM`; formula (8) as printed but without the ``tan^2(delta0) Q22`` term in M_kappa0;
formula (7) with L = 2d = f/3; the n = 9 "theoretic" row is eq. (4) for a 3 x 3 grid of spacing d. That is
18 + 18 + 3 = 39 cells. The other 15 (the "theoretic" rows for n = 5, 15, 18, 20, 25) come from eq. (4) for
the paper's test photographs, whose layouts it does not give: :func:`table_rows` computes them for a stated
layout (:data:`THEORETIC_LAYOUT`) and marks them as not comparable.
"""

from __future__ import annotations

from types import MappingProxyType

import numpy as np

from . import precision as P

__all__ = ["TABLE_ARCSEC", "EFFECTIVE_F_MM", "M0_MM", "ALPHA0_DEG", "DELTA0_DEG", "KAPPA0_DEG", "THEORETIC_LAYOUT",
           "ABS_TOL_ARCSEC", "REL_TOL", "table_rows"]

#: the paper's table: n -> (theoretic, eq. 7, eq. 8), each (M_alpha0, M_delta0, M_kappa0) in arcsec
TABLE_ARCSEC = MappingProxyType({
    5: ((4.263, 3.820, 17.496), (1.766, 1.766, 5.297), (4.213, 3.818, 18.093)),
    9: ((2.964, 2.686, 14.274), (0.774, 0.774, 2.322), (2.970, 2.692, 15.134)),
    15: ((1.981, 1.797, 10.560), (0.370, 0.370, 1.109), (1.985, 1.799, 11.180)),
    18: ((1.705, 1.545, 9.188), (0.285, 0.285, 0.855), (1.708, 1.548, 9.886)),
    20: ((1.626, 1.474, 9.169), (0.255, 0.255, 0.766), (1.628, 1.475, 9.552)),
    25: ((1.403, 1.272, 8.331), (0.194, 0.194, 0.581), (1.404, 1.272, 8.452)),
})
#: each row's effective principal distance (mm), fitted to five digits (the module docstring)
EFFECTIVE_F_MM = MappingProxyType({5: 118.00, 9: 125.63, 15: 146.08, 18: 155.05, 20: 154.42, 25: 160.22})
M0_MM = 5e-3
ALPHA0_DEG, DELTA0_DEG, KAPPA0_DEG = 120.0, 25.0, 3.0
#: the layout our "theoretic" cells use where the paper's is unknown: n/4 concentric squares when 4 divides n,
#: else a uniform random layout over the format (seed n)
THEORETIC_LAYOUT = "concentric squares (n divisible by 4), else uniform random over the format (seed n)"
#: a cell agrees when within this (the table prints 3 decimals; the focal lengths have 5 digits)
ABS_TOL_ARCSEC = 0.0005
REL_TOL = 1e-3


def _layout(n: int, d: float) -> tuple[np.ndarray, str]:
    if n == 9:
        return P.layout_grid(9, d), "3 x 3 grid of spacing d (the paper's)"
    if n % 4 == 0:
        return P.layout_squares(n, d), f"{n // 4} concentric squares (ours)"
    return np.random.default_rng(n).uniform(-d, d, (n, 2)), "uniform random, seed n (ours)"


def table_rows() -> list[dict]:
    """Every cell of the table: n, formula, angle, the paper's value, ours, whether they can be compared (the
    paper's layout known) and whether they agree; with the f, d and layout used."""
    a0, d0, k0 = np.radians([ALPHA0_DEG, DELTA0_DEG, KAPPA0_DEG])
    rows = []
    for n, (theo, eq7, eq8) in TABLE_ARCSEC.items():
        f = EFFECTIVE_F_MM[n]
        d = f / 6
        xy, layout = _layout(n, d)
        cells = (("theoretic (4)", P.classical(xy, f, M0_MM, a0, d0, k0), theo, n == 9, layout),
                 ("(7)", P.manual_eq7(n, f, 2 * d, M0_MM), eq7, True, "L = 2d"),
                 ("(8)", P.qian_eq8(n, f, d, M0_MM, d0, kappa_tan_term=False), eq8, True, "as printed"))
        for name, got, want, comparable, how in cells:
            ours = got.arcsec()
            for k, angle in enumerate(("ra", "dec", "swing")):
                v = ours[f"{angle}_arcsec"]
                rows.append({"n": n, "formula": name, "angle": angle, "paper_arcsec": want[k], "ours_arcsec": v,
                             "comparable": comparable, "f_mm": f, "d_mm": d, "layout": how,
                             "agrees": bool(abs(v - want[k]) <= ABS_TOL_ARCSEC + REL_TOL * abs(want[k]))
                             if comparable else None})
    return rows
