"""Named constants of angle units and of physics, defined once for every stage.

Where ERFA defines the constant, its value is ERFA's (``tests/scenes/test_units.py`` checks each
against ``erfa``): ``ARCSEC_PER_RAD`` is ``erfa.DR2AS``, ``RAD_PER_ARCSEC`` is ``erfa.DAS2R`` and
``SPEED_OF_LIGHT_M_S`` is ``erfa.CMPS`` (exact by the SI definition of the metre).
"""

from __future__ import annotations

import math

__all__ = ["ARCSEC_PER_RAD", "RAD_PER_ARCSEC", "RAD_PER_MAS", "SPEED_OF_LIGHT_M_S"]

#: arcseconds in one radian (multiply radians by it to get arcseconds)
ARCSEC_PER_RAD = 180.0 / math.pi * 3600.0
#: radians in one arcsecond (multiply arcseconds by it to get radians)
RAD_PER_ARCSEC = math.pi / 180 / 3600
#: radians in one milliarcsecond; written pi / (180 * 3.6e6), which is one ulp from RAD_PER_ARCSEC / 1000,
#: as the catalogue code always had it (so rendered products keep their bytes)
RAD_PER_MAS = math.pi / (180 * 3600e3)
#: the speed of light in vacuum, m/s (exact)
SPEED_OF_LIGHT_M_S = 299_792_458.0
