"""Threads for the compiled kernels' independent parts: the stars of a centroid fit, the rows of a map, the boxes of
a mesh.

The kernels (docs/architecture.md "Compiled kernels") release the GIL (Numba's ``nogil``), and NumPy's partition
does too, so a kernel cut into parts runs them on several cores from plain Python threads. Numba's own ``parallel``
needs a threading layer, and its default one (workqueue) is not safe for concurrent callers, which a Dask worker
with several threads is; a pool the caller owns is safe for any caller and costs ~25 us a part. Every part writes
its own rows of the output, so the result is the serial one to the bit, whatever the number of threads
(tests/measure/test_kernel_threads.py).

The threads belong to whoever owns the process's cores: the ``solve`` command opens them for its images
(:func:`kernel_threads`); a campaign's or a batch's Dask workers are their parallelism and run each kernel in one
part (``threads`` None).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass
from typing import TypeVar

__all__ = ["KernelThreads", "kernel_threads", "part_range", "run_parts", "usable_cores"]

T = TypeVar("T")

#: the threads :func:`kernel_threads` opens by default at most: a part costs ~25 us to hand to the pool and back (this
#: machine, a thread idle), and a 1.2 Mpx frame's kernels take 0.5-2 ms each, so past a few parts each more costs
#: nearly what it saves (a bound chosen from that arithmetic; measured only on 2 cores)
MAX_DEFAULT_THREADS = 8


@dataclass(frozen=True)
class KernelThreads:
    """A pool of threads and the number of parts each kernel is cut into (the pool's threads)."""

    pool: Executor
    parts: int


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def kernel_threads(n: int | None = None) -> Iterator[KernelThreads | None]:
    """``n`` threads (default: :func:`usable_cores`, at most :data:`MAX_DEFAULT_THREADS`) for the kernels, shut down
    on leaving; None for one thread."""
    n = min(usable_cores(), MAX_DEFAULT_THREADS) if n is None else int(n)
    if n <= 1:
        yield None
        return
    with ThreadPoolExecutor(max_workers=n, thread_name_prefix="stellarframe-kernel") as pool:
        yield KernelThreads(pool, n)


def run_parts(threads: KernelThreads | None, work: Callable[[int, int], T], items: int,
              min_items_per_part: int = 1) -> list[T]:
    """``work(k, parts)`` for each part k of ``parts``, in part order: part 0 in this thread, the others on the pool.

    ``items`` is the size of what is cut (stars, rows, boxes): it is cut into at most ``items //
    min_items_per_part`` parts, so that a small input is not handed to threads that would cost more than its work."""
    parts = 1 if threads is None else max(1, min(threads.parts, items // max(1, min_items_per_part)))
    if parts == 1 or threads is None:
        return [work(0, 1)]
    futures = [threads.pool.submit(work, k, parts) for k in range(1, parts)]
    first = work(0, parts)
    return [first] + [f.result() for f in futures]


def part_range(k: int, parts: int, items: int) -> tuple[int, int]:
    """Part ``k`` of ``parts`` of ``items`` contiguous items, as [lo, hi): the sizes differ by one at most."""
    return k * items // parts, (k + 1) * items // parts
