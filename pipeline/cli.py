"""The ``stellarframe`` command line (docs/conventions.md "Public interface"). Parsing only: the work is in
:mod:`.commands`. Exit codes: 0 ok, 2 bad input (one line on stderr naming file/table/key), 3 a resumable run
that did not finish (one line; rerun to resume), 4 a Monte Carlo campaign finished and wrote its results but
one of its statistical tests failed (``campaign``, ``mission --trials``: the failed tests are printed and in
campaign.json), 1 a bug.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import warnings

__all__ = ["main", "build_parser"]



def finite_float(text: str) -> float:
    """A float option's value: a finite number (``inf`` and ``nan`` pass a ``> 0`` check, so they stop here)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's default prints usage too)
        self.exit(2, f"stellarframe: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="stellarframe", description="Simulate and measure stellar and terrain camera images.",
                epilog="exit codes: 0 ok; 2 bad input; 3 a resumable run not finished (rerun to resume); 4 a campaign "
                       "finished with a failed statistical test; 1 a bug")
    from stellarframe import __version__

    p.add_argument("--version", action="version", version=f"stellarframe {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")
    add = sub.add_parser

    def command(name: str, help: str, detail: str = ""):
        """A subcommand whose description is its help line (and ``detail``)."""
        return add(name, help=help, description=help[0].upper() + help[1:] + "." + (" " + detail if detail else ""))

    def scene_opts(sp):
        sp.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE",
                        help="override a scene key (TOML value); repeatable")
        sp.add_argument("--seed", type=int, default=None, help="replace scene.seed")

    r = command("render", help="render a scene: image.fits, truth.csv, scene.toml, provenance.json")
    r.add_argument("scene", help="a scene file (TOML; scenes/ holds the bundled ones)")
    r.add_argument("--out", required=True, help="output folder (written atomically: all of it or nothing)")
    scene_opts(r)
    r.add_argument("--scheduler", default=None, help="terrain tiles: a Dask scheduler address (default: a local cluster)")
    r.add_argument("--workers", type=int, default=1,
                   help="terrain tiles: local Dask workers (default 1; 0: in this process, no Dask)")
    m = command("measure", help="detect and centroid the stars of an image: stars.csv, detections.reg, "
                                "identified.reg (DS9)")
    m.add_argument("image", help="the image: FITS, TIFF, PNG or JPEG")
    m.add_argument("--scene", default=None, help="the scene it was taken with (design PSF, detector, measure "
                   "settings); without one, the image's own FITS cards and the options")
    m.add_argument("--out", required=True, help="output folder for stars.csv")
    m.add_argument("--psf-sigma-px", type=finite_float, default=None, help="expected PSF sigma (default: FITS PSFSIGMA or 1.0)")
    m.add_argument("--centroid", default=None,
                   choices=("auto", "gaussian-fit", "epsf-fit", "windowed", "moments", "isophotal", "xwin"),
                   help="the centroid estimator (default: the scene's measure.centroid, else gaussian-fit); "
                        "isophotal: SExtractor's X_IMAGE, xwin: its XWIN_IMAGE, both with its own extraction")
    m.add_argument("--threshold-sigma", type=finite_float, default=None,
                   help="detection threshold in background rms (default: the scene's, else 5; isophotal and "
                        "xwin: SExtractor's isophote in rms per pixel, default 1.5)")
    m.add_argument("--fits-catalogue", action="store_true",
                   help="also stars.fits: a FITS table with SExtractor's column names (X_IMAGE, ERRX2_IMAGE, ...)")
    scene_opts(m)
    a = command("adjust", help="least-squares attitude from DIR/stars.csv: solution.json")
    a.add_argument("dir", help="a folder holding stars.csv (from `stellarframe measure`)")
    a.add_argument("--scene", required=True, help="the scene (camera, epoch, a-priori attitude)")
    scene_opts(a)
    ca = command("calibrate", help="in-flight calibration of f, principal point, k1, k2 from DIR/stars.csv: "
                                          "calibration.json")
    ca.add_argument("dir", help="a folder holding stars.csv (from `stellarframe measure`)")
    ca.add_argument("--scene", required=True, help="the scene (camera, epoch, the pre-flight calibration's sigmas)")
    scene_opts(ca)
    rn = command("run", help="render + measure + adjust + report")
    rn.add_argument("scene", help="a scene file (TOML)")
    rn.add_argument("--out", required=True, help="output folder (written atomically)")
    scene_opts(rn)
    pr = command("precision", help="predicted attitude precision (Qian eqs. 4-9, MoP eq. 7)")
    pr.add_argument("--table", choices=("qian",), default=None,
                    help="print Qian et al.'s table beside our values for every cell (no other option needed)")
    pr.add_argument("--stars", type=int, default=None, help="the number of stars n")
    pr.add_argument("--layout", default=None, help="grid, squares, or a CSV of film coordinates x_mm,y_mm")
    pr.add_argument("--focal-length-mm", type=finite_float, default=None, help="principal distance f (mm)")
    pr.add_argument("--half-field-mm", type=finite_float, default=None, help="half side d of the square format (mm)")
    pr.add_argument("--ra-deg", type=finite_float, default=0.0, help="boresight right ascension alpha0 (deg)")
    pr.add_argument("--dec-deg", type=finite_float, default=None, help="boresight declination delta0 (deg)")
    pr.add_argument("--swing-deg", type=finite_float, default=0.0, help="swing kappa0 (deg)")
    pr.add_argument("--m0-um", type=finite_float, default=None, help="unit-weight error of a film coordinate m0 (um)")
    pr.add_argument("--json", action="store_true", help="print JSON instead of the table")
    so = command("solve", help="identify and solve a real image with no scene (lost-in-space + least squares)")
    so.add_argument("image", nargs="+", help="an image; or several, folders or glob patterns: a batch, one table")
    so.add_argument("--fov-deg", type=finite_float, required=True, help="horizontal field of view")
    so.add_argument("--out", default=None, help="folder for stars.csv and solution.json (default: print only); for "
                    "a batch (required) solutions.parquet and solutions.csv")
    so.add_argument("--workers", type=int, default=2, help="a batch's local Dask worker processes (1: in this process)")
    so.add_argument("--scheduler", default=None, help="a batch's Dask scheduler address instead of a local cluster")
    so.add_argument("--epoch-utc", default="2020-01-01T00:00:00", help="epoch of the catalogue places")
    so.add_argument("--psf-sigma-px", type=finite_float, default=1.5, help="expected PSF sigma (px), the detection "
                    "filter's and the fits' start (default 1.5)")
    so.add_argument("--no-distortion", action="store_true", help="do not fit radial distortion")
    ct = command("centroid-test", help="centroiding accuracy against the Cramer-Rao bound")
    ct.add_argument("--sigma-px", default="0.5,1.0", help="comma-separated PSF sigmas (px)")
    ct.add_argument("--snr", default="10,50,300", help="comma-separated SNRs")
    ct.add_argument("--estimators", default="gaussian-fit,windowed,moments", help="comma-separated centroid "
                    "estimators")
    ct.add_argument("--stars", type=int, default=256, help="spots per cell")
    ct.add_argument("--background-e", type=finite_float, default=100.0, help="sky per pixel (e-)")
    ct.add_argument("--read-noise-e", type=finite_float, default=5.0, help="read noise (e- rms)")
    ct.add_argument("--gain-e-per-adu", type=finite_float, default=1.0, help="gain (e-/ADU)")
    ct.add_argument("--seed", type=int, default=0, help="the noise seed")
    ct.add_argument("--out", required=True, help="output folder (centroid_test.csv, report)")
    cp = command("campaign", help="Monte Carlo campaign on Dask (resumable): trials.parquet, campaign.json")
    cp.add_argument("scene", help="a stellar scene file (TOML)")
    cp.add_argument("--trials", type=int, required=True, help="trials per sweep point")
    cp.add_argument("--out", required=True, help="output folder; a rerun resumes the batches on disk")
    cp.add_argument("--sweep", action="append", default=[], metavar="TABLE.KEY=V1,V2,...",
                    help="a scene key and its values: one campaign point per combination; repeatable")
    cp.add_argument("--scheduler", default=None, help="a Dask scheduler address (default: a local cluster)")
    cp.add_argument("--mode", choices=("frames", "windows"), default="frames",
                    help="frames: whole images (detection and identification included); windows: star windows only")
    cp.add_argument("--batch-size", type=int, default=20, help="trials per Dask task and per batch file")
    cp.add_argument("--workers", type=int, default=None, help="local cluster size (default: 2)")
    cp.add_argument("--budget", default=None, metavar="DIR",
                    help="a `stellarframe budget` output folder: its chart joins the campaign report")
    scene_opts(cp)
    bg = command("budget", help="GOPSS Table 3-3 by simulation: budget.json, spacing.json, report.html")
    bg.add_argument("scene", help="a terrain scene file (TOML)")
    bg.add_argument("--out", required=True, help="output folder")
    bg.add_argument("--trials", type=int, default=20, help="Monte Carlo trials per source (default 20)")
    bg.add_argument("--mensuration-trials", type=int, default=3, help="trials with rendered targets (default 3)")
    bg.add_argument("--calibration-points", type=int, default=200,
                    help="points of the simulated distortion calibration (default 200)")
    bg.add_argument("--calibration-sigma-um", type=finite_float, default=1.0,
                    help="their reading sigma (um, default 1)")
    bg.add_argument("--comparator-sigma-um", type=finite_float, default=0.2,
                    help="the comparator's reading sigma of a target (um, default 0.2)")
    bg.add_argument("--no-spacing", action="store_true", help="skip the reseau spacing study")
    scene_opts(bg)
    tg = command("triangulate", help="GOPSS combined adjustment of terrain frames: solution.json, landmarks.csv")
    tg.add_argument("scene", help="a terrain scene file with [adjustment] (TOML)")
    tg.add_argument("--out", required=True, help="output folder")
    tg.add_argument("--trials", type=int, default=None, help="Monte Carlo trials (default: adjustment.trials)")
    scene_opts(tg)
    mi = command("mission", help="the GOPSS system from pixels: terrain and stellar frames rendered, measured and "
                                        "adjusted together: solution.json, landmarks.csv, report.html")
    mi.add_argument("scene", nargs="?", default=None,
                    help="a terrain scene file with [adjustment] and [mission] (TOML); not with --from-products")
    mi.add_argument("--from-products", default=None, metavar="DIR",
                    help="measure and adjust a products folder (written by --products, or by a team's own chain) "
                         "instead of flying the scene: the scene is the folder's, nothing is rendered and no truth "
                         "is read; solution.json and landmarks.csv without errors, provenance.json")
    mi.add_argument("--out", required=True, help="output folder; with --trials a rerun resumes the batches on disk")
    mi.add_argument("--trials", type=int, default=None, help="Monte Carlo trials (resumable): trials.parquet, "
                                                            "campaign.json")
    mi.add_argument("--workers", type=int, default=None, help="local Dask worker processes (default 2)")
    mi.add_argument("--scheduler", default=None, help="a Dask scheduler address instead of a local cluster")
    mi.add_argument("--products", action="store_true",
                    help="also DIR/products: the measuring stage's inputs (images, windows, the team's knowledge; no "
                         "truth; pipeline/mission_products.py read_products), ~100 MB (~270 MB in-flight)")
    scene_opts(mi)
    rs = command("reseau", help="find and measure the reseau crosses of a scan: reseau.csv, reseau.json")
    rs.add_argument("image", help="a scan (TIFF, PNG, FITS) or a rendered frame.zarr")
    rs.add_argument("--rows", type=int, required=True, help="cross rows (along v)")
    rs.add_argument("--cols", type=int, required=True, help="cross columns (along u)")
    rs.add_argument("--pitch-px", type=finite_float, required=True, help="approximate cross spacing, px")
    rs.add_argument("--arm-px", type=finite_float, default=None, help="arm length from the centre (default: estimated)")
    rs.add_argument("--line-px", type=finite_float, default=None, help="line width (default: estimated)")
    rs.add_argument("--out", default=None, help="folder for reseau.csv and reseau.json (default: print only)")
    return p


def main(argv: list[str] | None = None) -> int:
    from stellarframe.scenes.errors import IncompleteRunError, StellarframeInputError

    parser = build_parser()
    args = parser.parse_args(argv)
    from . import commands

    # SIGTERM unwinds like Ctrl-C, so every staging folder is removed on the way out (pipeline/outputs.py)
    previous = _terminate_as_interrupt()
    # a library's warnings are held until the command's outcome is known: a refusal prints one line
    with warnings.catch_warnings(record=True) as held:  # the filters in force stay as they are
        try:
            code = getattr(commands, "cmd_" + args.command.replace("-", "_"))(args)
        except StellarframeInputError as exc:
            print(f"stellarframe: error: {exc}", file=sys.stderr)
            return 2
        except IncompleteRunError as exc:
            print(f"stellarframe: not finished: {exc}", file=sys.stderr)
            return 3
        except KeyboardInterrupt:
            print("stellarframe: interrupted; nothing was written", file=sys.stderr)
            return 130
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
    for w in held:
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    return code


def _terminate_as_interrupt():
    """Make SIGTERM raise KeyboardInterrupt in the main thread; the previous handler (None off the main
    thread, where signals cannot be set)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None

    def _raise(signum, frame):
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, _raise)


if __name__ == "__main__":
    sys.exit(main())
