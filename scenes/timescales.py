"""Epochs: UTC strings to two-part Julian dates in UTC, TT and TDB via ERFA.

TDB is taken equal to TT: the difference (< 1.7 ms) moves the Earth by < 0.06 m and changes
its velocity by < 1e-5 m/s, far below anything an image can show.
UT1 is taken equal to UTC (|DUT1| < 0.9 s): it only enters the Earth rotation angle for
ground sites, where 0.9 s rotates the zenith by 14" and changes refraction negligibly.
"""

from __future__ import annotations

import datetime as _dt
import re
import warnings
from dataclasses import dataclass

import erfa

__all__ = ["Epoch", "parse_epoch_utc", "JD_J1991_25"]

#: Julian date (TT) of the Hipparcos catalogue epoch J1991.25 (ESA 1997, Vol. 1, Sect. 1.2.3).
JD_J1991_25 = sum(erfa.epj2jd(1991.25))


@dataclass(frozen=True)
class Epoch:
    """An instant as two-part Julian dates.

    Attributes
    ----------
    utc1, utc2 : float
        Quasi-JD in UTC (ERFA convention).
    tt1, tt2 : float
        Julian date in TT; also used as TDB (module docstring).
    """

    utc1: float
    utc2: float
    tt1: float
    tt2: float

    @property
    def tdb1(self) -> float:
        return self.tt1

    @property
    def tdb2(self) -> float:
        return self.tt2

    @property
    def julian_epoch_tt(self) -> float:
        """Julian epoch (years) in TT, e.g. 2026.41."""
        return float(erfa.epj(self.tt1, self.tt2))


def parse_epoch_utc(text: str) -> Epoch:
    """Parse an ISO-8601 UTC string (``"2026-06-01T00:00:00"``, optional fraction or ``Z``).

    Raises
    ------
    ValueError
        When the text is not an ISO-8601 date-time or lies outside 1900-2200.
    """
    if not isinstance(text, str):
        raise ValueError(f"expected an ISO-8601 UTC string such as \"2026-06-01T00:00:00\", got {text!r}")
    s = text.strip()
    if s.endswith("Z"):
        s = s[:-1]
    # a leap second (23:59:60): Python's datetime has none; ERFA's dtf2d takes it where the day has one
    leap = re.fullmatch(r"(.*T23:59:)60((?:\.\d+)?)(.*)", s)
    if leap:
        s = leap.group(1) + "59" + leap.group(2) + leap.group(3)
    try:
        t = _dt.datetime.fromisoformat(s)
    except ValueError:
        raise ValueError(f"cannot parse {text!r} as an ISO-8601 UTC date-time "
                         "(expected e.g. \"2026-06-01T00:00:00\")") from None
    if t.tzinfo is not None:
        if t.utcoffset() != _dt.timedelta(0):
            raise ValueError(f"{text!r} has a non-UTC offset; give the instant in UTC")
        t = t.replace(tzinfo=None)
    if not 1900 <= t.year <= 2200:
        raise ValueError(f"{text!r} is outside 1900-2200, where ERFA's Earth ephemeris (epv00) is valid")
    sec = t.second + t.microsecond * 1e-6 + (1.0 if leap else 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", erfa.ErfaWarning)
        try:
            utc1, utc2 = erfa.dtf2d("UTC", t.year, t.month, t.day, t.hour, t.minute, sec)
        except erfa.ErfaWarning:
            raise ValueError(f"{text!r}: that UTC day has no leap second (23:59:60 exists only at the end of a day "
                             "with one, e.g. 2016-12-31)") from None
    tai1, tai2 = erfa.utctai(utc1, utc2)
    tt1, tt2 = erfa.taitt(tai1, tai2)
    return Epoch(float(utc1), float(utc2), float(tt1), float(tt2))
