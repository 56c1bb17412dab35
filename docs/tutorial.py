"""stellarframe from Python: render a star field, measure it, solve the attitude knowing only what the team
knows, compare with the prediction and plot the residuals.

    python docs/tutorial.py --out DIR [--small]

(``--small`` renders a 1024^2 crop of the default camera: the test suite runs it that way,
tests/test_tutorial.py, so this file cannot rot.)
"""

import argparse
from pathlib import Path

import numpy as np

import stellarframe as sf

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="folder for the plot and the run's products")
    ap.add_argument("--small", action="store_true", help="a 1024 x 1024 px camera (fast)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    # 1. a scene: the bundled default camera (Qian et al.'s), a few keys changed as on the command line
    sets = ["camera.width_px=1024", "camera.height_px=1024", "sky.magnitude_limit=8.5"] if args.small else []
    scene = sf.load_scene(ROOT / "scenes" / "qian-stellar.toml", sets)

    # 2. render it: the image in ADU, and the truth (kept aside: only the scoring below looks at it)
    frame = sf.render_frame(scene)
    print(f"rendered {frame.adu.shape[1]} x {frame.adu.shape[0]} px, {len(frame.field.u_px)} stars in the field")

    # 3. measure, identify and adjust knowing what the team knows (the a-priori attitude, the calibrated camera)
    m = sf.solve_frame(frame.adu, scene)
    s = m.solution
    print(f"{s.n_stars} stars adjusted; ra {np.degrees(s.ra_rad):.6f} dec {np.degrees(s.dec_rad):.6f} deg; "
          f"sigma ra {s.sigma_arcsec['ra']:.3f}\" dec {s.sigma_arcsec['dec']:.3f}\" swing {s.sigma_arcsec['swing']:.3f}\"; "
          f"chi-square p {s.chi2_pvalue:.2f}")

    # 4. the prediction of Qian eq. (4) for the stars used, and the actual error (scoring: the truth's only use)
    xy = np.c_[frame.field.x_mm, frame.field.y_mm]
    pred = sf.precision(xy, scene.camera.focal_length_mm, s.m0_um, scene.attitude.ra_deg, scene.attitude.dec_deg,
                        scene.attitude.swing_deg)
    err_dec = (np.degrees(s.dec_rad) - scene.attitude.dec_deg) * 3600
    print(f"eq. (4) for all field stars at m0 = {s.m0_um:.2f} um: sigma dec {pred['dec_arcsec']:.3f}\"; "
          f"actual dec error {err_dec:+.3f}\" ({err_dec / s.sigma_arcsec['dec']:+.2f} sigma)")

    # 5. the residuals over the format
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cen, use = m.centroids, m.used[s.used]
    r = s.residuals_um
    fig, ax = plt.subplots(figsize=(6, 6))
    q = ax.quiver(cen.u_px[use], cen.v_px[use], r[:, 0], -r[:, 1], angles="xy")
    ax.quiverkey(q, 0.85, 1.03, 1.0, "1 um")
    ax.set(xlim=(0, scene.camera.width_px), ylim=(scene.camera.height_px, 0), aspect="equal", xlabel="u px",
           ylabel="v px", title="attitude residuals over the format")
    fig.savefig(out / "residuals.png", dpi=80)
    plt.close(fig)
    print(f"plot: {out / 'residuals.png'}")
    return {"n_stars": s.n_stars, "dec_error_sigma": err_dec / s.sigma_arcsec["dec"], "plot": out / "residuals.png"}


if __name__ == "__main__":
    main()
