"""Qian et al.'s table of estimated precision, reproduced cell by cell (docs/conventions.md "Reference results reproduced").

The paper gives alpha0 = 120, delta0 = 25, kappa0 = 3 deg, m0 = 5 um, but not f, d or the layouts.
What reproduces it: d = f/6; each row's effective f (as if its m0 were an a-posteriori estimate):
118.00, 125.63, 146.08, 155.05, 154.42, 160.22 mm for n = 5, 9, 15, 18, 20, 25; formula (8) as printed
but without the tan^2(delta0) Q22 term in M_kappa0; formula (7) with L = 2d = f/3; the n = 9
"theoretic" row is eq. (4) for a 3 x 3 grid of spacing d. That is 18 + 18 + 3 = 39 cells.
The other 15 cells (the "theoretic" rows for n = 5, 15, 18, 20, 25) come from eq. (4) for star
layouts the paper does not give (its test photographs), so they cannot be checked.
"""

import numpy as np

from stellarframe.scenes.units import ARCSEC_PER_RAD
import pytest

from stellarframe.adjust import precision as P
from stellarframe.adjust.qian_table import EFFECTIVE_F_MM, TABLE_ARCSEC

#: The table prints 3 decimals and the focal lengths are fitted to 5 digits: 0.0005" + 0.1 %
ABS_TOL_ARCSEC = 0.0005
REL_TOL = 1e-3

M0_MM = 5e-3
DELTA0 = np.radians(25.0)
# the paper's numbers (transcribed once, in the library) and the fitted focal lengths
F_MM = dict(EFFECTIVE_F_MM)
TABLE = dict(TABLE_ARCSEC)


def _close(got, want):
    return abs(got - want) <= ABS_TOL_ARCSEC + REL_TOL * abs(want)


def _cells():
    out = []
    for n, (theo, eq7, eq8) in TABLE.items():
        f = F_MM[n]
        d = f / 6
        g7 = P.manual_eq7(n, f, 2 * d, M0_MM)
        g8 = P.qian_eq8(n, f, d, M0_MM, DELTA0, kappa_tan_term=False)
        for name, got, want in (("(7)", g7, eq7), ("(8)", g8, eq8)):
            for k, angle in enumerate(("ra", "dec", "swing")):
                out.append((n, name, angle, getattr(got, angle) * ARCSEC_PER_RAD, want[k]))
        if n == 9:
            g4 = P.classical(P.layout_grid(9, d), f, M0_MM, np.radians(120.0), DELTA0, np.radians(3.0))
            for k, angle in enumerate(("ra", "dec", "swing")):
                out.append((n, "theoretic", angle, getattr(g4, angle) * ARCSEC_PER_RAD, theo[k]))
    return out


CELLS = _cells()


def test_there_are_39_reproducible_cells():
    assert len(CELLS) == 39


@pytest.mark.parametrize("n,formula,angle,got,want", CELLS, ids=[f"n{c[0]}-{c[1]}-{c[2]}" for c in CELLS])
def test_cell(n, formula, angle, got, want):
    assert _close(got, want), f"n={n} {formula} {angle}: {got:.4f} vs the paper's {want}"


@pytest.mark.parametrize("n", [4, 8, 12, 16, 24])
def test_eq8_is_exact_for_concentric_squares(n):
    """Eq. (8) (with the tan^2 term) equals eq. (4) for n/4 concentric squares, to 1e-8 relative."""
    f = 125.63
    d = f / 6
    a0, d0, k0 = np.radians([120.0, 25.0, 3.0])
    g4 = P.classical(P.layout_squares(n, d), f, M0_MM, a0, d0, k0)
    g8 = P.qian_eq8(n, f, d, M0_MM, d0)
    assert np.allclose([g4.ra, g4.dec, g4.swing], [g8.ra, g8.dec, g8.swing], rtol=1e-8, atol=0)


def test_eq5_eq6_equal_the_classical_covariance():
    f, d = 125.63, 125.63 / 6
    for dec in (0.0, 25.0, 70.0):
        a0, d0, k0 = np.radians([120.0, dec, 3.0])
        for n, formula in ((4, P.qian_eq5), (9, P.qian_eq6)):
            g4 = P.classical(P.layout_grid(n, d), f, M0_MM, a0, d0, k0)
            g = formula(f, d, M0_MM, d0)
            assert np.allclose([g4.ra, g4.dec, g4.swing], [g.ra, g.dec, g.swing], rtol=1e-8, atol=0)


def test_the_library_table_and_its_reproduction():
    """adjust/qian_table.py's reproduction (the command line's ``precision --table qian``): its 39 comparable
    cells agree, the 15 others are marked as not comparable."""
    from stellarframe.adjust.qian_table import table_rows

    rows = table_rows()
    comparable = [r for r in rows if r["comparable"]]
    assert len(comparable) == 39 and all(r["agrees"] for r in comparable)
    assert len(rows) - len(comparable) == 15 and all(r["agrees"] is None for r in rows if not r["comparable"])


def test_precision_table_from_the_command_line(capsys):
    import json

    from stellarframe.pipeline.cli import main

    assert main(["precision", "--table", "qian", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 54 and sum(bool(r["agrees"]) for r in rows) == 39
    assert main(["precision", "--stars", "5"]) == 2  # without --table the geometry is required
    assert "--layout" in capsys.readouterr().err
