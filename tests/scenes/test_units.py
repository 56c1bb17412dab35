"""The named unit constants against ERFA's (the independent definition)."""

import erfa

from stellarframe.scenes.units import ARCSEC_PER_RAD, RAD_PER_ARCSEC, RAD_PER_MAS, SPEED_OF_LIGHT_M_S

#: one unit in the last place of a float64 near 1 (the milliarcsecond is written another way, see units.py)
ULP = 2.3e-16


def test_constants_equal_erfa():
    assert ARCSEC_PER_RAD == erfa.DR2AS
    assert RAD_PER_ARCSEC == erfa.DAS2R
    assert SPEED_OF_LIGHT_M_S == erfa.CMPS
    assert abs(RAD_PER_MAS / (erfa.DAS2R / 1000) - 1) <= ULP
    assert abs(ARCSEC_PER_RAD * RAD_PER_ARCSEC - 1) <= ULP
