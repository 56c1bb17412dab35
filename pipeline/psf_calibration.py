"""The instrument team's PSF calibration: an effective PSF from a sequence of exposures (docs/star-path.md "PSF").

A frame's own few dozen bright stars leave its ePSF noisy (measure/epsf.py), so the team calibrates it
from ``measure.psf_calibration_frames`` exposures of the same camera at nearby pointings, as a star
tracker's PSF is calibrated on the ground or in commissioning. Here those exposures are rendered: the
same scene with seeds from the scene seed's own stream (scenes/streams.py ``psf_calibration``, so no trial's noise
is reused) and pointings drawn with the a-priori attitude error (new sub-pixel phases). Each is detected
and fitted with a free-width Gaussian to choose the bright, isolated, unsaturated stars; the ePSF is
built from all of them at once. Nothing of the frames' truth is read. A campaign calibrates once per
sweep point, before its trials: the calibration is drawn per campaign.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from stellarframe.measure.epsf import EffectivePsf, EpsfFrame
from stellarframe.measure.epsf_repeatability import calibrated_epsf
from stellarframe.measure.image_io import MeasuredImage
from stellarframe.measure.psf_estimate import estimate_psf_width
from stellarframe.render.detector import saturation_adu
from stellarframe.render.stars import render_star_field
from stellarframe.scenes.catalog import Catalog
from stellarframe.scenes.model import Scene
from stellarframe.scenes.streams import stream

__all__ = ["calibration_scenes", "calibrate_psf"]


def calibration_scenes(scene: Scene) -> list[Scene]:
    """The calibration exposures: the scene at ``measure.psf_calibration_frames`` seeds and nearby pointings."""
    from .stellar import prior_attitude_scene

    n = int(scene.measure.psf_calibration_frames)
    seeds = stream(scene.scene.seed, "psf_calibration").integers(0, 2**62, size=n)
    return [prior_attitude_scene(dataclasses.replace(scene, scene=dataclasses.replace(scene.scene, seed=int(s))))
            for s in seeds]


def calibrate_psf(scene: Scene, catalog: Catalog) -> EffectivePsf | None:
    """The calibrated ePSF of the scene's camera, or None when the exposures hold too few bright stars."""
    from .stellar import design_sigma_px, measure_image

    frames, widths = [], []
    sat = saturation_adu(scene.detector)
    for sc in calibration_scenes(scene):
        r = render_star_field(sc, catalog)
        img = MeasuredImage(r.adu.astype(np.float64), sc.detector.gain_e_per_adu, sat, {})
        det, free = measure_image(img, psf_sigma_px=design_sigma_px(sc), threshold_sigma=sc.measure.detect_threshold_sigma,
                                  fit_sigma=True)
        widths.append(estimate_psf_width(free, det.flags, design_sigma_px(sc)).sigma_px)
        frames.append(EpsfFrame(img.data, det.background, det.rms, img.gain_e_per_adu, free, det.flags))
    if not frames:
        return None
    return calibrated_epsf(frames, width_guess_px=float(np.median(widths)))
