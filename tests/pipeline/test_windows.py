"""Windowed trials (pipeline/windows.py): the noise model the fits weight by is the detector's at the true sky."""

import dataclasses

import numpy as np

from stellarframe.pipeline.windows import calibrated_rms_adu, simulate_windows
from stellarframe.scenes.catalog import load_hipparcos
from stellarframe.scenes.loader import load_scene

from ..conftest import SCENES

#: the median of ~100 fitted window backgrounds (each ~0.9 ADU sd) is good to ~0.1 ADU, 0.1 % of the rms:
#: 0.5 % is 5 of its sigmas, and a third of the 1.7 % by which the border median overstated it
NOISE_RMS_REL_TOL = 5e-3


def test_windowed_noise_model_is_the_detectors_at_the_true_sky():
    sc = load_scene(SCENES / "qian-stellar.toml")
    d = sc.detector
    exact = calibrated_rms_adu(d.bias_adu + d.sky_e_per_px / d.gain_e_per_adu, d)
    memo: dict = {}
    cat = load_hipparcos()
    for seed in (1, 2, 3):
        rec = simulate_windows(dataclasses.replace(sc, scene=dataclasses.replace(sc.scene, seed=seed)), cat, memo)
        assert abs(rec["noise_rms_adu"] / exact - 1) <= NOISE_RMS_REL_TOL, (seed, rec["noise_rms_adu"], exact)
    # the formula itself: (sky_e + read^2) / gain^2 + 1/12 ADU^2
    assert exact == np.sqrt((d.sky_e_per_px + d.read_noise_e**2) / d.gain_e_per_adu**2 + 1 / 12)
