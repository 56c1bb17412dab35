"""The local Dask cluster's workers (pipeline/scheduling.py): their allocator keeps the memory a trial frees,
OpenCV runs one thread in each, and the detector's thread pool follows OMP_NUM_THREADS."""

import pytest

from stellarframe.pipeline.scheduling import WORKER_MALLOC_ENV, dask_client
from stellarframe.render.detector import thread_budget

pytestmark = [pytest.mark.slow]

#: a 4096^2 float64 frame is 32768 pages of 4 KiB; five made and freed in a row fault in 163840 pages when
#: each is a fresh mapping; with the heap kept, the first one's pages serve the rest (a tenth is generous)
FRAME_PAGES = 4096 * 4096 * 8 // 4096
KEPT_FAULTS_MAX = FRAME_PAGES * 5 // 10


def _probe():
    import os
    import resource

    import cv2
    import numpy as np

    a = np.ones((4096, 4096))  # the first frame's pages are faulted in once
    del a
    r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(5):
        a = np.ones((4096, 4096))
        del a
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0
    return {"env": {k: os.environ.get(k) for k, _ in WORKER_MALLOC_ENV}, "opencv_threads": cv2.getNumThreads(),
            "omp": os.environ.get("OMP_NUM_THREADS"), "faults": faults}


def test_local_workers_keep_freed_frames_and_run_single_threaded():
    client, cluster = dask_client(None, 1)
    try:
        # submitted as a task: tasks run on the worker's thread, where the arena matters
        r = client.submit(_probe, pure=False).result()
    finally:
        client.close()
        cluster.close()
    assert r["env"] == dict(WORKER_MALLOC_ENV)
    assert r["opencv_threads"] == 1 and r["omp"] == "1"
    assert r["faults"] <= KEPT_FAULTS_MAX, r


def test_the_detector_threads_follow_omp_num_threads(monkeypatch):
    import os

    cores = len(os.sched_getaffinity(0))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert thread_budget() == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "64")
    assert thread_budget() == cores
    monkeypatch.setenv("OMP_NUM_THREADS", "not a number")
    assert thread_budget() == cores
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert thread_budget() == cores
