"""Motion smear: the camera turns at ``attitude.rate_deg_s`` during the exposure (docs/star-path.md "PSF").

The exposure is cut into K equal sub-exposures; in sub-exposure k, mid-time
t_k = ((k + 1/2) / K - 1/2) T from mid-exposure, a direction fixed on the sky is seen in the camera
frame at ``exp(-[omega t_k]x) X`` (the camera frame turns by +omega t_k). Each sub-exposure images the
star with the static PSF and a 1/K share of its electrons, in both renderers (Mitsuba's sensor picks
the sub-exposure from a third sample coordinate), so the two agree exactly in expectation and the
truth is the star's mid-exposure place. K gives :data:`SMEAR_STEPS_PER_PX` steps per pixel of the
longest path in the format, so the steps are as fine as the PSF tables' cells.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import SceneError
from .model import Scene
from .rotations import rotvec_matrix

__all__ = ["SMEAR_STEPS_PER_PX", "SMEAR_MAX_PX", "smear_rotations", "smear_length_px"]

#: sub-exposures per pixel of image motion
SMEAR_STEPS_PER_PX = 8
#: a star tracker's frame with a longer trail is a streak, not a star: refused
SMEAR_MAX_PX = 64.0


def smear_length_px(scene: Scene) -> float:
    """An upper bound on the trail length of any star in the format (px): |omega| T (f + r_corner)."""
    cam = scene.camera
    w = np.radians(np.asarray(scene.attitude.rate_deg_s, float))
    f_px = cam.focal_length_mm / (cam.pixel_pitch_um * 1e-3)
    r_corner = 0.5 * math.hypot(cam.width_px, cam.height_px)
    return float(np.linalg.norm(w) * scene.optics.exposure_s * (f_px + r_corner))


def smear_rotations(scene: Scene) -> np.ndarray:
    """(K, 3, 3): the camera-frame rotation of each sub-exposure (identity alone when not smeared)."""
    length = smear_length_px(scene)
    if length == 0.0:
        return np.eye(3)[None]
    if length > SMEAR_MAX_PX:
        raise SceneError(f"the stars trail up to {length:.0f} px over the exposure (more than {SMEAR_MAX_PX:g}): "
                         "expected a rate and exposure that leave star images", file=scene.source, table="attitude",
                         key="rate_deg_s")
    k = max(1, int(math.ceil(SMEAR_STEPS_PER_PX * length)))
    w = np.radians(np.asarray(scene.attitude.rate_deg_s, float))
    t = ((np.arange(k) + 0.5) / k - 0.5) * scene.optics.exposure_s
    return rotvec_matrix(-t[:, None] * w[None, :])
