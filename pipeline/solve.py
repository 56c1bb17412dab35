"""``stellarframe solve``: a real image with no scene: lost-in-space, then least squares.

1. Detection and pixel-integrated Gaussian centroids (:mod:`stellarframe.measure`); star-like
   detections only (fitted width 0.3-4 px, fit converged, not at the edge).
2. Lost-in-space identification by tetra3rs on our Hipparcos catalogue
   (:mod:`stellarframe.measure.lost_in_space`); if our detections do not solve (foreground
   clutter), tetra3rs's own extractor (elongation and sharpness cuts) is tried for this step only.
3. Tracking-mode identification of every catalogue star in the field from that attitude, and the
   plate solution (attitude, focal length, radial distortion k1; :mod:`stellarframe.adjust.plate`),
   iterated three times with a shrinking match radius.

4. The plate model's global test: chi-square of the residuals against the centroid covariances (floored at
   0.05 px) at :data:`PLATE_TEST_ALPHA`. The stated sigmas are the a-priori ones times max(1, m0), m0 the
   a-posteriori unit-weight error: when the model is rejected (real lenses, JPEG compression, seeing and
   differential refraction leave structured residuals the attitude + focal length + k1 model cannot
   take up) the misfit enters the stated sigma, and ``plate_model`` says so. A richer plate model
   (SIP polynomials, differential refraction) is not fitted: with 20-100 stars on these frames its terms
   would take up the attitude's own signal; the inflated sigma is the honest statement.

Directions are the catalogue's astrometric places at ``epoch_utc`` (no aberration: the image's
date is unknown, and the reference solutions are catalogue-frame plate solutions too). The
boresight reported is the direction of the image centre.
"""

from __future__ import annotations

import time

import numpy as np

from stellarframe.adjust.plate import project_plate, solve_plate
from stellarframe.measure.centroid import measure_centroids
from stellarframe.measure.detect import FLAG_EDGE, detect_stars
from stellarframe.measure.identify import match_nearest
from stellarframe.measure.image_io import MeasuredImage, read_image
from stellarframe.measure.kernel_threads import KernelThreads
from stellarframe.scenes.units import ARCSEC_PER_RAD
from stellarframe.measure.lost_in_space import solve_lost_in_space, solver_database
from stellarframe.scenes.catalog import load_hipparcos
from stellarframe.scenes.errors import DataError
from stellarframe.scenes.rotations import unit_to_radec
from stellarframe.scenes.timescales import parse_epoch_utc

__all__ = ["solve_image", "roll_deg", "PLATE_TEST_ALPHA"]

#: significance of the plate model's global chi-square test
PLATE_TEST_ALPHA = 0.01



def roll_deg(R, f_px, k1, k2, cx, cy) -> float:
    """Angle of celestial north, counter-clockwise from image up, at the image centre (degrees)."""
    b = R[2]
    north = np.array([0.0, 0.0, 1.0]) - b[2] * b
    north /= np.linalg.norm(north)
    p = np.stack([b, np.cos(1e-4) * b + np.sin(1e-4) * north])
    u, v = project_plate(R, p, f_px, k1, k2, cx, cy)
    du, dv = u[1] - u[0], v[1] - v[0]
    return float(np.degrees(np.arctan2(-du, -dv)) % 360.0)


def solve_image(path, fov_deg: float, *, epoch_utc: str = "2020-01-01T00:00:00", psf_sigma_px: float = 1.5,
                threshold_sigma: float = 5.0, mag_limit: float = 8.5, fit_k1: bool = True, db=None, catalogue=None,
                image: MeasuredImage | None = None, threads: KernelThreads | None = None):
    """Solve an image; returns (solution record, stars table).

    ``path``: the image file; ``image``: its pixels already read (:func:`read_image`), when the caller has them
    (the time then starts at the pixels, as a solver handed decoded pixels is timed). ``db``: the lost-in-space
    database (:func:`~stellarframe.measure.lost_in_space.solver_database`) and ``catalogue``: the Hipparcos
    catalogue (:func:`~stellarframe.scenes.catalog.load_hipparcos`), each loaded here when not given; hand them in
    when solving many images (each load takes about as long as the solution itself). ``threads``: the detection's
    and the centroids' kernels on these threads (:func:`~stellarframe.measure.kernel_threads.kernel_threads`; the
    same solution)."""
    if not 1.0 <= fov_deg <= 60.0:
        raise DataError(f"--fov-deg {fov_deg}: expected the horizontal field of view in degrees (1-60)")
    t0 = time.perf_counter()
    # an 8- or 16-bit file's counts are measured as they are (no float64 copy of the frame)
    img = image if image is not None else read_image(path, keep_integer=True)
    t_read = time.perf_counter() - t0
    H, W = img.data.shape
    det = detect_stars(img.data, psf_sigma_px=psf_sigma_px, threshold_sigma=threshold_sigma,
                       saturation_adu=img.saturation_adu, threads=threads)
    t_detect = time.perf_counter() - t0 - t_read
    cen = measure_centroids(img.data, det.u_px, det.v_px, rms=det.rms, background=det.background,
                            psf_sigma_px=psf_sigma_px, saturation_adu=img.saturation_adu, threads=threads)
    starlike = cen.ok & (cen.sigma_psf_px > 0.3) & (cen.sigma_psf_px < 4.0) & ((det.flags & FLAG_EDGE) == 0)
    t_measure = time.perf_counter() - t0 - t_read
    db = db or solver_database()
    t1 = time.perf_counter()
    sl = np.nonzero(starlike)[0]
    lis = solve_lost_in_space(cen.u_px[sl], cen.v_px[sl], cen.flux[sl], W, H, fov_deg, db=db)
    lis_source = "stellarframe detections"
    if lis is None:
        import tetra3rs

        ex = tetra3rs.extract_centroids(np.ascontiguousarray(img.data, np.float32), sigma_threshold=5.0,
                                        max_centroids=200)
        cs = ex.centroids
        if len(cs) >= 4:
            cu = np.array([c.x for c in cs]) + (W - 1) / 2
            cv = np.array([c.y for c in cs]) + (H - 1) / 2
            cf = np.array([c.brightness or 1.0 for c in cs])
            lis = solve_lost_in_space(cu, cv, cf, W, H, fov_deg, db=db)
            lis_source = "tetra3rs extractor"
        if lis is None:
            raise DataError(f"{path}: no lost-in-space solution ({int(starlike.sum())} star-like detections); "
                            "check --fov-deg (horizontal field of view, degrees)")
    t_lis = time.perf_counter() - t1
    cat = catalogue if catalogue is not None else load_hipparcos()
    epoch = parse_epoch_utc(epoch_utc)
    cx, cy = (W - 1) / 2, (H - 1) / 2
    R, f, k1, k2 = lis.R_cam_from_icrs, lis.f_px, 0.0, 0.0
    half_diag = np.arctan(np.hypot(W, H) / 2 / f)
    field = cat.cone(R[2], half_diag * 1.1, epoch, mag_limit)
    dirs = field.unit
    use = starlike.copy()
    radius = 5.0
    sol = None
    fitted = None  # the last fit's stars and model: the same again gives the same solution
    for it in range(4):
        pu, pv = project_plate(R, dirs, f, k1, k2, cx, cy)
        inside = (pu > -5) & (pu < W + 5) & (pv > -5) & (pv < H + 5) & ((dirs @ R[2]) > 0)
        ci = np.nonzero(inside)[0]
        di = np.nonzero(use)[0]
        m = match_nearest(cen.u_px[di], cen.v_px[di], pu[ci], pv[ci], radius)
        d_idx, c_idx = di[m.det], ci[m.cat]
        if len(d_idx) < 4:
            break
        cov = np.nan_to_num(cen.cov_px2[d_idx], nan=1.0)
        # centroid covariances understate real-image errors (JPEG, seeing): floor at 0.05 px
        cov = cov + np.eye(2) * 0.05**2
        # wide fields (> 15 deg) carry visible distortion beyond r^2: fit k2 there too
        flags = (fit_k1 and it > 0, fit_k1 and it > 1 and fov_deg > 15.0 and len(d_idx) >= 20)
        key = (flags, d_idx.tobytes(), c_idx.tobytes())
        if key == fitted:
            break  # the same stars matched with the same model: the fit would return the solution it started from
        # the first fit starts from lost-in-space (robust start); each later one from the previous fit
        sol = solve_plate(dirs[c_idx], cen.u_px[d_idx], cen.v_px[d_idx], cov, cx, cy, f, R, fit_k1=flags[0],
                          fit_k2=flags[1], robust_start=sol is None)
        fitted = key
        R, f, k1, k2 = sol.R_cam_from_icrs, sol.f_px, sol.k1, sol.k2
        res = np.hypot(sol.residuals_px[:, 0], sol.residuals_px[:, 1])
        radius = float(np.clip(4 * np.median(res), 1.0, 5.0))
    if sol is None:
        raise DataError(f"{path}: too few stars identified after lost-in-space ({len(d_idx)})")
    t_total = time.perf_counter() - t0
    ra, dec = unit_to_radec(R[2])
    ids = np.array([""] * len(cen.u_px), dtype=object)
    ids[d_idx] = [f"HIP {h}" for h in field.hip[c_idx]]
    # plate_solve's covariance carries m0^2; the stated one carries max(1, m0)^2: a fit better than its
    # weights does not shrink the sigma, a rejected model's misfit widens it
    scale2 = max(1.0, sol.m0**2) / sol.m0**2 if sol.m0 > 0 else 1.0
    cov_euler = sol.cov_euler_rad2 * scale2
    s = np.sqrt(np.diag(cov_euler)) * ARCSEC_PER_RAD
    s_prior = np.sqrt(np.diag(sol.cov_euler_rad2)) / max(sol.m0, 1e-300) * ARCSEC_PER_RAD
    rejected = bool(sol.chi2_pvalue < PLATE_TEST_ALPHA)
    plate_model = {
        "parameters": list(sol.param_names), "chi2": sol.chi2, "redundancy": sol.redundancy,
        "pvalue": sol.chi2_pvalue, "alpha": PLATE_TEST_ALPHA, "rejected": rejected, "m0": sol.m0,
        "sigma_boresight_a_priori_arcsec": float(np.hypot(s_prior[0] * np.cos(dec), s_prior[1])),
        "note": ("the plate model is rejected by the chi-square test: the stated sigmas are the a-priori ones "
                 f"times m0 = {sol.m0:.2f}, so they include the misfit (structured residuals the model does not "
                 "take up: lens, compression, seeing)") if rejected else
                "the plate model passes the chi-square test: the stated sigmas are the a-priori ones",
    }
    rec = {
        "image": str(path), "ra_deg": float(np.degrees(ra)), "dec_deg": float(np.degrees(dec)),
        "swing_deg": float(np.degrees(sol.swing_rad)), "roll_deg": roll_deg(R, f, k1, k2, cx, cy),
        "fov_h_deg": float(2 * np.degrees(np.arctan(W / 2 / f))), "f_px": f, "k1": k1, "k2": k2,
        "sigma_arcsec": {"ra": s[0], "dec": s[1], "swing": s[2], "ra_cosdec": s[0] * np.cos(dec),
                         "boresight": float(np.hypot(s[0] * np.cos(dec), s[1]))},
        "covariance": {"parameters": list(sol.param_names), "matrix": sol.cov_params * scale2},
        "covariance_euler_rad2": cov_euler, "m0": sol.m0, "n_stars": sol.n_stars, "plate_model": plate_model,
        "redundancy": sol.redundancy, "chi2_pvalue": sol.chi2_pvalue,
        "residual_rms_px": float(np.sqrt(np.mean(sol.residuals_px**2))),
        "lost_in_space": {"source": lis_source, "matches": int(len(lis.hip)), "solver_time_ms": lis.time_ms,
                          "rmse_arcsec": lis.rmse_arcsec},
        "time_s": {"read": t_read, "detect": t_detect, "centroids": t_measure - t_detect, "measure": t_measure,
                   "lost_in_space": t_lis,
                   "identify_and_plate": t_total - t_read - t_measure - t_lis, "total": t_total},
        "R_cam_from_icrs": R, "epoch_utc": epoch_utc,
        "conventions": "boresight = direction of the image centre (ICRS, catalogue frame at epoch_utc); "
                       "roll = angle of celestial north counter-clockwise from image up",
    }
    from stellarframe.measure.star_table import StarTable

    table = StarTable.from_measurement(det, cen, ids, None)
    return rec, table
