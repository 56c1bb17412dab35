"""Tests of a Monte Carlo campaign: do the errors match their predicted sigmas, and are they unbiased?

Each test returns its figure, the band that the trial count allows and whether the figure lies in it,
so that a campaign reports the figure, the band and the trial count and flags every failure
(docs/conventions.md "Monte Carlo statistics"). Bands come from the sampling distributions, never from
a tolerance chosen to pass:

- sigma ratio: rms of the normalised errors e / sigma over N trials; N r^2 is chi-square with N degrees
  of freedom when the sigmas are right, so the 95 % band is sqrt(chi2_{0.025, 0.975}(N) / N);
- bias: the mean error over its standard error s / sqrt(N) is Student-t with N - 1 degrees of freedom;
  it fails beyond ``z_max`` (3 by default: 0.3 % false alarms per angle). Where every trial shares one draw
  of an error (a calibration made once per campaign) of stated sigma c, the mean's null distribution is
  N(0, s^2 / N + c^2), and z is taken against that;
- a rate (chi-square rejections, normalised errors beyond 3.29): k of N against the nominal p0, the band
  p0 +- 3 sqrt(p0 (1 - p0) / N) of the binomial (0.3 % false alarms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special

__all__ = ["TestResult", "sigma_ratio_test", "bias_test", "rate_test", "BIAS_Z_MAX", "RATE_K_SIGMA",
           "TAIL_Z", "TAIL_P"]

#: |mean error| / standard error beyond which a bias is declared (the acceptance rule of campaigns)
BIAS_Z_MAX = 3.0
#: binomial sigmas of a rate's band
RATE_K_SIGMA = 3.0
#: the tail of the normalised errors counted per star: |z| > 3.29 holds 0.100 % of a unit Gaussian
TAIL_Z = 3.29
TAIL_P = float(2 * special.ndtr(-TAIL_Z))


@dataclass(frozen=True)
class TestResult:
    """One test: ``value`` against ``band`` (lo, hi) from ``n`` samples; ``passed`` when inside."""

    name: str
    value: float
    band: tuple[float, float]
    n: int
    passed: bool

    def record(self) -> dict:
        return {"value": self.value, "band": list(self.band), "n": self.n, "passed": self.passed}

    def describe(self) -> str:
        return f"{self.name} {self.value:.4g} outside [{self.band[0]:.4g}, {self.band[1]:.4g}] (n = {self.n})"


def sigma_ratio_test(normalised_errors, name: str = "sigma ratio", level: float = 0.95) -> TestResult:
    """rms of the normalised errors (N,) against its chi-square band (see the module docstring)."""
    z = np.asarray(normalised_errors, float)
    n = int(z.size)
    r = float(np.sqrt(np.mean(z**2))) if n else math.nan
    a = (1 - level) / 2
    # scipy.stats.chi2.ppf's own formula, 2 gammaincinv(n / 2, q) (docs/architecture.md "Imports")
    lo = float(np.sqrt(2 * special.gammaincinv(n / 2, a) / n)) if n > 1 else math.nan
    hi = float(np.sqrt(2 * special.gammaincinv(n / 2, 1 - a) / n)) if n > 1 else math.nan
    return TestResult(name, r, (lo, hi), n, bool(lo <= r <= hi))


def bias_test(errors, name: str = "bias z", z_max: float = BIAS_Z_MAX,
              common_sigma: float = 0.0) -> tuple[TestResult, float, float]:
    """(test of z = mean / standard error within +-z_max, the mean, its standard error of the trials alone).

    ``common_sigma``: the stated sigma of an error every trial shares (one draw per campaign), in the errors'
    unit; z is then the mean over sqrt(se^2 + common_sigma^2)."""
    e = np.asarray(errors, float)
    n = int(e.size)
    mean = float(np.mean(e)) if n else math.nan
    se = float(np.std(e, ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    scale = math.hypot(se, common_sigma) if n > 1 else math.nan
    z = mean / scale if scale > 0 else math.nan
    return TestResult(name, z, (-z_max, z_max), n, bool(abs(z) <= z_max)), mean, se


def rate_test(count: int, n: int, p0: float, name: str = "rate", k_sigma: float = RATE_K_SIGMA) -> TestResult:
    """``count`` events in ``n`` trials against the nominal rate ``p0`` (binomial band)."""
    rate = count / n if n else math.nan
    half = k_sigma * math.sqrt(p0 * (1 - p0) / n) if n else math.nan
    return TestResult(name, rate, (max(p0 - half, 0.0), p0 + half), n, bool(abs(rate - p0) <= half))
