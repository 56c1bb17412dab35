"""The process's C allocator told to keep frame-sized buffers it has freed, for a process that solves frame after
frame.

glibc's ``malloc`` serves a request above its mmap threshold from a mapping of its own and unmaps it when it is
freed, and it gives the heap's free top back to the kernel above its trim threshold; both thresholds start at
128 KiB and grow only as far as the largest block freed so far. A 1.2 Mpx float32 map is 4.8 MB, and a detection
makes about eight such temporaries (docs/star-path.md "Solve speed"). Each came back from the kernel as new pages,
every page faulting in on its first touch and zero-filled: ``detect_stars`` on test_5mp_g100_e50ms.jpg took 16.2
ms median, and 12.3 ms with the thresholds below, with the same peaks. No Python library sets these; glibc's own
``mallopt`` is called through :mod:`ctypes`.

This is process-wide state, so it is set by the process's owner (the ``solve`` command, a batch's Dask task, the
solve benchmark), never on import. The cost is memory the process keeps after its peak: up to
:data:`TRIM_THRESHOLD_BYTES` of freed heap stays mapped for the next frame, which reuses it. Campaigns do not set
it: their 4096^2 frames (67 MB) are above any mmap threshold glibc accepts, and their workers' peak memory is a
target of its own (docs/targets.md).
"""

from __future__ import annotations

import ctypes
import ctypes.util

__all__ = ["retain_freed_buffers", "MMAP_THRESHOLD_BYTES", "TRIM_THRESHOLD_BYTES"]

#: glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: requests up to this size come from the heap and go back to it when freed: glibc's largest accepted value on a
#: 64-bit system (HEAP_MAX_SIZE / 2), above a 1.2-8 Mpx frame's float32 maps
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
#: the heap's free top is kept up to this size: a detection's temporaries of a frame up to ~8 Mpx together
TRIM_THRESHOLD_BYTES = 256 * 1024 * 1024


def retain_freed_buffers() -> bool:
    """Set glibc's mmap and trim thresholds (:data:`MMAP_THRESHOLD_BYTES`, :data:`TRIM_THRESHOLD_BYTES`) for this
    process. Returns True where they were set, False where the C library is not glibc (nothing is changed there).
    Calling it again sets the same values."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt, _ = libc.mallopt, libc.gnu_get_libc_version  # the second: glibc's, not another C library's
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD,
                                                                                   TRIM_THRESHOLD_BYTES))
