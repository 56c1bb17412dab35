"""The ``stellarframe`` command line (docs/conventions.md "Public interface"). Parsing only: the work is in
:mod:`.commands`. Exit codes: 0 ok, 2 bad input (one line on stderr naming file/table/key), 1 a bug.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["main", "build_parser"]



class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's default prints usage too)
        self.exit(2, f"stellarframe: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="stellarframe", description="Simulate and measure stellar and terrain camera images.")
    from stellarframe import __version__

    p.add_argument("--version", action="version", version=f"stellarframe {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def scene_opts(sp):
        sp.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
                        help="override a scene key (TOML value); repeatable")
        sp.add_argument("--seed", type=int, default=None, help="replace scene.seed")

    r = sub.add_parser("render", help="render a scene: image.fits, truth.csv, scene.toml, provenance.json")
    r.add_argument("scene"); r.add_argument("--out", required=True); scene_opts(r)
    r.add_argument("--scheduler", default=None, help="terrain tiles: a Dask scheduler address (default: a local cluster)")
    r.add_argument("--workers", type=int, default=1,
                   help="terrain tiles: local Dask workers (default 1; 0: in this process, no Dask)")
    m = sub.add_parser("measure", help="detect and centroid the stars of an image: stars.csv")
    m.add_argument("image"); m.add_argument("--scene", default=None); m.add_argument("--out", required=True)
    m.add_argument("--psf-sigma-px", type=float, default=None, help="expected PSF sigma (default: FITS PSFSIGMA or 1.0)")
    m.add_argument("--centroid", choices=("auto", "gaussian-fit", "epsf-fit", "windowed", "moments"), default=None)
    m.add_argument("--threshold-sigma", type=float, default=None)
    scene_opts(m)
    a = sub.add_parser("adjust", help="least-squares attitude from DIR/stars.csv: solution.json")
    a.add_argument("dir"); a.add_argument("--scene", required=True); scene_opts(a)
    ca = sub.add_parser("calibrate", help="in-flight calibration of f, principal point, k1, k2 from DIR/stars.csv: "
                                          "calibration.json")
    ca.add_argument("dir"); ca.add_argument("--scene", required=True); scene_opts(ca)
    rn = sub.add_parser("run", help="render + measure + adjust + report")
    rn.add_argument("scene"); rn.add_argument("--out", required=True); scene_opts(rn)
    pr = sub.add_parser("precision", help="predicted attitude precision (Qian eqs. 4-9, MoP eq. 7)")
    pr.add_argument("--stars", type=int, required=True)
    pr.add_argument("--layout", required=True, help="grid, squares, or a CSV of film coordinates x_mm,y_mm")
    pr.add_argument("--focal-length-mm", type=float, required=True)
    pr.add_argument("--half-field-mm", type=float, required=True)
    pr.add_argument("--ra-deg", type=float, default=0.0)
    pr.add_argument("--dec-deg", type=float, required=True)
    pr.add_argument("--swing-deg", type=float, default=0.0)
    pr.add_argument("--m0-um", type=float, required=True)
    pr.add_argument("--json", action="store_true")
    so = sub.add_parser("solve", help="identify and solve a real image with no scene (lost-in-space + least squares)")
    so.add_argument("image", nargs="+", help="an image; or several, folders or glob patterns: a batch, one table")
    so.add_argument("--fov-deg", type=float, required=True, help="horizontal field of view")
    so.add_argument("--out", default=None, help="folder for stars.csv and solution.json (default: print only); for "
                    "a batch (required) solutions.parquet and solutions.csv")
    so.add_argument("--workers", type=int, default=2, help="a batch's local Dask worker processes (1: in this process)")
    so.add_argument("--scheduler", default=None, help="a batch's Dask scheduler address instead of a local cluster")
    so.add_argument("--epoch-utc", default="2020-01-01T00:00:00", help="epoch of the catalogue places")
    so.add_argument("--psf-sigma-px", type=float, default=1.5)
    so.add_argument("--no-distortion", action="store_true", help="do not fit radial distortion")
    ct = sub.add_parser("centroid-test", help="centroiding accuracy against the Cramer-Rao bound")
    ct.add_argument("--sigma-px", default="0.5,1.0", help="comma-separated PSF sigmas (px)")
    ct.add_argument("--snr", default="10,50,300", help="comma-separated SNRs")
    ct.add_argument("--estimators", default="gaussian-fit,windowed,moments")
    ct.add_argument("--stars", type=int, default=256, help="spots per cell")
    ct.add_argument("--background-e", type=float, default=100.0)
    ct.add_argument("--read-noise-e", type=float, default=5.0)
    ct.add_argument("--gain-e-per-adu", type=float, default=1.0)
    ct.add_argument("--seed", type=int, default=0)
    ct.add_argument("--out", required=True)
    cp = sub.add_parser("campaign", help="Monte Carlo campaign on Dask (resumable): trials.parquet, campaign.json")
    cp.add_argument("scene"); cp.add_argument("--trials", type=int, required=True); cp.add_argument("--out", required=True)
    cp.add_argument("--sweep", action="append", default=[], metavar="TABLE.KEY=V1,V2,...")
    cp.add_argument("--scheduler", default=None, help="a Dask scheduler address (default: a local cluster)")
    cp.add_argument("--mode", choices=("frames", "windows"), default="frames",
                    help="frames: whole images (detection and identification included); windows: star windows only")
    cp.add_argument("--batch-size", type=int, default=20)
    cp.add_argument("--workers", type=int, default=None, help="local cluster size (default: 2)")
    cp.add_argument("--budget", default=None, metavar="DIR",
                    help="a `stellarframe budget` output folder: its chart joins the campaign report")
    scene_opts(cp)
    bg = sub.add_parser("budget", help="GOPSS Table 3-3 by simulation: budget.json, spacing.json, report.html")
    bg.add_argument("scene"); bg.add_argument("--out", required=True)
    bg.add_argument("--trials", type=int, default=20, help="Monte Carlo trials per source (default 20)")
    bg.add_argument("--mensuration-trials", type=int, default=3, help="trials with rendered targets (default 3)")
    bg.add_argument("--calibration-points", type=int, default=200)
    bg.add_argument("--calibration-sigma-um", type=float, default=1.0)
    bg.add_argument("--comparator-sigma-um", type=float, default=0.2)
    bg.add_argument("--no-spacing", action="store_true", help="skip the reseau spacing study")
    scene_opts(bg)
    tg = sub.add_parser("triangulate", help="GOPSS combined adjustment of terrain frames: solution.json, landmarks.csv")
    tg.add_argument("scene"); tg.add_argument("--out", required=True)
    tg.add_argument("--trials", type=int, default=None, help="Monte Carlo trials (default: adjustment.trials)")
    scene_opts(tg)
    mi = sub.add_parser("mission", help="the GOPSS system from pixels: terrain and stellar frames rendered, measured and "
                                        "adjusted together: solution.json, landmarks.csv, report.html")
    mi.add_argument("scene"); mi.add_argument("--out", required=True)
    mi.add_argument("--trials", type=int, default=None, help="Monte Carlo trials (resumable): trials.parquet, "
                                                            "campaign.json")
    mi.add_argument("--workers", type=int, default=None, help="local Dask worker processes (default 2)")
    mi.add_argument("--scheduler", default=None, help="a Dask scheduler address instead of a local cluster")
    scene_opts(mi)
    rs = sub.add_parser("reseau", help="find and measure the reseau crosses of a scan: reseau.csv, reseau.json")
    rs.add_argument("image", help="a scan (TIFF, PNG, FITS) or a rendered frame.zarr")
    rs.add_argument("--rows", type=int, required=True, help="cross rows (along v)")
    rs.add_argument("--cols", type=int, required=True, help="cross columns (along u)")
    rs.add_argument("--pitch-px", type=float, required=True, help="approximate cross spacing, px")
    rs.add_argument("--arm-px", type=float, default=None, help="arm length from the centre (default: estimated)")
    rs.add_argument("--line-px", type=float, default=None, help="line width (default: estimated)")
    rs.add_argument("--out", default=None, help="folder for reseau.csv and reseau.json (default: print only)")
    return p


def main(argv: list[str] | None = None) -> int:
    from stellarframe.scenes.errors import StellarframeInputError

    parser = build_parser()
    args = parser.parse_args(argv)
    from . import commands

    try:
        return getattr(commands, "cmd_" + args.command.replace("-", "_"))(args)
    except StellarframeInputError as exc:
        print(f"stellarframe: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("stellarframe: interrupted; nothing was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
