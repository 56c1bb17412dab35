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


def test_a_leap_second_is_a_valid_utc_instant():
    """2016-12-31T23:59:60 exists (ERFA's leap-second table): one second after 23:59:59 and one before the new
    year in TT; 23:59:60 on a day without one is refused with the reason."""
    import pytest

    from stellarframe.scenes.timescales import parse_epoch_utc

    def tt_s(text):
        e = parse_epoch_utc(text)
        return (e.tt1 - 2457753.5 + e.tt2) * 86400.0

    leap = tt_s("2016-12-31T23:59:60")
    assert leap - tt_s("2016-12-31T23:59:59") == pytest.approx(1.0, abs=1e-6)
    assert tt_s("2017-01-01T00:00:00") - leap == pytest.approx(1.0, abs=1e-6)
    assert tt_s("2016-12-31T23:59:60.5Z") - leap == pytest.approx(0.5, abs=1e-6)
    with pytest.raises(ValueError, match="no leap second"):
        parse_epoch_utc("2016-12-30T23:59:60")
