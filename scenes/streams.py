"""The random streams, registered once (docs/architecture.md "State").

Every draw of a simulation is keyed by the scene seed and a stream index, ``SeedSequence([seed, index,
*extra])``, so switching one effect on or off never changes another's numbers and the same scene and seed
give the same products. The detector noise of a star field takes the seed itself
(``default_rng(seed)``); a campaign's trial seeds are ``SeedSequence([seed, trial])`` of the base scene's
seed (pipeline/campaign.py ``trial_seed``).
"""

from __future__ import annotations

from types import MappingProxyType

import numpy as np

__all__ = ["STREAMS", "stream", "stream_seed"]

#: stream name -> index (indices are part of the products' reproducibility: never renumber)
STREAMS = MappingProxyType({
    # the star field (stellar scenes)
    "true_sky": 1,              # the true places, drawn from the catalogue's errors (render/stars.py)
    "prior_attitude": 2,        # the a-priori attitude the chain starts from (pipeline/stellar.py)
    "psf_calibration": 3,       # the seeds of the PSF calibration exposures (pipeline/psf_calibration.py)
    "interior_calibration": 4,  # the calibrated interior orientation's errors (adjust/interior_calibration.py)
    "pointing": 5,              # the exposure's true pointing about the scene's attitude (pipeline/stellar.py)
    # the terrain frame (terrain scenes)
    "film": 7, "scanner": 8, "reseau": 9, "landmarks": 10, "dem": 11, "albedo": 12, "noise": 13, "unflatness": 14,
    # the mission (scenes/mission.py, pipeline/mission.py)
    "mission_landmarks": 20, "relative_orientation": 21, "mission_stellar": 22, "mission_windows": 23,
    "mission_calibration": 24, "mission_ephemeris": 25, "mission_control": 26,
    # 27 was the single-model analysis's Monte Carlo propagation (replaced by its exact shares): not to be reused
    # studies
    "budget": 88, "budget_spacing": 89, "gopss_case": 91, "triangulate_case": 92, "triangulate_trial": 93,
})


def stream(seed: int, name: str, *extra: int) -> np.random.Generator:
    """The generator of one random part of a simulation (independent of every other part)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), STREAMS[name], *extra]))


def stream_seed(seed: int, name: str, *extra: int) -> int:
    """A 32-bit seed drawn from a stream (for code that takes an integer seed)."""
    return int(np.random.SeedSequence([int(seed), STREAMS[name], *extra]).generate_state(1)[0])
