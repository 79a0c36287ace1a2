"""glibc's malloc set to keep freed tensor memory in the process instead of handing it back to the kernel.

A CPU training step allocates and frees the same activation and gradient buffers (megabytes each) every step.
With glibc's defaults, blocks above the mmap threshold get their own ``mmap`` and the top of the heap is trimmed
when more than the trim threshold is free, so the next step faults the same pages in again, zero-filled by the
kernel: minor page faults and system time on every step. :func:`keep_freed_memory` raises both thresholds
(``mallopt``, the knobs of ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` / ``MALLOC_TOP_PAD_``;
PyTorch's CPU performance guide suggests jemalloc or tcmalloc for the same reason, which need an ``LD_PRELOAD``),
so the heap grows to the step's peak once and stays there. It changes where memory comes from, never a value.

Measured (README, Speed): ``python -m psvh.bench --quick --training-only`` on a 2-core AMD EPYC, interleaved runs.
Nothing is done off glibc (macOS, musl), when the user set any ``MALLOC_*_`` variable (theirs wins), or with
``PSVH_MALLOC=glibc`` (glibc's defaults, e.g. to measure the difference).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import sys

log = logging.getLogger(__name__)

# mallopt parameter numbers (glibc's malloc.h)
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
MMAP_THRESHOLD = 32 * 2**20  # glibc's upper bound for it on 64-bit (HEAP_MAX_SIZE / 2); larger blocks still mmap
TRIM_THRESHOLD = 2**31 - 1  # trim the heap top only above 2 GiB free (mallopt takes an int)
TOP_PAD = 256 * 2**20  # grow the heap in 256 MiB steps (address space; pages are touched only when used)
_USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_", "MALLOC_ARENA_MAX")


def keep_freed_memory() -> bool:
    """Set glibc's mmap threshold, trim threshold and top pad (module docstring) for this process, from now on.
    Returns whether they were set (False off glibc, with ``PSVH_MALLOC=glibc`` or a ``MALLOC_*_`` variable)."""
    if (not sys.platform.startswith("linux") or os.environ.get("PSVH_MALLOC") == "glibc"
            or any(name in os.environ for name in _USER_SETTINGS)):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = all(mallopt(param, value) == 1 for param, value in (
        (M_MMAP_THRESHOLD, MMAP_THRESHOLD), (M_TRIM_THRESHOLD, TRIM_THRESHOLD), (M_TOP_PAD, TOP_PAD)))
    if not ok:
        log.debug("mallopt refused a setting; glibc's defaults stay for the rest")
    return ok
