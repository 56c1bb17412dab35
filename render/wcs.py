"""A FITS WCS (TAN-SIP) fitted to the forward model, so DS9 and astropy read our star fields.

The WCS maps the *catalogue* place at the epoch (ICRS, what a user overlays) to the pixel where the
truth model images it: aberration, deflection, refraction and distortion are all absorbed in the
SIP polynomials. The fit is linear least squares (no iterations of a nonlinear optimiser):
with CRPIX fixed, the gnomonic coordinates (xi, eta) of the sky about CRVAL are polynomials in
(u - CRPIX) without a constant term; their linear part is the CD matrix and the rest, mapped
through CD^-1, the SIP A and B (Shupe et al. 2005). The inverse AP, BP are fitted the same way.
CRVAL is the apparent direction at the principal point; CRPIX is then moved (twice) until the
constant term vanishes. The order grows until the grid and every truth star map within
``WCS_TOLERANCE_PX`` through astropy.
"""

from __future__ import annotations

import numpy as np

from stellarframe.scenes.catalog import StarSet
from stellarframe.scenes.forward import ForwardModel
from stellarframe.scenes.rotations import radec_to_unit, unit_to_radec

__all__ = ["fit_tan_sip", "WCS_TOLERANCE_PX"]

#: Required accuracy of the fitted WCS (docs/targets.md, Mitsuba star fields: "each truth star within 0.05 px"); we aim at a
#: fifth of it so that a reader's round-off or interpolation cannot reach the limit.
WCS_TOLERANCE_PX = 0.01


def _grid_stars(fm: ForwardModel, n: int = 31):
    cam = fm.intrinsics
    uu, vv = np.meshgrid(np.linspace(-0.5, cam.width_px - 0.5, n), np.linspace(-0.5, cam.height_px - 0.5, n))
    # start from the pinhole directions of the grid; the forward model then says where each lands
    d = fm.pixel_to_direction(uu.ravel(), vv.ravel())
    ra, dec = unit_to_radec(d)
    z = np.zeros(ra.size)
    s = StarSet(hip=np.zeros(ra.size, np.int64), ra_rad=ra, dec_rad=dec, sigma_ra_cosdec_mas=z,
                sigma_dec_mas=z, parallax_mas=z, mag=z, b_v_mag=z)
    u, v, front = fm.project(fm.apparent(s))
    keep = front & cam.inside(u, v, -2.0)
    return np.degrees(ra[keep]), np.degrees(dec[keep]), u[keep], v[keep]


def _gnomonic_deg(ra_deg, dec_deg, crval):
    """Standard coordinates (xi east, eta north) in degrees about ``crval`` = (ra, dec) deg."""
    a0, d0 = np.radians(crval)
    c = radec_to_unit(a0, d0)
    e = np.array([-np.sin(a0), np.cos(a0), 0.0])
    nrt = np.cross(c, e)
    p = radec_to_unit(np.radians(ra_deg), np.radians(dec_deg))
    w = p @ c
    return np.degrees(p @ e / w), np.degrees(p @ nrt / w)


def _terms(x, y, order, first):
    return np.stack([x**i * y**j for i in range(order + 1) for j in range(order + 1 - i) if i + j >= first], 1), \
        [(i, j) for i in range(order + 1) for j in range(order + 1 - i) if i + j >= first]


def _fit(u, v, xi, eta, crpix, order):
    x, y = u - crpix[0], v - crpix[1]
    T, pq = _terms(x, y, order, 0)
    scale = np.max(np.abs(np.concatenate([x, y]))) or 1.0
    Ts, _ = _terms(x / scale, y / scale, order, 0)
    cx = np.linalg.lstsq(Ts, xi, rcond=None)[0]
    cy = np.linalg.lstsq(Ts, eta, rcond=None)[0]
    sc = np.array([scale ** -(i + j) for i, j in pq])
    return dict(zip(pq, cx * sc)), dict(zip(pq, cy * sc))


def fit_tan_sip(fm: ForwardModel, star_ra_deg=None, star_dec_deg=None, star_u=None, star_v=None):
    """Fit a TAN-SIP WCS; returns (astropy WCS, max error px, SIP order)."""
    from astropy.wcs import WCS

    ra, dec, gu, gv = _grid_stars(fm)
    if star_ra_deg is not None and len(star_ra_deg):
        ra_s, dec_s = np.asarray(star_ra_deg, float), np.asarray(star_dec_deg, float)
        us, vs = np.asarray(star_u, float), np.asarray(star_v, float)
    else:
        ra_s = dec_s = us = vs = np.zeros(0)
    cam = fm.intrinsics
    centre = fm.pixel_to_direction(np.array([cam.cx]), np.array([cam.cy]))[0]
    crval = np.degrees(unit_to_radec(centre))
    best = None
    for order in range(1, 8):
        xi, eta = _gnomonic_deg(ra, dec, crval)
        crpix = np.array([cam.cx, cam.cy])
        for _ in range(3):  # move CRPIX until the constant term vanishes
            px, py = _fit(gu, gv, xi, eta, crpix, order)
            CD = np.array([[px.get((1, 0), 0), px.get((0, 1), 0)], [py.get((1, 0), 0), py.get((0, 1), 0)]])
            crpix = crpix - np.linalg.solve(CD, [px[(0, 0)], py[(0, 0)]])
        px, py = _fit(gu, gv, xi, eta, crpix, order)
        CD = np.array([[px[(1, 0)], px[(0, 1)]], [py[(1, 0)], py[(0, 1)]]])
        CDi = np.linalg.inv(CD)
        w = WCS(naxis=2)
        w.wcs.ctype = ["RA---TAN-SIP", "DEC--TAN-SIP"] if order >= 2 else ["RA---TAN", "DEC--TAN"]
        w.wcs.crval = crval
        w.wcs.crpix = crpix + 1.0  # FITS pixels are 1-based
        w.wcs.cd = CD
        w.wcs.radesys = "ICRS"
        if order >= 2:
            from astropy.wcs import Sip

            A = np.zeros((order + 1, order + 1)); B = np.zeros((order + 1, order + 1))
            for (i, j) in px:
                if i + j >= 2:
                    a, b = CDi @ np.array([px[(i, j)], py[(i, j)]])
                    A[i, j], B[i, j] = a, b
            # inverse: from intermediate pixels U = CD^-1 (xi, eta) back to u - crpix
            U, V = CDi @ np.stack([xi, eta])
            T, pq = _terms(U, V, order, 0)
            scale = np.max(np.abs(np.concatenate([U, V]))) or 1.0
            Ts, _ = _terms(U / scale, V / scale, order, 0)
            sc = np.array([scale ** -(i + j) for i, j in pq])
            ap = np.linalg.lstsq(Ts, (gu - crpix[0]) - U, rcond=None)[0] * sc
            bp = np.linalg.lstsq(Ts, (gv - crpix[1]) - V, rcond=None)[0] * sc
            AP = np.zeros((order + 1, order + 1)); BP = np.zeros((order + 1, order + 1))
            for k, (i, j) in enumerate(pq):
                AP[i, j], BP[i, j] = ap[k], bp[k]
            w.sip = Sip(A, B, AP, BP, w.wcs.crpix)
        w.wcs.set()
        uu = np.concatenate([gu, us]); vv = np.concatenate([gv, vs])
        pu, pv = w.all_world2pix(np.concatenate([ra, ra_s]), np.concatenate([dec, dec_s]), 0)
        err = float(np.max(np.hypot(pu - uu, pv - vv)))
        if best is None or err < best[1]:
            best = (w, err, order)
        if err <= WCS_TOLERANCE_PX:
            break
    return best
