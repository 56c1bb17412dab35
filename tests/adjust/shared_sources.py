"""Shared error sources for the combined adjustment's tests (adjust/shared_errors.py, adjust/data_snooping.py)."""

from __future__ import annotations

import numpy as np

from stellarframe.adjust.shared_errors import SharedErrors


def interpolation_like_sources(n_obs: int, sigma_mm: float, rng: np.random.Generator, n_src: int = 6
                               ) -> tuple[SharedErrors, np.ndarray]:
    """Every observation shares two of ``n_src`` sources of ``sigma_mm`` (a reseau cell's crosses, say) at
    interpolation-like weights w and 1 - w. Returns the sources and their loadings times sigma, L (n_obs, n_src):
    an observation's shared error per axis is ``L @ e`` for unit normal source draws e."""
    sig_src = np.full(n_src, float(sigma_mm))
    loads = []
    L = np.zeros((n_obs, n_src))
    for k in range(n_obs):
        s = rng.choice(n_src, 2, replace=False)
        w = rng.uniform(0.2, 0.8)
        loads.append(((int(s[0]), w), (int(s[1]), 1.0 - w)))
        L[k, s[0]] += w * sig_src[s[0]]
        L[k, s[1]] += (1.0 - w) * sig_src[s[1]]
    return SharedErrors(tuple(f"s{i}" for i in range(n_src)), sig_src, tuple(loads)), L
