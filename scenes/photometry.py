"""Magnitude to expected photo-electrons.

    N_e = Phi_0 10^(-0.4 m) * pi (D/2)^2 * t * tau * QE

``Phi_0`` is the photon flux of a magnitude-0 star above the atmosphere in the camera's band.
The default, 8.4e9 photons s^-1 m^-2, is the Johnson V band: f_lambda(V=0) = 3.63e-9 erg s^-1 cm^-2
A^-1 at 5448 A over an 840 A FWHM (Bessell, Castelli & Plez 1998, A&A 333, 231, Table A2), i.e.
3.05e-6 erg s^-1 cm^-2 / 3.65e-12 erg per photon = 8.4e5 photons s^-1 cm^-2. Hipparcos Hp is used as
the magnitude (Hp - V is within +-0.1 mag for B-V < 0.8); set ``optics.zero_point_photons_per_m2_s``
for another band.
"""

from __future__ import annotations

import numpy as np

__all__ = ["expected_electrons", "V_ZERO_POINT_PHOTONS_PER_M2_S"]

V_ZERO_POINT_PHOTONS_PER_M2_S = 8.4e9


def expected_electrons(mag, *, aperture_mm: float, exposure_s: float, quantum_efficiency: float,
                       transmission: float = 1.0,
                       zero_point_photons_per_m2_s: float = V_ZERO_POINT_PHOTONS_PER_M2_S) -> np.ndarray:
    """Expected photo-electrons of stars of magnitude ``mag`` (array) in one exposure."""
    area_m2 = np.pi * (aperture_mm * 1e-3 / 2) ** 2
    return (zero_point_photons_per_m2_s * 10 ** (-0.4 * np.asarray(mag, float)) * area_m2 * exposure_s
            * transmission * quantum_efficiency)
