"""Where work runs: a Dask client (a local cluster of processes or any scheduler) and a progress bar.

Campaigns, tiled terrain renders and budgets share these; nothing here knows what is computed.
"""

from __future__ import annotations

import sys

from stellarframe.scenes.errors import StellarframeInputError

__all__ = ["dask_client", "progress_bar", "run_on_dask"]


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
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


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
