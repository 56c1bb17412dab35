"""The stellar camera's PSF as the renderers draw it: a table of cell masses (docs/star-path.md "PSF").

A PSF here is a piecewise-constant density on a square grid of cells ``1 / PSF_OVERSAMPLE`` px wide,
centred on the star (the grid's middle is a cell corner). Both renderers draw from the same table, so
it *is* the truth: the analytic renderer integrates it exactly over each pixel's sensitive area
(:func:`stellarframe.render.psf.splat_table`), Mitsuba's sensor samples a cell with
``mi.DiscreteDistribution2D`` and a uniform place inside it, and the film's box filter integrates over
the pixel. The Cramer-Rao bound of the true PSF (:mod:`stellarframe.measure.crlb`) reads the same
table.

The optical profile is GalSim's (the well-kept optics library; Rowe et al. 2015): ``galsim.Airy``
for a focused (annular) pupil, ``galsim.OpticalPSF`` (Fourier optics of the pupil with a Noll Z4
defocus) otherwise, convolved with ``galsim.Gaussian`` for line-of-sight jitter and drawn with
``method="auto"``, which integrates the profile over each cell. The pattern is cut at the radius
where a focused Airy pattern holds 99.5 % of its energy (x = pi D r / (lambda f) = 60) plus the
geometric defocus blur and 5 jitter sigmas, and renormalised: the same convention the renderers
used for the Airy pattern before.

Variation over the field: field curvature adds ``optics.field_defocus_waves`` of defocus at the
format's corner, growing as the squared field radius. The format is cut into :data:`FIELD_ZONES`
rings of equal r^2 width, each with the PSF of its middle r^2; a star takes its ring's table (both
renderers and the bound).

Intra-pixel response (``detector.pixel_fill_factor`` f): only the central f x f square of a pixel
is sensitive, with response 1 / f^2 there, so a uniform field reads the same and a star's signal
depends on where it falls in the pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import SceneError
from .model import Scene

__all__ = ["PSF_OVERSAMPLE", "FIELD_ZONES", "AIRY_X_MAX", "PsfTable", "PsfModel", "psf_model",
           "gaussian_sigma_px", "lambda_over_d_px", "gaussian_table",
           "pixel_cell_fractions", "table_stamps"]

#: cells per pixel along each axis: 1/8 px cells keep the table's own steps far below the centroid
#: errors that matter (~0.01 px)
PSF_OVERSAMPLE = 8
#: rings of equal r^2 width over which a field-curvature PSF is held constant
FIELD_ZONES = 4
#: the focused Airy pattern is cut at x = pi D r / (lambda f) = 60, where it holds 99.5 % of its energy
AIRY_X_MAX = 60.0
#: jitter is cut at this many sigmas (Gaussian wings beyond hold < 1e-6 of the energy)
JITTER_CUT_SIGMA = 5.0
#: the Gaussian PSF's table is cut at this many sigmas (the exact Gaussian path cuts at render.stamp_radius_sigma)
GAUSSIAN_CUT_SIGMA = 6.0


@dataclass(frozen=True)
class PsfTable:
    """One PSF: cell masses summing to 1.

    Attributes
    ----------
    mass : ndarray (n, n)
        Rows along v, columns along u; cell (i, j) spans u - u_star in [-half + j c, -half + (j + 1) c)
        (and the same for v with i), c = ``cell_px``; n is even, so the star sits on a cell corner.
    cell_px : float
    """

    mass: np.ndarray
    cell_px: float

    @property
    def half_px(self) -> float:
        return 0.5 * self.mass.shape[0] * self.cell_px

    def cell_edges_px(self) -> np.ndarray:
        """(n + 1,) cell edges along either axis, px from the star."""
        n = self.mass.shape[0]
        return -self.half_px + self.cell_px * np.arange(n + 1)

    def second_moment_px2(self) -> float:
        """The PSF's variance along u (px^2), with the cells' own width."""
        c = 0.5 * (self.cell_edges_px()[:-1] + self.cell_edges_px()[1:])
        return float((self.mass.sum(axis=0) * c * c).sum() + self.cell_px**2 / 12.0)


@dataclass(frozen=True)
class PsfModel:
    """The camera's PSF over the field.

    Attributes
    ----------
    tables : tuple of PsfTable
        One per field ring (one when the PSF does not vary).
    ring_r2_px2 : float
        Width of each ring in squared radius from the principal point (px^2).
    fill_factor : float
        Side of the pixel's sensitive square, fraction of the pitch.
    label : str
    """

    tables: tuple
    ring_r2_px2: float
    fill_factor: float
    label: str

    @property
    def radius_px(self) -> float:
        return max(t.half_px for t in self.tables)

    def zone(self, u_px, v_px, cx: float, cy: float) -> np.ndarray:
        """The ring index of image positions (N,) (OpenCV pixels)."""
        r2 = (np.asarray(u_px, float) - cx) ** 2 + (np.asarray(v_px, float) - cy) ** 2
        if len(self.tables) == 1:
            return np.zeros(r2.shape, np.int64)
        return np.clip((r2 / self.ring_r2_px2).astype(np.int64), 0, len(self.tables) - 1)


def pixel_cell_fractions(centre_px, first_px, size: int, edges_px, fill: float) -> np.ndarray:
    """Fraction of each PSF cell that falls on each pixel's sensitive interval, along one axis.

    Parameters
    ----------
    centre_px : ndarray (N,)
        Star positions along the axis, OpenCV pixels.
    first_px : ndarray[int] (N,)
        Index of each stamp's first pixel.
    size : int
        Stamp width, px.
    edges_px : ndarray (n + 1,)
        The table's cell edges relative to the star (:meth:`~stellarframe.scenes.psf_profile.PsfTable.cell_edges_px`).
    fill : float
        The sensitive interval of pixel i is [i - fill/2, i + fill/2].

    Returns
    -------
    ndarray (N, size, n)
        Exact for the piecewise-constant table: a cell's mass is spread uniformly over it.
    """
    lo = (np.asarray(first_px)[:, None] + np.arange(size)[None, :])[:, :, None] - 0.5 * fill
    a = np.asarray(centre_px, float)[:, None, None] + edges_px[None, None, :-1]
    b = np.asarray(centre_px, float)[:, None, None] + edges_px[None, None, 1:]
    return np.clip(np.minimum(lo + fill, b) - np.maximum(lo, a), 0.0, None) / (edges_px[1] - edges_px[0])


def table_stamps(table, u_px, v_px, fill: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel values of unit-flux stars drawn from a PSF table: (stamps (N, S, S), first column, first row).

    A pixel's value is the table's mass on its sensitive square times 1 / fill^2 (the response there),
    ``Wy M Wx^T / fill^2`` with the per-axis cell fractions W (:func:`pixel_cell_fractions`)."""
    u = np.asarray(u_px, float)
    v = np.asarray(v_px, float)
    edges = table.cell_edges_px()
    r = int(np.ceil(table.half_px + 0.5 * fill)) + 1
    size = 2 * r + 1
    u0 = np.rint(u).astype(np.int64) - r
    v0 = np.rint(v).astype(np.int64) - r
    wx = pixel_cell_fractions(u, u0, size, edges, fill)
    wy = pixel_cell_fractions(v, v0, size, edges, fill)
    stamps = np.einsum("nsi,ij,ntj->nst", wy, table.mass, wx, optimize=True) / (fill * fill)
    return stamps, u0, v0


def lambda_over_d_px(scene: Scene) -> float:
    """lambda f / (D pitch): the diffraction scale in pixels."""
    o, cam = scene.optics, scene.camera
    return o.wavelength_nm * 1e-6 * cam.focal_length_mm / (o.aperture_mm * cam.pixel_pitch_um * 1e-3)


def gaussian_sigma_px(scene: Scene) -> float:
    """A Gaussian PSF's sigma with the jitter added in quadrature (px)."""
    o = scene.optics
    return math.hypot(o.psf_sigma_um, o.jitter_um) / scene.camera.pixel_pitch_um


def _draw(profile, half_px: float):
    n = 2 * int(math.ceil(half_px * PSF_OVERSAMPLE))
    cell = 1.0 / PSF_OVERSAMPLE
    img = profile.drawImage(nx=n, ny=n, scale=cell, method="auto", dtype=np.float64)
    mass = np.maximum(np.asarray(img.array, np.float64), 0.0)  # FFT drawing leaves ~1e-12 negative ringing
    total = mass.sum()
    if not total > 0:
        raise SceneError("the PSF table is empty: check optics.wavelength_nm, aperture_mm and camera.pixel_pitch_um",
                         table="optics", key="psf")
    return PsfTable(mass / total, cell)


def gaussian_table(sigma_px: float) -> PsfTable:
    """A circular Gaussian's table, cut at GAUSSIAN_CUT_SIGMA sigmas."""
    import galsim

    return _draw(galsim.Gaussian(sigma=sigma_px), GAUSSIAN_CUT_SIGMA * sigma_px + 1.0)


def psf_model(scene: Scene) -> PsfModel | None:
    """The scene's PSF as tables, or None where the exact pixel-integrated Gaussian renders it (a
    Gaussian PSF on fully sensitive pixels; jitter then adds to its sigma in quadrature)."""
    o, cam, d = scene.optics, scene.camera, scene.detector
    fill = float(d.pixel_fill_factor)
    if o.psf == "gaussian" and fill == 1.0:
        return None
    import galsim  # here, not above: the exact Gaussian needs no tables (and a campaign worker no 25 MB of GalSim)
    jitter_px = o.jitter_um / cam.pixel_pitch_um
    r_corner2 = ((cam.width_px / 2.0) ** 2 + (cam.height_px / 2.0) ** 2)
    zones = FIELD_ZONES if o.field_defocus_waves != 0 else 1
    ring = r_corner2 / zones
    if o.psf == "gaussian":
        s = gaussian_sigma_px(scene)
        return PsfModel((gaussian_table(s),), ring, fill, f"Gaussian sigma {s:.3f} px, pixel fill {fill:g}")
    lod = lambda_over_d_px(scene)
    defocus = [o.defocus_waves + o.field_defocus_waves * (k + 0.5) / zones for k in range(zones)]
    # the geometric blur of Z4 coefficient a (rms waves) has radius 8 sqrt(3) |a| lambda / D
    half = (AIRY_X_MAX / math.pi + 8.0 * math.sqrt(3.0) * max(abs(a) for a in defocus)) * lod \
        + JITTER_CUT_SIGMA * jitter_px + 1.0
    tables = []
    for a in defocus:
        if a == 0.0:
            prof = galsim.Airy(lam_over_diam=lod, obscuration=o.obscuration)
        else:
            prof = galsim.OpticalPSF(lam_over_diam=lod, defocus=a, obscuration=o.obscuration, oversampling=2.0,
                                     pad_factor=2.0)
        if jitter_px > 0:
            prof = galsim.Convolve(prof, galsim.Gaussian(sigma=jitter_px))
        tables.append(_draw(prof, half))
    label = (f"diffraction (GalSim), lambda/D {lod:.3f} px, obscuration {o.obscuration:g}, defocus "
             + ("/".join(f"{a:g}" for a in defocus)) + f" waves, jitter {jitter_px:.3f} px, pixel fill {fill:g}")
    return PsfModel(tuple(tables), ring, fill, label)
