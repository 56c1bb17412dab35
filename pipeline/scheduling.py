"""Where work runs: a Dask client (a local cluster of processes or any scheduler) and a progress bar.

Campaigns, tiled terrain renders and budgets share these; nothing here knows what is computed.
"""

from __future__ import annotations

import sys

from stellarframe.scenes.errors import StellarframeInputError

__all__ = ["dask_client", "progress_bar", "run_on_dask", "WORKER_MALLOC_ENV", "single_threaded_opencv", "peak_rss_mb"]

#: glibc's allocator in the local cluster's workers: keep what a trial frees for the next. Dask's own worker
#: default (MALLOC_TRIM_THRESHOLD_ = 65536, the ``distributed.nanny.pre-spawn-environ`` setting) hands freed
#: memory back at once and, being set, switches off glibc's dynamic mmap threshold: every array above 128 KiB
#: is a fresh mapping, faulted in page by page, and a whole 4096^2 frame's trial makes hundreds (on the 2-core
#: VM of docs/targets.md a page fault cost ~57 us). Measured there (scenes/qian-stellar.toml, whole frames,
#: 2 workers; campaign.json's time_trial_s_median and worker_peak_rss_mb_max): Dask's default 2.1 s a trial at
#: 632 MB (8 trials); glibc's own defaults 1.08 s at 736 MB (400 trials, 1.71 trials/s); the heap kept (mmap
#: off, trimming only above 4 GiB, one arena: a task runs on a worker thread, whose own arena could not hold a
#: 67 MB block without mmap) 0.83 s (400 trials, 2.22 trials/s) at 847 MB; since a trial's frame is freed before the
#: next trial starts (pipeline/campaign.py ``run_batch``) the same 400 trials peak at 562 MB per worker, and since no
#: stage makes a frame-sized float64 temporary (render/psf.py ``add_to_pixels``, the float32 frame, measure/detect.py's
#: one map at a time) at 454 MB (400 trials, 2.38 trials/s beside another campaign on one core).
WORKER_MALLOC_ENV = (("MALLOC_MMAP_MAX_", "0"), ("MALLOC_TRIM_THRESHOLD_", str(4 * 2**30)), ("MALLOC_ARENA_MAX", "1"))


def dask_client(scheduler: str | None, workers: int):
    """``(client, cluster)``: a client of the scheduler at ``scheduler`` (cluster None), or of a new
    local cluster of ``workers`` single-threaded processes (close both when done)."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler:
        if "://" not in scheduler and ":" not in scheduler:
            raise StellarframeInputError(f"--scheduler {scheduler!r}: expected an address such as tcp://host:8786")
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise StellarframeInputError(f"--scheduler {scheduler}: cannot reach a Dask scheduler ({exc})") from None
    # dashboard on a free port: a fixed 8787 collides with any other cluster on the machine
    # the allocator's settings must be in the environment the worker process starts with (glibc reads them
    # once, at start): Dask's pre-spawn environment, not the ``env`` it sets inside the running worker
    import dask

    spawn_env = {**dask.config.get("distributed.nanny.pre-spawn-environ", {}), **dict(WORKER_MALLOC_ENV)}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": spawn_env}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
    client = Client(cluster)
    client.register_plugin(single_threaded_opencv())
    return client, cluster


def single_threaded_opencv():
    """A Dask worker plugin: OpenCV's own thread pool at one thread in each single-threaded worker process (the
    workers are one per core; OpenCV would start one thread per core in each, and on 2 workers x 2 threads the
    context switches rose 5x). Dask's ``OMP_NUM_THREADS = 1`` does the same for BLAS; OpenCV's pip wheels do
    not read it. (The class is made here because ``distributed`` is imported only where a cluster is.)"""
    from distributed import WorkerPlugin

    class SingleThreadedOpenCV(WorkerPlugin):
        name = "stellarframe-opencv-threads"

        def setup(self, worker) -> None:
            import cv2

            cv2.setNumThreads(1)

    return SingleThreadedOpenCV()


def peak_rss_mb() -> float:
    """This process's peak resident memory so far (MB): a campaign trial's row and a rendered tile's timings
    record their worker's, so that a run states what a worker needs (Linux reports ru_maxrss in KiB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def progress_bar(done: int, total: int, what: str = "trials") -> None:
    """A one-line bar on stderr, only on a terminal (quiet in CI and pipes)."""
    if sys.stderr.isatty():
        w = 40
        k = int(w * done / max(total, 1))
        print(f"\r[{'#' * k}{'.' * (w - k)}] {done}/{total} {what}", end="" if done < total else "\n",
              file=sys.stderr, flush=True)


def run_on_dask(scheduler: str | None, workers: int, submit, on_result, *, prepare=None) -> None:
    """Run tasks on a scheduler or a new local cluster (:func:`dask_client`) and hand each result over as it
    completes; the client and cluster are closed however it ends.

    Parameters
    ----------
    submit : callable
        ``(client, prepared) -> {future: tag}``: the tasks.
    on_result : callable
        ``(tag, result)``, in completion order (write a batch, advance a progress bar).
    prepare : callable, optional
        ``client -> prepared``: what must wait for a working connection (a manifest written, data scattered), so
        that a scheduler that cannot be reached leaves nothing behind.
    """
    from distributed import as_completed

    client, cluster = dask_client(scheduler, workers)
    try:
        prepared = prepare(client) if prepare is not None else None
        futs = submit(client, prepared)
        for fut in as_completed(futs):
            on_result(futs[fut], fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
