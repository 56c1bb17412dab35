"""Where work runs: a Dask client (a local cluster of processes or any scheduler) and a progress bar.

Campaigns, tiled terrain renders and budgets share these; nothing here knows what is computed.
"""

from __future__ import annotations

import sys

from stellarframe.scenes.errors import StellarframeInputError

__all__ = ["dask_client", "progress_bar"]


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
