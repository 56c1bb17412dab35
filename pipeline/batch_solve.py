"""``stellarframe solve`` over many images: one table, in parallel on Dask.

The images (several paths, folders, glob patterns) are solved by :func:`~.solve.solve_image` in chunks, one
chunk a task, on a local Dask cluster or a scheduler; each worker loads the lost-in-space database once per
chunk. Every image gets one row (:data:`COLUMNS`): the solution and its sigmas, or, where it does not solve,
``ok = false`` and the reason; the batch goes on. The rows keep the order of the input and are written
atomically as ``solutions.parquet`` and ``solutions.csv`` with ``provenance.json``.
"""

from __future__ import annotations

import glob
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stellarframe.scenes.errors import StellarframeInputError

__all__ = ["COLUMNS", "IMAGE_SUFFIXES", "SolveOptions", "expand_images", "solve_row", "solve_batch"]

#: the files a folder contributes (FITS, PNG, JPEG, TIFF; measure/image_io.py reads them)
IMAGE_SUFFIXES = (".fits", ".fit", ".fts", ".png", ".jpg", ".jpeg", ".tif", ".tiff")
#: one row per image: units in the names; NaN where the image did not solve
COLUMNS = ("file", "ok", "reason", "ra_deg", "dec_deg", "roll_deg", "fov_h_deg", "sigma_boresight_arcsec",
           "sigma_ra_cosdec_arcsec", "sigma_dec_arcsec", "sigma_swing_arcsec", "stars", "residual_rms_px", "m0",
           "chi2", "redundancy", "chi2_pvalue", "plate_model_rejected", "time_s")
#: chunks per worker: enough to balance uneven images, few enough that each database load serves many
CHUNKS_PER_WORKER = 4


@dataclass(frozen=True)
class SolveOptions:
    """What every image of a batch is solved with (the ``solve`` command's options)."""

    fov_deg: float
    epoch_utc: str
    psf_sigma_px: float
    fit_k1: bool


def expand_images(specs: list[str]) -> list[Path]:
    """Paths, folders (their image files, sorted by name) and glob patterns -> image files, in the order given,
    each once. A spec that names nothing raises :class:`StellarframeInputError` naming it."""
    out: list[Path] = []
    for spec in specs:
        p = Path(spec)
        if any(ch in spec for ch in "*?["):
            found = [Path(x) for x in sorted(glob.glob(spec, recursive=True)) if Path(x).is_file()]
            what = "the pattern matches no file"
        elif p.is_dir():
            found = sorted(x for x in p.iterdir() if x.is_file() and x.suffix.lower() in IMAGE_SUFFIXES)
            what = "the folder holds no image (" + ", ".join(IMAGE_SUFFIXES) + ")"
        elif p.is_file():
            found, what = [p], ""
        else:
            raise StellarframeInputError(f"{spec}: no such file or folder")
        if not found:
            raise StellarframeInputError(f"{spec}: {what}")
        out += found
    seen: set[Path] = set()
    return [x for x in out if not (x.resolve() in seen or seen.add(x.resolve()))]


def _failed(path: Path, reason: str, t0: float) -> dict:
    row = {k: math.nan for k in COLUMNS}
    row.update(file=str(path), ok=False, reason=reason[:500], stars=0, redundancy=0, plate_model_rejected=False,
               time_s=time.perf_counter() - t0)
    return row


def solve_row(path: Path, opts: SolveOptions, db, catalogue=None, threads=None) -> dict:
    """One image's row (:data:`COLUMNS`). An image that cannot be read or solved (the chain's own errors, a
    singular adjustment, an unreadable file) is a row with ``ok = false`` and the reason. ``threads``: the kernels'
    (measure/kernel_threads.py)."""
    from .solve import solve_image

    t0 = time.perf_counter()
    try:
        rec, _ = solve_image(path, opts.fov_deg, epoch_utc=opts.epoch_utc, psf_sigma_px=opts.psf_sigma_px,
                             fit_k1=opts.fit_k1, db=db, catalogue=catalogue, threads=threads)
    except (StellarframeInputError, OSError, np.linalg.LinAlgError) as exc:
        return _failed(path, f"{type(exc).__name__}: {exc}", t0)
    s, pm = rec["sigma_arcsec"], rec["plate_model"]
    return {"file": str(path), "ok": True, "reason": "", "ra_deg": rec["ra_deg"], "dec_deg": rec["dec_deg"],
            "roll_deg": rec["roll_deg"], "fov_h_deg": rec["fov_h_deg"], "sigma_boresight_arcsec": s["boresight"],
            "sigma_ra_cosdec_arcsec": s["ra_cosdec"], "sigma_dec_arcsec": s["dec"], "sigma_swing_arcsec": s["swing"],
            "stars": int(rec["n_stars"]), "residual_rms_px": rec["residual_rms_px"], "m0": rec["m0"],
            "chi2": pm["chi2"], "redundancy": int(pm["redundancy"]), "chi2_pvalue": pm["pvalue"],
            "plate_model_rejected": bool(pm["rejected"]), "time_s": time.perf_counter() - t0}


def _solve_chunk(paths: list[str], opts: SolveOptions) -> list[dict]:
    from stellarframe.measure.lost_in_space import solver_database
    from stellarframe.scenes.catalog import load_hipparcos

    from .allocator import retain_freed_buffers

    retain_freed_buffers()  # a Dask worker solves frame after frame, as the solve command's own process does
    db, catalogue = solver_database(), load_hipparcos()
    return [solve_row(Path(p), opts, db, catalogue) for p in paths]


def solve_batch(paths: list[Path], opts: SolveOptions, *, workers: int = 2, scheduler: str | None = None) -> list[dict]:
    """Every image's row, in the order of ``paths``: in this process for one worker and no scheduler, else in
    chunks on Dask; a progress bar on a terminal."""
    from .scheduling import progress_bar, run_on_dask

    names = [str(p) for p in paths]
    if workers == 1 and scheduler is None:
        from stellarframe.measure.kernel_threads import kernel_threads
        from stellarframe.measure.lost_in_space import solver_database
        from stellarframe.scenes.catalog import load_hipparcos

        db, catalogue = solver_database(), load_hipparcos()
        rows = []
        # one process for the whole batch: its cores run each image's kernels (with Dask, the workers are the
        # parallelism and each runs its kernels in one thread)
        with kernel_threads() as threads:
            for k, p in enumerate(paths):
                rows.append(solve_row(p, opts, db, catalogue, threads))
                progress_bar(k + 1, len(paths), "images")
        return rows
    n_chunks = max(1, min(len(names), workers * CHUNKS_PER_WORKER))
    chunks = [list(c) for c in np.array_split(np.array(names, dtype=object), n_chunks) if len(c)]
    by_file: dict[str, dict] = {}

    def on_result(_k, rows):
        for r in rows:
            by_file[r["file"]] = r
        progress_bar(len(by_file), len(names), "images")

    run_on_dask(scheduler, workers, lambda client, _: {client.submit(_solve_chunk, c, opts, pure=False): k
                                                        for k, c in enumerate(chunks)}, on_result)
    return [by_file[n] for n in names]
