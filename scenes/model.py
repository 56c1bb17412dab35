"""The scene model: frozen dataclasses, one per TOML table (docs/conventions.md "Public interface").

Each field carries its validation in ``metadata`` (type, range, choices, unit); :mod:`.loader`
reads it, so the schema, the defaults and the checks are written once, here. Change a scene with
``dataclasses.replace`` or with ``--set table.key=value`` on the command line.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

__all__ = [
    "REQUIRED", "spec", "SceneInfo", "Distortion", "Camera", "Attitude", "Platform", "Sky", "Optics",
    "Detector", "Atmosphere", "Film", "Terrain", "Adjustment", "Effects", "RenderSettings", "MeasureSettings", "Calibration",
    "Scene",
    "TABLES", "SUBTABLES", "TABLE_SCENES", "SCENE_KINDS",
]


#: The two scene kinds (``scene.kind``): a star field, or a terrain (frame) camera with its reseau.
SCENE_KINDS = ("stellar", "terrain")
STELLAR = ("stellar",)
TERRAIN = ("terrain",)


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()


def spec(default: Any = REQUIRED, *, kind: str = "float", gt=None, ge=None, lt=None, le=None,
         choices: tuple | None = None, length: int | None = None, optional: bool = False, doc: str = "",
         scenes: tuple[str, ...] = SCENE_KINDS):
    """A validated scene field.

    ``kind`` is one of ``float``, ``int``, ``bool``, ``str``, ``floats`` (a list of ``length``
    floats). ``optional`` fields default to None (absent from the file). ``scenes`` names the scene
    kinds (``scene.kind``) the key belongs to: a key of the other kind is refused, not ignored.
    """
    meta = dict(kind=kind, gt=gt, ge=ge, lt=lt, le=le, choices=choices, length=length,
                optional=optional, doc=doc, scenes=scenes)
    if optional:
        return field(default=None, metadata=meta)
    if default is REQUIRED:
        return field(metadata=meta)
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for list defaults")
    return field(default=default, metadata=meta)


@dataclass(frozen=True, kw_only=True)
class SceneInfo:
    kind: str = spec("stellar", kind="str", choices=("stellar", "terrain"), doc="camera type")
    name: str = spec("unnamed", kind="str")
    seed: int = spec(0, kind="int", ge=0, le=2**63 - 1, doc="random seed of the detector noise")
    epoch_utc: str = spec(kind="str", doc='ISO-8601 UTC instant, e.g. "2026-06-01T00:00:00"')
    exposure: int = spec(0, kind="int", ge=0, le=10**6,
                         doc="the exposure's index in a sequence of one camera (a mission's frames): the film's "
                             "deformation, its unflatness and its grain are drawn per exposure; the reseau, the "
                             "scanner and the ground are the same for every exposure")


@dataclass(frozen=True, kw_only=True)
class Distortion:
    """OpenCV's model, names and order (docs/conventions.md)."""

    k1: float = spec(0.0, ge=-10, le=10)
    k2: float = spec(0.0, ge=-100, le=100)
    p1: float = spec(0.0, ge=-1, le=1)
    p2: float = spec(0.0, ge=-1, le=1)
    k3: float = spec(0.0, ge=-1000, le=1000)
    k4: float = spec(0.0, ge=-10, le=10)
    k5: float = spec(0.0, ge=-100, le=100)
    k6: float = spec(0.0, ge=-1000, le=1000)
    s1: float = spec(0.0, ge=-1, le=1)
    s2: float = spec(0.0, ge=-1, le=1)
    s3: float = spec(0.0, ge=-1, le=1)
    s4: float = spec(0.0, ge=-1, le=1)
    tau_x: float = spec(0.0, ge=-0.5, le=0.5, doc="sensor tilt, rad")
    tau_y: float = spec(0.0, ge=-0.5, le=0.5, doc="sensor tilt, rad")

    def coefficients(self) -> tuple[float, ...]:
        """The 14 coefficients in OpenCV's order."""
        return tuple(getattr(self, f.name) for f in fields(self))


@dataclass(frozen=True, kw_only=True)
class Camera:
    focal_length_mm: float = spec(gt=0, le=1e5)
    principal_point_mm: tuple = spec((0.0, 0.0), kind="floats", length=2,
                                     doc="(x0, y0) film coordinates of the principal point, mm")
    pixel_pitch_um: float = spec(gt=0, le=1e4)
    # 16 px: the smallest frame the measuring stages can work on (a background mesh, a detection window)
    width_px: int = spec(kind="int", ge=16, le=200_000)
    height_px: int = spec(kind="int", ge=16, le=200_000)
    distortion: Distortion = field(default_factory=Distortion)


@dataclass(frozen=True, kw_only=True)
class Attitude:
    ra_deg: float = spec(0.0, ge=0, lt=360, doc="Qian's alpha0", scenes=STELLAR)
    dec_deg: float = spec(0.0, ge=-90, le=90, doc="Qian's delta0", scenes=STELLAR)
    swing_deg: float = spec(0.0, gt=-360, lt=360, doc="Qian's kappa0", scenes=STELLAR)
    omega_deg: float = spec(0.0, gt=-180, le=180, doc="terrain, GOPSS eq. 3.7", scenes=TERRAIN)
    phi_deg: float = spec(0.0, gt=-90, lt=90, doc="terrain, GOPSS eq. 3.7", scenes=TERRAIN)
    kappa_deg: float = spec(0.0, gt=-360, lt=360, doc="terrain, GOPSS eq. 3.7", scenes=TERRAIN)
    rate_deg_s: tuple = spec((0.0, 0.0, 0.0), kind="floats", length=3, scenes=STELLAR,
                             doc="the camera's angular rate about its own x, y, z axes over the exposure: each star "
                                 "smears along its path (docs/star-path.md \"PSF\")")
    prior_sigma_deg: tuple = spec((0.02, 0.02, 0.1), kind="floats", length=3, scenes=STELLAR,
                                  doc="error of the a-priori attitude (ra, dec, swing) the chain starts from: it "
                                      "identifies the stars by tracking from an attitude drawn with this error")
    pointing_sigma_deg: tuple = spec((0.0, 0.0, 0.0), kind="floats", length=3, scenes=STELLAR,
                                     doc="the exposure's true pointing drawn about (ra, dec, swing) with these sigmas "
                                         "(each campaign trial, each run): every frame sees the sky at new sub-pixel "
                                         "phases, as a tracker's sequence of exposures does; 0: the attitude itself")
    azimuth_deg: float | None = spec(optional=True, ge=-360, le=360, scenes=TERRAIN,
                                     doc="terrain: GOPSS eq. 3.8's A0 (local x axis azimuth from North to East); "
                                         "absent: the ground-track azimuth for an orbit, else 90 (film x East, y North)")


@dataclass(frozen=True, kw_only=True)
class Platform:
    kind: str = spec("inertial", kind="str", choices=("ground", "orbit", "inertial"))
    latitude_deg: float | None = spec(optional=True, ge=-90, le=90)
    longitude_deg: float | None = spec(optional=True, ge=-180, le=360)
    height_m: float = spec(0.0, ge=-500, le=100_000)
    altitude_km: float | None = spec(optional=True, gt=0, le=1e6,
                                      doc="semi-major axis minus the equatorial radius (circular unless e is given)")
    a_km: float | None = spec(optional=True, gt=6378.137, le=1e7, doc="semi-major axis")
    e: float = spec(0.0, ge=0, lt=1)
    i_deg: float = spec(0.0, ge=0, le=180)
    raan_deg: float = spec(0.0, ge=-360, le=360)
    argp_deg: float = spec(0.0, ge=-360, le=360)
    true_anomaly_deg: float = spec(0.0, ge=-360, le=360)
    velocity_km_s: tuple | None = spec(optional=True, kind="floats", length=3,
                                       doc="platform velocity relative to the geocentre, GCRS axes")


@dataclass(frozen=True, kw_only=True)
class Sky:
    catalog: str = spec("hipparcos2", kind="str", choices=("hipparcos2",))
    magnitude_limit: float = spec(7.0, ge=-1.5, le=14, doc="Hipparcos Hp (below -1.5 not even Sirius is in the sky)")
    catalog_errors: bool = spec(True, kind="bool",
                                doc="the true sky differs from the catalogue by its stated errors (drawn per seed)")


@dataclass(frozen=True, kw_only=True)
class Optics:
    aperture_mm: float = spec(50.0, gt=0, le=1e4)
    exposure_s: float = spec(0.1, gt=0, le=1e5)
    psf: str = spec("gaussian", kind="str", choices=("gaussian", "airy"), scenes=STELLAR,
                    doc="gaussian: psf_sigma_um; airy: the diffraction pattern of the (annular) pupil, GalSim's "
                        "Airy / OpticalPSF (docs/star-path.md \"PSF\")")
    psf_sigma_um: float = spec(10.0, gt=0, le=1e4, scenes=STELLAR)
    obscuration: float = spec(0.0, ge=0, le=0.9, scenes=STELLAR,
                              doc="airy: central obstruction, fraction of the aperture diameter")
    defocus_waves: float = spec(0.0, ge=-20, le=20, scenes=STELLAR,
                                doc="airy: defocus, Noll Zernike Z4 coefficient (rms waves), on the axis")
    field_defocus_waves: float = spec(0.0, ge=-20, le=20, scenes=STELLAR,
                                      doc="airy: defocus added at the format's corner, growing as the field radius "
                                          "squared (field curvature); the PSF varies over the field")
    jitter_um: float = spec(0.0, ge=0, le=1e4, scenes=STELLAR,
                            doc="Gaussian line-of-sight jitter over the exposure, rms per axis in the focal plane")
    wavelength_nm: float = spec(550.0, ge=200, le=3000)
    transmission: float = spec(1.0, gt=0, le=1)
    zero_point_photons_per_m2_s: float = spec(8.4e9, gt=0, doc="mag-0 photon flux, see photometry.py")
    vignetting: str = spec("none", kind="str", choices=("none", "cos4"), doc="cos^4 illumination falloff")


@dataclass(frozen=True, kw_only=True)
class Detector:
    quantum_efficiency: float = spec(0.6, gt=0, le=1)
    gain_e_per_adu: float = spec(1.0, gt=0, le=1e6)
    read_noise_e: float = spec(5.0, ge=0, le=1e6)
    full_well_e: float = spec(100_000.0, gt=0, le=1e12)
    bits: int = spec(16, kind="int", ge=8, le=32, doc="the ADC's resolution; below 8 bits a star is a few levels")
    sky_e_per_px: float = spec(0.0, ge=0, le=1e12)
    bias_adu: float = spec(100.0, ge=0, le=1e9)
    hot_pixel_fraction: float = spec(0.0, ge=0, le=0.1, doc="fraction of pixels with a dark-current excess")
    hot_pixel_e: float = spec(2000.0, ge=0, le=1e9, doc="mean excess of a hot pixel, e-")
    cosmic_rays: int = spec(0, kind="int", ge=0, le=1_000_000, doc="cosmic-ray tracks per exposure")
    cosmic_ray_e: float = spec(3000.0, ge=0, le=1e9, doc="charge deposited per pixel of a track, e-")
    pixel_fill_factor: float = spec(1.0, ge=0.2, le=1.0, scenes=STELLAR,
                                    doc="intra-pixel response: the central square of this side (fraction of the pitch) "
                                        "is sensitive, the rest dead; a uniform field reads the same")


@dataclass(frozen=True, kw_only=True)
class Calibration:
    """The stellar camera team's calibrated parameters: the 1-sigma errors of the values it works with
    (adjust/interior_calibration.py): the interior orientation and, for a ground site, the weather the
    refraction correction uses. Zero: a perfect calibration (the scene's own values)."""

    sigma_focal_um: float = spec(0.0, ge=0, le=1e4, doc="calibrated principal distance")
    sigma_principal_point_um: float = spec(0.0, ge=0, le=1e4, doc="calibrated principal point, per axis")
    sigma_k1: float = spec(0.0, ge=0, le=1.0, doc="calibrated radial distortion k1")
    sigma_k2: float = spec(0.0, ge=0, le=1.0, doc="calibrated radial distortion k2")
    sigma_pressure_hpa: float = spec(0.0, ge=0, le=200, doc="the site's barometer, for the refraction correction "
                                                             "(effects.refraction, a ground site)")
    sigma_temperature_c: float = spec(0.0, ge=0, le=50, doc="the site's thermometer, for the refraction correction")
    values: str = spec("drawn", kind="str", choices=("drawn", "given"),
                       doc="drawn: the team's values are the scene's (the truth) plus one draw of these sigmas per "
                           "trial (a simulation); given: the scene's values are the team's own (a real frame), "
                           "the sigmas only their uncertainty")


@dataclass(frozen=True, kw_only=True)
class Atmosphere:
    model: str = spec("none", kind="str", choices=("none", "standard"))
    pressure_hpa: float = spec(1013.25, ge=0, le=1200)
    temperature_c: float = spec(15.0, ge=-100, le=60)
    relative_humidity: float = spec(0.5, ge=0, le=1)


@dataclass(frozen=True, kw_only=True)
class Film:
    """Film, reseau and scanner of a terrain (frame) camera (docs/conventions.md "Physics"; GOPSS 3.2.1)."""

    reseau: bool = spec(True, kind="bool", doc="a reseau register glass in the focal plane (terrain scenes)")
    reseau_pitch_mm: float = spec(10.0, gt=0, le=1000)
    reseau_arm_mm: float = spec(0.5, gt=0, le=100, doc="length of each arm from the cross centre")
    reseau_line_um: float = spec(20.0, gt=0, le=1000)
    reseau_opacity: float = spec(0.9, gt=0, le=1, doc="fraction of the light a cross line stops")
    reseau_error_um: float = spec(2.5, ge=0, le=1000, doc="manufacturing error of each cross, rms per axis")
    reseau_calibration_um: float = spec(0.0, ge=0, le=1000,
                                        doc="error of the calibrated cross coordinates, rms per axis")
    shrinkage_ppm: float = spec(500.0, ge=-1e5, le=1e5, doc="permanent processing shrinkage (0.05 %)")
    copy_shrinkage_ppm: float = spec(200.0, ge=-1e5, le=1e5, doc="shrinkage of the copy (0.02 %)")
    shrinkage_anisotropy_ppm: float = spec(0.0, ge=-1e5, le=1e5, doc="extra shrinkage along film x")
    thermal_delta_f: float = spec(0.0, ge=-200, le=200, doc="temperature at scanning minus at exposure, degF")
    thermal_ppm_per_f: float = spec(15.0, ge=0, le=1000, doc="thermal expansion coefficient")
    humidity_delta_pct: float = spec(0.0, ge=-100, le=100, doc="relative humidity at scanning minus at exposure, %")
    humidity_ppm_per_pct: float = spec(35.0, ge=0, le=1000, doc="hygroscopic expansion coefficient")
    random_distortion_um: float = spec(1.5, ge=0, le=1e4, doc="irregular film distortion, rms per axis")
    random_correlation_mm: float = spec(20.0, gt=0, le=1e4)
    unflatness_um: float = spec(0.0, ge=0, le=1e4, doc="rms departure dz of the film from the focal plane")
    unflatness_correlation_mm: float = spec(50.0, gt=0, le=1e4)
    image_motion_um: tuple = spec((0.0, 0.0), kind="floats", length=2,
                                  doc="residual image motion over the exposure (FMC error), film (x, y)")
    scanner_error_um: float = spec(0.5, ge=0, le=1e4, doc="comparator geometric error, rms per axis")
    scanner_correlation_mm: float = spec(100.0, gt=0, le=1e5)
    scanner_rotation_deg: float = spec(0.0, ge=-10, le=10, doc="film rotation on the scanner stage")
    medium: str = spec("film", kind="str", choices=("film", "digital"),
                       doc="film: grain noise on the scanned transmission; digital: the detector table's noise")
    rms_granularity: float = spec(9.0, ge=0, le=1000,
                                  doc="diffuse RMS granularity x 1000 at a 48 um aperture (Kodak's convention)")
    white_e: float = spec(20000.0, gt=0, le=1e9, doc="digital: electrons for albedo 1 under a zenith sun")


@dataclass(frozen=True, kw_only=True)
class Terrain:
    """The ground of a terrain scene: DEM, albedo, sun and landmarks (docs/targets.md, Terrain frames)."""

    dem: str = spec("fractal", kind="str", doc='"fractal" or a .npy / GeoTIFF (EPSG:4326) file of heights in m')
    dem_extent_deg: tuple | None = spec(optional=True, kind="floats", length=4,
                                        doc="[lat_min, lat_max, lon_min, lon_max] of a .npy DEM (row 0 = north)")
    dem_spacing_m: float = spec(250.0, gt=0, le=1e5, doc="fractal DEM grid spacing")
    relief_rms_m: float = spec(300.0, ge=0, le=5000, doc="fractal DEM rms height")
    mean_height_m: float = spec(500.0, ge=-500, le=9000)
    albedo: str = spec("fractal", kind="str", doc='"fractal", or a .npy / image file covering the DEM extent')
    albedo_spacing_m: float = spec(60.0, gt=0, le=1e5, doc="fractal albedo texel size")
    sun_elevation_deg: float | None = spec(optional=True, gt=0, le=90, doc="absent: from the epoch and place (ERFA)")
    sun_azimuth_deg: float | None = spec(optional=True, ge=-360, le=360)
    landmarks: int = spec(20, kind="int", ge=0, le=100_000, doc="ground control targets")
    landmark_size_m: float = spec(150.0, gt=0, le=1e4, doc="diameter of the white disk")
    landmark_albedo: float = spec(0.95, ge=0, le=1)
    surround_albedo: float = spec(0.02, ge=0, le=1, doc="black disk of 3x the diameter under each target")
    flat: bool = spec(False, kind="bool", doc="uniform albedo 0.5 and a smooth ellipsoid (calibration frames)")


@dataclass(frozen=True, kw_only=True)
class Adjustment:
    """A terrain-camera adjustment to simulate and solve (`stellarframe triangulate`, GOPSS 3.3-3.4)."""

    case: str = spec("three-photo", kind="str", choices=("resection", "three-photo", "strip"),
                     doc="GOPSS 3.4: space resection, the three-photo model, a strip")
    frames: int | None = spec(optional=True, kind="int", ge=1, le=50, doc="default: 1 / 3 / 9 by case")
    overlap: float = spec(0.6, gt=0.5, lt=0.95, doc="forward overlap of adjacent frames")
    landmarks: int = spec(5, kind="int", ge=1, le=10_000, doc="unknown ground points per model")
    control: str = spec("none", kind="str", choices=("none", "ends", "first", "all"),
                        doc="control points: none, in the end models (bridge), the first (extension), all")
    control_points: int = spec(6, kind="int", ge=0, le=10_000, doc="control points per controlled model")
    relief_m: float = spec(300.0, ge=0, le=5000, doc="rms height of the points about terrain.mean_height_m")
    sigma_image_um: float = spec(4.0, gt=0, le=1000, doc="photo coordinates (GOPSS: 4 um)")
    sigma_control_m: float = spec(1.0, gt=0, le=1e5)
    sigma_focal_um: float = spec(5.0, gt=0, le=1e5, doc="calibrated focal length")
    sigma_principal_point_um: float = spec(5.0, gt=0, le=1e5, doc="calibrated principal point, per axis")
    stellar_cameras: int = spec(2, kind="int", ge=1, le=4)
    sigma_stellar_arcsec: float = spec(2.0, gt=0, le=3600, doc="each stellar camera's attitude, per axis")
    sigma_relative_arcsec: float = spec(2.0, gt=0, le=3600, doc="calibrated relative orientation, per axis")
    orbit: bool = spec(True, kind="bool", doc="stations on one Keplerian arc (else free positions)")
    sigma_orbit_position_m: float = spec(20.0, gt=0, le=1e6, doc="ephemeris position, per axis")
    sigma_orbit_velocity_m_s: float = spec(0.02, gt=0, le=1e4, doc="ephemeris velocity, per axis")
    altimeter: bool = spec(False, kind="bool", doc="a radar altimeter's nadir distance per frame (GOPSS 3.3.4)")
    sigma_altimeter_m: float = spec(5.0, gt=0, le=1e5)
    trials: int = spec(0, kind="int", ge=0, le=1_000_000, doc="Monte Carlo trials of image and constraint noise")


@dataclass(frozen=True, kw_only=True)
class Mission:
    """The GOPSS system flown (`stellarframe mission`, docs/mission.md): the terrain camera of this scene
    at each exposure of [adjustment]'s case, and two stellar cameras fixed to it through a calibrated
    relative orientation (GOPSS 3.3.2)."""

    stellar_scene: str = spec("gopss-stellar.toml", kind="str",
                              doc="the stellar cameras' optics, detector, sky and measurement (a stellar scene file, "
                                  "relative to this file); its attitude, epoch and platform are replaced by the mission's")
    stellar_azimuth_deg: tuple = spec((90.0, 270.0), kind="floats", length=2,
                                      doc="each stellar camera's boresight azimuth in the terrain camera's frame, from its "
                                          "+x (along track) towards +y")
    stellar_elevation_deg: float = spec(30.0, ge=0.0, le=90.0,
                                        doc="boresight elevation above the terrain camera's focal plane, away from the "
                                            "ground (the Earth's limb is 17 deg below the horizontal at 296 km)")
    sigma_systematic_um: float | None = spec(optional=True, ge=0.0, le=1000.0,
                                             doc="the photo coordinates' residual systematic errors after correction, "
                                                 "per axis, besides what the reseau correction propagates per point; "
                                                 "default: the camera design's own budget (pipeline/budget.py "
                                                 "residual_systematics_um: film interpolation, mechanisms, calibration, "
                                                 "refraction, aberration); GOPSS Table 3-3's hardware: 2.3")
    window_spp: int = spec(1024, kind="int", ge=1, le=1_000_000,
                           doc="Mitsuba samples per pixel of the targets' windows (stratified: the targets' edges need "
                               "them, 16 leave 0.6 um of sampling noise in a centroid, 1024 about 0.1)")
    interior: str = spec("pre-flight", kind="str", choices=("pre-flight", "in-flight"),
                         doc="the terrain camera's principal distance, principal point and distortion: the pre-flight "
                             "calibration, or recovered in flight from a star field the camera photographs when the "
                             "vehicle turns it to the zenith (GOPSS 3.2.3)")
    star_psf_sigma_um: float = spec(25.0, gt=0.0, le=1000.0,
                                    doc="the terrain camera's star image (Gaussian sigma) on the in-flight calibration frame")
    star_magnitude_limit: float = spec(6.5, gt=-2.0, le=12.0,
                                       doc="the faintest catalogue stars rendered on the in-flight calibration frame")
    reseau_window_spp: int = spec(16, kind="int", ge=1, le=1_000_000,
                                  doc="the same for the crosses' windows (the reseau's shadow is integrated over each "
                                      "pixel analytically: more samples change a cross's fit by < 0.01 um)")


@dataclass(frozen=True, kw_only=True)
class Effects:
    aberration: bool = spec(True, kind="bool")
    refraction: bool = spec(False, kind="bool")
    distortion: bool = spec(True, kind="bool")
    film_deformation: bool = spec(False, kind="bool")
    light_deflection: bool = spec(True, kind="bool", doc="gravitational deflection by the Sun")
    parallax: bool = spec(True, kind="bool", doc="annual stellar parallax")


@dataclass(frozen=True, kw_only=True)
class RenderSettings:
    renderer: str = spec("analytic", kind="str", choices=("analytic", "mitsuba"))
    variant: str = spec("auto", kind="str")
    spp: int = spec(4, kind="int", ge=1, le=1_000_000, doc="Mitsuba samples per pixel")
    sampler: str = spec("independent", kind="str", choices=("independent", "ldsampler", "stratified"),
                        doc="Mitsuba sampler (it only places photons on the tiny emitter disks; the PSF uses a lattice)")
    threads: int = spec(0, kind="int", ge=0, le=4096, doc="0: all cores")
    stamp_radius_sigma: float = spec(6.0, ge=3, le=50, doc="PSF splat half-width in sigmas", scenes=STELLAR)
    tile_px: int = spec(1024, kind="int", ge=16, le=65536, doc="terrain: tile (and Zarr chunk) side",
                        scenes=TERRAIN)
    window_px: tuple | None = spec(optional=True, kind="floats", length=4, scenes=TERRAIN,
                                   doc="terrain: render only [u0, v0, width, height] of the scanned frame")


@dataclass(frozen=True, kw_only=True)
class MeasureSettings:
    centroid: str = spec("auto", kind="str",
                         choices=("auto", "gaussian-fit", "epsf-fit", "windowed", "moments", "isophotal", "xwin"),
                         scenes=STELLAR,
                         doc="auto: gaussian-fit for a Gaussian design (optics.psf), epsf-fit (the frame's own effective "
                             "PSF) for a diffraction design; the team knows its lens's kind, not its parameters; isophotal, "
                             "xwin: SExtractor's X_IMAGE, XWIN_IMAGE with its own extraction")
    psf_calibration_frames: int = spec(32, kind="int", ge=0, le=1000, scenes=STELLAR,
                                       doc="epsf-fit: the team's PSF calibration, an effective PSF built from this many "
                                           "exposures of the camera at nearby pointings (0: from the frame's own stars); "
                                           "32 keep the ePSF's own noise within 1.10x of the bound at SNR 300 (8: "
                                           "1.14-1.33x, docs/star-path.md)")
    detect_threshold_sigma: float = spec(5.0, gt=0, le=1e4, scenes=STELLAR)
    match_radius_px: float = spec(3.0, gt=0, le=1e4, doc="identification radius around predictions", scenes=STELLAR)
    oracle: bool = spec(False, kind="bool", scenes=STELLAR,
                        doc="study mode: identify against the rendered true positions and start from the true "
                            "attitude (every output then says oracle); default: only what an instrument team knows")
    reseau_correction: str = spec("local", kind="str", choices=("local", "polynomial"), scenes=TERRAIN)


#: table name -> dataclass, in file order.
TABLES = MappingProxyType({
    "scene": SceneInfo, "camera": Camera, "attitude": Attitude, "platform": Platform, "sky": Sky,
    "optics": Optics, "detector": Detector, "atmosphere": Atmosphere, "film": Film, "terrain": Terrain,
    "adjustment": Adjustment, "effects": Effects, "render": RenderSettings, "measure": MeasureSettings,
    "calibration": Calibration, "mission": Mission,
})
#: Tables that belong to one scene kind only (the others belong to both; their keys may still be of one kind).
TABLE_SCENES = MappingProxyType({"sky": STELLAR, "film": TERRAIN, "terrain": TERRAIN, "adjustment": TERRAIN,
                                 "calibration": STELLAR, "mission": TERRAIN})
#: (table, key) -> dataclass of nested sub-tables.
SUBTABLES = MappingProxyType({("camera", "distortion"): Distortion})
REQUIRED_TABLES = ("scene", "camera", "attitude")


@dataclass(frozen=True, kw_only=True)
class Scene:
    """A whole validated scene. ``source`` is the file it came from (for messages)."""

    scene: SceneInfo
    camera: Camera
    attitude: Attitude
    platform: Platform = field(default_factory=Platform)
    sky: Sky = field(default_factory=Sky)
    optics: Optics = field(default_factory=Optics)
    detector: Detector = field(default_factory=Detector)
    atmosphere: Atmosphere = field(default_factory=Atmosphere)
    film: Film = field(default_factory=Film)
    terrain: Terrain = field(default_factory=Terrain)
    adjustment: Adjustment = field(default_factory=Adjustment)
    effects: Effects = field(default_factory=Effects)
    render: RenderSettings = field(default_factory=RenderSettings)
    measure: MeasureSettings = field(default_factory=MeasureSettings)
    calibration: Calibration = field(default_factory=Calibration)
    mission: Mission = field(default_factory=Mission)
    source: str = "<memory>"
