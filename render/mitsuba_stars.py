"""Star fields rendered by Mitsuba 3 (the renderer of record): light tracing of tiny emitters.

Each catalogue star near the field is a ``disk`` area emitter facing the camera at D = 1000 units
along its *natural* direction (parallax and solar deflection applied in float64 by the truth
model), in the nominal camera frame; its radius subtends 0.01 px. The ``ptracer`` integrator
(max_depth 1) samples a point on an emitter and connects it to the stellarframe sensor
(:mod:`.mitsuba_sensor`), which applies aberration, refraction, distortion and the PSF sample.
Every star gets the same number of light paths (W H spp / n) whatever its brightness.

Photometry: the ``stellarlight`` integrator (:mod:`.mitsuba_integrator`) gives each of a star's
paths flux / paths, so its splats add up to its expected electrons exactly (what falls outside a
crop window is dropped). The emitters' radiance L = flux D^2 / A keeps the scene physical for
Mitsuba's own integrators too (``ptracer`` with this sensor splats L A / D^2 = flux per star).
"""

from __future__ import annotations

import numpy as np

from stellarframe.scenes.forward import FieldStars, ForwardModel, natural_directions, sensor_effects
from stellarframe.scenes.model import Scene
from stellarframe.scenes.psf_profile import gaussian_sigma_px, psf_model
from stellarframe.scenes.smear import smear_rotations
from .mitsuba_integrator import StellarLightConfig, integrator_class
from .mitsuba_plugins import PluginRegistry
from .mitsuba_sensor import SensorConfig, sensor_class
from .variant import use_vector_variant

__all__ = ["render_expected_mitsuba", "star_scene", "sensor_config", "DISTANCE", "ANGULAR_RADIUS_PX"]

DISTANCE = 1000.0
#: the emitter disk's radius in pixels of angle (a point source for any PSF of >= 0.3 px)
ANGULAR_RADIUS_PX = 0.01


def sensor_config(scene: Scene, fm: ForwardModel, psf="scene") -> SensorConfig:
    """The star sensor's configuration for a scene: intrinsics, effects, PSF, in the nominal camera frame."""
    cam = fm.intrinsics
    R = fm.R_cam_from_icrs
    fx = sensor_effects(scene, fm.observer)
    v = None if fx["velocity_c"] is None else tuple(float(c) for c in R @ fx["velocity_c"])
    z = None if fx["zenith"] is None else tuple(float(c) for c in R @ fx["zenith"])
    o = scene.optics
    return SensorConfig(
        f_px=cam.f_px, cx=cam.cx, cy=cam.cy, dist=tuple(float(c) for c in cam.dist), velocity_c=v,
        w2=float(fx["w2"]), zenith=z, refa=float(fx["refa"]), refb=float(fx["refb"]),
        sigma_px=gaussian_sigma_px(scene), vignetting=o.vignetting == "cos4",
        psf=psf_model(scene) if isinstance(psf, str) else psf,
        rotations=smear_rotations(scene))


def render_expected_mitsuba(scene: Scene, fm: ForwardModel, wide: FieldStars, flux_e, *, spp: int | None = None,
                            crop: tuple | None = None, stars=None, psf="scene",
                            per_path_mapping: bool = False) -> tuple[np.ndarray, str]:
    """Expected star electrons per pixel (no sky, no noise), (H, W) float64, and the variant used.

    ``crop`` = (x0, y0, w, h) renders that pixel window only (tiles). ``per_path_mapping``: the
    integrator's reference route (the forward model per path, :class:`StellarLightConfig`).
    """
    variant = use_vector_variant(scene, ' or use renderer = "analytic"')
    import mitsuba as mi

    cam = fm.intrinsics
    x0, y0, cw, ch = crop if crop is not None else (0, 0, cam.width_px, cam.height_px)
    if len(wide.stars) == 0:
        return np.zeros((ch, cw)), variant
    spp_ = int(spp or scene.render.spp)
    with PluginRegistry() as plugins:
        mscene = star_scene(scene, fm, wide, flux_e, plugins, spp=spp_, crop=(x0, y0, cw, ch), stars=stars, psf=psf,
                            per_path_mapping=per_path_mapping)
        img = mi.render(mscene, spp=spp_, seed=int(scene.scene.seed % 2**31))
        # TensorXf.numpy() is a zero-copy view; np.array(img) would walk the tensor element by element
        return img.numpy().astype(np.float64).reshape(ch, cw), variant


def star_scene(scene: Scene, fm: ForwardModel, wide: FieldStars, flux_e, plugins: PluginRegistry, *, spp: int,
               crop: tuple, stars=None, psf="scene", per_path_mapping: bool = False):
    """The Mitsuba scene of a star field (``mi.Scene``; the variant set): one disk emitter per star, the
    stellarframe sensor with its film cropped to ``crop`` = (x0, y0, w, h), the ``stellarlight``
    integrator; its plugins' configurations live in ``plugins``."""
    import mitsuba as mi
    from mitsuba import ScalarTransform4f as T

    cam = fm.intrinsics
    x0, y0, cw, ch = crop
    r = DISTANCE * ANGULAR_RADIUS_PX / cam.f_px
    area = np.pi * r * r
    p = natural_directions(wide.stars if stars is None else stars, fm.observer, scene) @ fm.R_cam_from_icrs.T
    rfilter = {"type": "box"}  # the sensor samples the PSF; the box filter integrates over the pixel
    flux = np.asarray(flux_e, float)
    cfg = sensor_config(scene, fm, psf)  # psf: the scene's PSF model, when the caller has built it
    # a third coordinate only for a smeared frame: the unsmeared shifts stay what they were
    shifts = np.random.default_rng(scene.scene.seed).integers(0, 2**32, size=(len(flux), 3 if cfg.smeared else 2),
                                                              dtype=np.uint64).astype(np.uint32)
    d = {
        "type": "scene",
        "integrator": {"type": plugins.add("integrator", integrator_class,
                                           StellarLightConfig(shifts, flux, per_path_mapping))},
        "sensor": {"type": plugins.add("sensor", sensor_class, cfg),
                   "film": {"type": "hdrfilm", "width": cam.width_px, "height": cam.height_px,
                            "crop_offset_x": int(x0), "crop_offset_y": int(y0), "crop_width": int(cw),
                            "crop_height": int(ch), "pixel_format": "luminance", "component_format": "float32",
                            "rfilter": rfilter, "sample_border": True},
                   "sampler": {"type": scene.render.sampler, "sample_count": int(spp)}},
    }
    for i, (pi, fi) in enumerate(zip(p, flux)):
        # on the plane Z = D (exact in float32), so X/Z carries only half an ulp of rounding
        pos = pi / pi[2] * DISTANCE
        up = [0.0, 1.0, 0.0] if abs(pi[1]) < 0.9 else [1.0, 0.0, 0.0]
        d[f"star{i}"] = {
            "type": "disk",
            # the disk's normal (+z) must face the camera at the origin: light leaves its front
            "to_world": T().look_at(origin=pos.tolist(), target=[0.0, 0.0, 0.0], up=up) @ T().scale(r),
            "emitter": {"type": "area", "radiance": {"type": "uniform", "value": float(fi * DISTANCE**2 / area)}},
        }
    return mi.load_dict(d)
