"""SExtractor's windowed position XWIN_IMAGE, and the Kron flux and half-light radius it is sized by.

XWIN_IMAGE (SExtractor manual, "Windowed positional parameters") iterates

    x <- x + 2 sum(w_i I_i (x_i - x)) / sum(w_i I_i),    w_i = exp(-r_i^2 / (2 s^2)),

from the isophotal barycentre, over the pixels within 4 s of x (their area inside that circle
counted on an 11 x 11 sub-grid near its edge), until a step is below 1e-4 px or after 16 steps.
The window's width is SExtractor's: ``s = 2 r_h / 2.35`` with ``r_h`` the half-light radius
(FLUX_RADIUS at 0.5, floored at 0.5 px), read off the growth curve of circular apertures normalised
to FLUX_AUTO, the flux in the Kron ellipse ``k = 2.5 r_1`` (``r_1`` the first moment of radius within
6 isophotal sigmas; PHOT_AUTOPARAMS 2.5, 0: no minimum radius). The window is that sensitive to
``r_h``: 10 % off moves XWIN by a median 0.03 px on the NTT frame, so every rule is SExtractor's
(pixel centres in the ellipse for the Kron sums, a 5 x 5 sub-grid near growth-curve bin edges,
64 bins to 6 a).

The image is the background-subtracted, *unfiltered* one; positions are OpenCV pixels (0-based,
XWIN_IMAGE - 1). The covariance is SExtractor's ERRX2WIN_IMAGE: ``4 sum(w_i^2 var_i (dx_i^2 + 1/12))
/ (sum w_i I_i)^2``.

Written here, not taken from SEP (which has ``winpos`` and ``flux_radius``): SEP is not one of the
project's packages, its apertures use exact overlaps where SExtractor counts pixel centres (its Kron
flux and half-light radius are not SExtractor's), and this module runs on the pipeline's own
segmentation and background maps (measure/isophotal.py, measure/background.py). The tests compare
it with SEP's ``winpos`` for a given window and with SExtractor's catalogue of the NTT frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .isophotal import PIXEL_VARIANCE_PX2, IsophotalObjects

__all__ = ["WindowedPositions", "kron_flux", "half_light_radius", "windowed_positions", "xwin_positions"]

#: SExtractor's constants (winpos.h, growth.h, photom.h; MARGIN_SCALE = 2)
WINPOS_NSIG = 4.0
WINPOS_OVERSAMP = 11
WINPOS_STEPMIN_PX = 1e-4
WINPOS_NITERMAX = 16
WINPOS_FAC = 2.0
KRON_NSIG = 6.0
KRON_FACTOR = 2.5
GROWTH_NSIG = 6.0
GROWTH_NSTEP = 64
GROWTH_OVERSAMP = 5
GROWTH_MINHLRAD_PX = 0.5
#: sigma of a Gaussian from its half-light radius: FWHM / 2.35 with FWHM = 2 r_h (SExtractor's rule)
HL_TO_SIGMA = 2.0 / 2.35
#: a pixel this close to a circle (px) is split into sub-pixels (> sqrt(2) / 2)
EDGE_MARGIN_PX = 0.75


@dataclass(frozen=True)
class WindowedPositions:
    """XWIN_IMAGE, YWIN_IMAGE - 1 and their covariance (arrays of length N).

    ``u_px, v_px`` (px, OpenCV), ``cov_px2`` (N, 2, 2), ``flux_win`` (ADU, the windowed sum),
    ``flux_auto``, ``fluxerr_auto`` (ADU), ``kron_factor`` (KRON_RADIUS, in units of a and b), ``hl_radius_px``
    (the window's half-light radius), ``niter`` (WINPOS_NITER), ``ok`` False where the window held no
    flux or its moments are not positive (SExtractor's FLAGS_WIN)."""

    u_px: np.ndarray
    v_px: np.ndarray
    cov_px2: np.ndarray
    flux_win: np.ndarray
    flux_auto: np.ndarray
    fluxerr_auto: np.ndarray
    kron_factor: np.ndarray
    hl_radius_px: np.ndarray
    niter: np.ndarray
    ok: np.ndarray


def _rint(x: float) -> int:
    return int(np.floor(x + 0.5))


def _box(mx: float, my: float, rx: float, ry: float, shape) -> tuple[int, int, int, int]:
    """SExtractor's aperture box: pixels RINT(m - r) .. RINT(m + r), clipped to the image."""
    H, W = shape
    return (max(_rint(mx - rx), 0), min(_rint(mx + rx) + 1, W), max(_rint(my - ry), 0), min(_rint(my + ry) + 1, H))


def _ellipse_sums(sub, mx, my, cxx, cyy, cxy, k):
    """Pixels whose centre is inside ``cxx dx^2 + cyy dy^2 + cxy dx dy <= k^2``: (pixels, r, in)."""
    dxl = cxx - cxy * cxy / (4 * cyy)
    dyl = cyy - cxy * cxy / (4 * cxx)
    rx = k / np.sqrt(dxl) if dxl > 0 else 0.0
    ry = k / np.sqrt(dyl) if dyl > 0 else 0.0
    x0, x1, y0, y1 = _box(mx, my, rx, ry, sub.shape)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    dx, dy = xx - mx, yy - my
    r2 = cxx * dx * dx + cyy * dy * dy + cxy * dx * dy
    inside = r2 <= k * k
    return sub[y0:y1, x0:x1], np.sqrt(np.maximum(r2, 0.0)), inside


def kron_flux(sub: np.ndarray, iso: IsophotalObjects, *, var: np.ndarray | None = None,
              gain_e_per_adu: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """FLUX_AUTO (ADU), FLUXERR_AUTO (ADU) and KRON_RADIUS of each isophotal object in ``sub`` (H, W;
    background removed).

    ``r_1 = sum(r I) / sum(I)`` over the pixel centres within 6 isophotal sigmas (``r`` in units of the
    ellipse), ``k = 2.5 r_1`` (0 where the sums are not positive), FLUX_AUTO the sum within ``k``; a
    non-positive flux sets ``k`` to 0 (SExtractor's photom.c). FLUXERR_AUTO: the square root of the
    summed ``var`` (H, W; ADU^2) plus the flux over the gain (NaN without ``var``)."""
    n = iso.u_px.size
    flux = np.zeros(n)
    err = np.full(n, np.nan)
    kron = np.zeros(n)
    for i in range(n):
        mx, my, cxx, cyy, cxy = iso.u_px[i], iso.v_px[i], iso.cxx[i], iso.cyy[i], iso.cxy[i]
        if not np.isfinite(cxx * cyy * cxy):
            continue
        pix, r, inside = _ellipse_sums(sub, mx, my, cxx, cyy, cxy, KRON_NSIG)
        r1 = float(np.sum(r[inside] * pix[inside]))
        v1 = float(np.sum(pix[inside]))
        k = KRON_FACTOR * r1 / v1 if r1 > 0 and v1 > 0 else 0.0
        tv = var_sum = 0.0
        if k * np.sqrt(iso.a_px[i] * iso.b_px[i]) > 0:
            pix, _, inside = _ellipse_sums(sub, mx, my, cxx, cyy, cxy, k)
            tv = float(np.sum(pix[inside]))
            if var is not None:
                vpix, _, _ = _ellipse_sums(var, mx, my, cxx, cyy, cxy, k)
                var_sum = float(np.sum(vpix[inside]))
        flux[i] = tv
        if var is not None:
            err[i] = np.sqrt(var_sum + (max(tv, 0.0) / gain_e_per_adu if gain_e_per_adu else 0.0))
        kron[i] = k if tv > 0 else 0.0
    return flux, err, kron


def _subgrid(n: int) -> np.ndarray:
    """Offsets of an n x n sub-pixel grid's centres from the pixel centre (px)."""
    s = 1.0 / n
    return 0.5 * (s - 1.0) + s * np.arange(n)


def half_light_radius(sub: np.ndarray, iso: IsophotalObjects, flux_auto: np.ndarray) -> np.ndarray:
    """SExtractor's internal half-light radius (px) from the growth curve (growth.c).

    The curve has 64 bins of circular radius to ``6 a`` about the isophotal barycentre; a pixel whose
    radius is within 0.75 px of a bin edge is spread over a 5 x 5 sub-grid. ``r_h`` is where the
    cumulative curve crosses half FLUX_AUTO (linear between bins), at most ``6 a``, at least 0.5 px."""
    n = iso.u_px.size
    out = np.full(n, GROWTH_MINHLRAD_PX)
    sub_off = _subgrid(GROWTH_OVERSAMP)
    H, W = sub.shape
    for i in range(n):
        mx, my = iso.u_px[i], iso.v_px[i]
        rlim = GROWTH_NSIG * iso.a_px[i]
        if not rlim > 0:
            continue
        raper = rlim + 1.5  # margin for the interpolation
        stepdens = GROWTH_NSTEP / rlim
        step = 1.0 / stepdens
        x0, x1 = max(int(mx - raper + 0.499999), 0), min(int(mx + raper + 1.499999), W)
        y0, y1 = max(int(my - raper + 0.499999), 0), min(int(my + raper + 1.499999), H)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        dx, dy = (xx - mx).ravel(), (yy - my).ravel()
        pix = sub[y0:y1, x0:x1].ravel()
        r2 = dx * dx + dy * dy
        use = r2 < raper * raper
        dx, dy, pix, r = dx[use], dy[use], pix[use], np.sqrt(r2[use])
        d = np.fmod(r, step)
        split = (d < EDGE_MARGIN_PX) | (d > step - EDGE_MARGIN_PX)
        growth = np.zeros(GROWTH_NSTEP)
        j = (r[~split] * stepdens).astype(int)
        np.add.at(growth, j[j < GROWTH_NSTEP], pix[~split][j < GROWTH_NSTEP])
        if split.any():
            sx = dx[split][:, None, None] + sub_off[None, None, :]
            sy = dy[split][:, None, None] + sub_off[None, :, None]
            js = (np.sqrt(sx * sx + sy * sy) * stepdens).astype(int)
            w = np.broadcast_to(pix[split][:, None, None] / GROWTH_OVERSAMP**2, js.shape)
            inb = js < GROWTH_NSTEP
            np.add.at(growth, js[inb], w[inb])
        growth = np.cumsum(growth)
        tv = 0.5 * flux_auto[i]
        # the first bin whose cumulative flux reaches tv, searched over all but the last; none: the
        # last pair searched (bins 61, 62) sets the slope, from bin 63 (growth.c's loop, exactly)
        below = growth[: GROWTH_NSTEP - 1] < tv
        if below.all():
            k, hi, lo = GROWTH_NSTEP - 1, growth[GROWTH_NSTEP - 2], growth[GROWTH_NSTEP - 3]
        else:
            k = int(np.argmin(below))
            hi, lo = growth[k], growth[k - 1] if k > 0 else 0.0
        if k == 0:
            bins = tv / growth[0] if growth[0] != 0 else 0.0
        else:
            bins = k + (tv - lo) / (hi - lo) if hi != lo else float(k)
        out[i] = min(max(abs(step * bins), 0.0), rlim)
    return np.maximum(out, GROWTH_MINHLRAD_PX)


def windowed_positions(sub: np.ndarray, u0_px, v0_px, sigma_px, *, var: np.ndarray | None = None) -> WindowedPositions:
    """SExtractor's windowed positions from starts ``(u0_px, v0_px)`` (N,) with window widths
    ``sigma_px`` (N,), on ``sub`` (H, W; background removed, ADU).

    ``var`` (H, W): each pixel's variance (ADU^2) for the covariance; none: the covariance is NaN.
    ``flux_auto``, ``kron_factor`` and ``hl_radius_px`` are NaN in the record (see :func:`xwin_positions`).
    """
    u0 = np.asarray(u0_px, float)
    v0 = np.asarray(v0_px, float)
    sig = np.broadcast_to(np.asarray(sigma_px, float), u0.shape)
    n = u0.size
    H, W = sub.shape
    u, v = u0.copy(), v0.copy()
    cov = np.full((n, 2, 2), np.nan)
    fw = np.zeros(n)
    niter = np.zeros(n, int)
    ok = np.zeros(n, bool)
    sub_off = _subgrid(WINPOS_OVERSAMP)
    for i in range(n):
        s = sig[i]
        if not (s > 0 and np.isfinite(u[i]) and np.isfinite(v[i])):
            continue
        raper = WINPOS_NSIG * s
        rint2 = max(raper - EDGE_MARGIN_PX, 0.0) ** 2
        rext2 = (raper + EDGE_MARGIN_PX) ** 2
        mx, my = u[i], v[i]
        tv = 0.0
        ddx = ddy = 0.0
        for it in range(WINPOS_NITERMAX):
            x0, x1 = max(int(mx - raper + 0.499999), 0), min(int(mx + raper + 1.499999), W)
            y0, y1 = max(int(my - raper + 0.499999), 0), min(int(my + raper + 1.499999), H)
            yy, xx = np.mgrid[y0:y1, x0:x1]
            dx, dy = xx - mx, yy - my
            r2 = dx * dx + dy * dy
            area = np.ones_like(r2)
            edge = (r2 > rint2) & (r2 < rext2)
            if edge.any():
                ex = dx[edge][:, None, None] + sub_off[None, None, :]
                ey = dy[edge][:, None, None] + sub_off[None, :, None]
                area[edge] = np.count_nonzero(ex * ex + ey * ey < raper * raper, axis=(1, 2)) / WINPOS_OVERSAMP**2
            wgt = np.where(r2 < rext2, area * np.exp(-r2 / (2 * s * s)), 0.0)
            p = wgt * sub[y0:y1, x0:x1]
            tv = float(p.sum())
            niter[i] = it + 1
            if not tv > 0:
                break
            ddx, ddy = float((p * dx).sum()) / tv, float((p * dy).sum()) / tv
            mx += WINPOS_FAC * ddx
            my += WINPOS_FAC * ddy
            if ddx * ddx + ddy * ddy < WINPOS_STEPMIN_PX**2:
                break
        if not tv > 0:
            continue
        # second moments of the weighted profile about the last position (FLAGS_WIN 2 and 1)
        mx2 = float((p * dx * dx).sum()) / tv - ddx * ddx
        my2 = float((p * dy * dy).sum()) / tv - ddy * ddy
        mxy = float((p * dx * dy).sum()) / tv - ddx * ddy
        ok[i] = mx2 >= 0 and my2 >= 0 and mx2 * my2 - mxy * mxy >= 0
        u[i], v[i], fw[i] = mx, my, tv
        if var is not None:
            e2 = wgt * wgt * var[y0:y1, x0:x1]
            norm = WINPOS_FAC**2 / (tv * tv)
            cov[i, 0, 0] = norm * float((e2 * (dx * dx + PIXEL_VARIANCE_PX2)).sum())
            cov[i, 1, 1] = norm * float((e2 * (dy * dy + PIXEL_VARIANCE_PX2)).sum())
            cov[i, 0, 1] = cov[i, 1, 0] = norm * float((e2 * dx * dy).sum())
    nan = np.full(n, np.nan)
    return WindowedPositions(u, v, cov, fw, nan, nan, nan, nan, niter, ok)


def xwin_positions(sub: np.ndarray, iso: IsophotalObjects, *, var: np.ndarray | None = None,
                   gain_e_per_adu: float | None = None) -> WindowedPositions:
    """XWIN_IMAGE, YWIN_IMAGE (0-based) of each isophotal object: the Kron flux, the half-light radius,
    the window ``2 r_h / 2.35`` and the iteration from the isophotal barycentre (module docstring).

    ``var`` (H, W; ADU^2): the background variance; with ``gain_e_per_adu`` the signal's Poisson
    variance is added for the covariance, as SExtractor does with GAIN set."""
    flux_auto, fluxerr, kron = kron_flux(sub, iso, var=var, gain_e_per_adu=gain_e_per_adu)
    hl = half_light_radius(sub, iso, flux_auto)
    pix_var = None
    if var is not None:
        pix_var = var + (np.maximum(sub, 0.0) / gain_e_per_adu if gain_e_per_adu else 0.0)
    w = windowed_positions(sub, iso.u_px, iso.v_px, hl * HL_TO_SIGMA, var=pix_var)
    return WindowedPositions(w.u_px, w.v_px, w.cov_px2, w.flux_win, flux_auto, fluxerr, kron, hl, w.niter, w.ok)
