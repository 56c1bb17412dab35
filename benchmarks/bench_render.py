"""Star-field rendering benchmarks (docs/targets.md, Mitsuba star fields), side by side in one run:

1. Speed: a 2048 x 2048 field, 500 stars over 6 magnitudes, Gaussian sigma 1 px, sky + Poisson +
   read noise: GalSim 2.8 (drawImage of pixel-convolved Gaussians + CCDNoise), stellarframe's
   analytic renderer, and its Mitsuba renderer (spp 1 and 4). Medians of --repeat runs, each
   renderer's peak RSS (measured in its own subprocess), the Mitsuba variant.
2. Fidelity: strong distortion (k1 = -0.25, k2 = 0.12, p1 = p2 = 3e-4), aberration on, >= 300
   isolated stars: the noise-free Mitsuba image against the analytic truth (centroid differences,
   flux ratio, magnitude slope).

    ./dev bench render     (GalSim, SEP, photutils are benchmark-only: pip install -e '.[bench]')
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import time
from pathlib import Path

import numpy as np
from peers import have, missing_note

ROOT = Path(__file__).resolve().parents[1]
N_STARS, SIZE, SIGMA_PX, SKY_E, READ_E, GAIN = 500, 2048, 1.0, 100.0, 5.0, 1.0


def _field(seed=1):
    rng = np.random.default_rng(seed)
    u = rng.uniform(10, SIZE - 10, N_STARS)
    v = rng.uniform(10, SIZE - 10, N_STARS)
    mag = rng.uniform(4.0, 10.0, N_STARS)  # 6 magnitudes
    flux = 2e6 * 10 ** (-0.4 * (mag - 4.0))
    return u, v, flux


def _galsim_once(seed):
    import galsim

    u, v, flux = _field()
    img = galsim.ImageF(SIZE, SIZE, scale=1.0)
    psf = galsim.Gaussian(sigma=SIGMA_PX)
    for ui, vi, fi in zip(u, v, flux):
        # GalSim's pixels are 1-based with centres at integers; drawImage convolves with the pixel
        stamp = psf.withFlux(fi).drawImage(center=galsim.PositionD(ui + 1, vi + 1), scale=1.0)
        b = stamp.bounds & img.bounds
        if b.isDefined():
            img[b] += stamp[b]
    img += SKY_E
    img.addNoise(galsim.CCDNoise(galsim.BaseDeviate(seed), gain=GAIN, read_noise=READ_E, sky_level=0.0))
    return img.array


def _scene(renderer, spp=1):
    from stellarframe.scenes.loader import load_scene

    return load_scene(ROOT / "scenes" / "qian-stellar.toml", [
        f'render.renderer="{renderer}"', f"render.spp={spp}", f"camera.width_px={SIZE}", f"camera.height_px={SIZE}",
        "camera.pixel_pitch_um=20.5", "optics.psf_sigma_um=20.5", f"detector.sky_e_per_px={SKY_E}",
        f"detector.read_noise_e={READ_E}", f"detector.gain_e_per_adu={GAIN}", "detector.bits=32",
        "detector.full_well_e=1e9", "effects.aberration=false", "effects.distortion=false",
        "effects.parallax=false", "effects.light_deflection=false"])


def _synthetic_wide(scene):
    from stellarframe.scenes.catalog import StarSet
    from stellarframe.scenes.forward import FieldStars, ForwardModel
    from stellarframe.scenes.rotations import unit_to_radec

    fm = ForwardModel(scene)
    u, v, flux = _field()
    d = fm.pixel_to_direction(u, v)
    ra, dec = unit_to_radec(d)
    z = np.zeros(N_STARS)
    s = StarSet(np.arange(N_STARS), ra, dec, z, z, z, z, z)
    return fm, FieldStars(s, d, u, v, z, z), flux


def _ours_once(renderer, spp, seed, state):
    """One render; ``state`` (a dict owned by the caller) keeps the scene and field between calls."""
    from stellarframe.render.detector import apply_detector
    from stellarframe.render.stars import render_expected

    key = (renderer, spp)
    if key not in state:
        sc = _scene(renderer, spp)
        state[key] = (sc,) + _synthetic_wide(sc)
    sc, fm, wide, flux = state[key]
    expected, variant = render_expected(sc, fm, wide, flux)
    adu = apply_detector(expected, sc.detector, np.random.default_rng(seed)).adu
    state["variant"] = variant
    return adu


def _worker(args):
    import resource

    name, repeat = args
    state: dict = {}
    fn = {"galsim": lambda s: _galsim_once(s), "analytic": lambda s: _ours_once("analytic", 1, s, state),
          "mitsuba spp 1": lambda s: _ours_once("mitsuba", 1, s, state),
          "mitsuba spp 4": lambda s: _ours_once("mitsuba", 4, s, state)}[name]
    t0 = time.perf_counter()
    fn(0)  # warm-up: imports, JIT compilation (Dr.Jit caches kernels in ~/.drjit)
    first = time.perf_counter() - t0
    ts = []
    for k in range(repeat):
        t0 = time.perf_counter()
        fn(k + 1)
        ts.append(time.perf_counter() - t0)
    variant = state.get("variant")
    return {"name": name, "median_s": statistics.median(ts), "first_s": first, "runs": ts,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "variant": variant}


def speed(repeat):
    ctx = mp.get_context("spawn")
    rows = []
    names = ("galsim", "analytic", "mitsuba spp 1", "mitsuba spp 4")
    if not have("galsim"):
        print(missing_note("galsim") + "; ratios against the analytic renderer")
        names = names[1:]
    for name in names:
        with ctx.Pool(1) as pool:
            rows.append(pool.map(_worker, [(name, repeat)])[0])
    g = rows[0]["median_s"]  # GalSim's, or the analytic renderer's without it
    print(f"Speed: {SIZE}^2, {N_STARS} stars over 6 mag, Gaussian sigma {SIGMA_PX} px, sky {SKY_E} e-, "
          f"read noise {READ_E} e-; median of {repeat} runs after one warm-up")
    print(f"{'renderer':16s} {'median s':>9s} {'x ' + rows[0]['name']:>9s} {'first run s':>12s} {'peak RSS MB':>12s}  variant")
    for r in rows:
        print(f"{r['name']:16s} {r['median_s']:9.3f} {r['median_s'] / g:9.2f} {r['first_s']:12.2f} "
              f"{r['peak_rss_mb']:12.0f}  {r['variant'] or '-'}")
    return rows


def fidelity(spps=(1, 4, 16)):
    import dataclasses

    from scipy.spatial import cKDTree

    from stellarframe.render.stars import render_star_field
    from stellarframe.scenes.catalog import load_hipparcos
    from stellarframe.scenes.loader import load_scene

    cat = load_hipparcos()
    print("\nFidelity: noise-free Mitsuba vs the analytic truth; k1 = -0.25, k2 = 0.12, p1 = p2 = 3e-4, aberration on")
    print(f"{'spp':>4s} {'stars':>6s} {'centroid rms px':>16s} {'max px':>8s} {'flux rms':>9s} {'mean flux':>10s} "
          f"{'mag slope':>10s} {'time s':>7s}")
    rows = []
    for spp in spps:
        sc = load_scene(ROOT / "scenes" / "qian-stellar.toml", [
            'render.renderer="mitsuba"', f"render.spp={spp}", "camera.width_px=2048", "camera.height_px=2048",
            "camera.pixel_pitch_um=20.5", "optics.psf_sigma_um=20.5", "sky.magnitude_limit=8.6",
            "camera.distortion.k1=-0.25", "camera.distortion.k2=0.12", "camera.distortion.p1=3e-4",
            "camera.distortion.p2=3e-4"])
        render_star_field(sc, cat, noise=False)  # warm
        t0 = time.perf_counter()
        rm = render_star_field(sc, cat, noise=False)
        dt = time.perf_counter() - t0
        ra = render_star_field(dataclasses.replace(sc, render=dataclasses.replace(sc.render, renderer="analytic")),
                               cat, noise=False)
        t = ra.truth
        nn = cKDTree(np.c_[t["u_px"], t["v_px"]]).query(np.c_[t["u_px"], t["v_px"]], k=2)[0][:, 1]
        ok = (nn > 14) & (t["u_px"] > 8) & (t["u_px"] < 2039) & (t["v_px"] > 8) & (t["v_px"] < 2039)
        R = 6
        vv, uu = np.mgrid[-R:R + 1, -R:R + 1]
        res = []
        for img in (rm.expected_e, ra.expected_e):
            img = img - sc.detector.sky_e_per_px
            m = []
            for ui, vi in zip(t["u_px"][ok], t["v_px"][ok]):
                i0, j0 = int(round(vi)), int(round(ui))
                s = img[i0 - R:i0 + R + 1, j0 - R:j0 + R + 1]
                m.append(((s * (uu + j0)).sum() / s.sum(), (s * (vv + i0)).sum() / s.sum(), s.sum()))
            res.append(np.array(m))
        d = np.hypot(res[0][:, 0] - res[1][:, 0], res[0][:, 1] - res[1][:, 1])
        fr = res[0][:, 2] / res[1][:, 2]
        slope = np.polyfit(t["mag"][ok], np.log10(res[0][:, 2]), 1)[0]
        rows.append({"spp": spp, "stars": int(ok.sum()), "centroid_rms_px": float(np.sqrt(np.mean(d**2))),
                     "centroid_max_px": float(d.max()), "flux_rms": float(np.std(fr)), "flux_mean": float(np.mean(fr)),
                     "mag_slope": float(slope), "time_s": dt})
        print(f"{spp:4d} {ok.sum():6d} {np.sqrt(np.mean(d**2)):16.5f} {d.max():8.5f} {np.std(fr):9.2e} "
              f"{np.mean(fr):10.6f} {slope:10.5f} {dt:7.2f}")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--skip-fidelity", action="store_true")
    ap.add_argument("--smoke", action="store_true", help="the smallest run (the test suite's): one repeat, fidelity "
                    "at spp 1")
    a = ap.parse_args(argv)
    out = {"speed": speed(1 if a.smoke else a.repeat)}
    if not a.skip_fidelity:
        out["fidelity"] = fidelity((1,) if a.smoke else (1, 4, 16))
    return out


if __name__ == "__main__":
    main()
