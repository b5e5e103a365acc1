"""Keep freed memory in the process, so that the update's large temporaries are not page-faulted anew.

PyTorch's CPU tensors come from ``malloc``. glibc serves blocks above its mmap threshold (128 KiB at
first, adjusted upwards as blocks are freed) with fresh ``mmap`` pages and gives them back on
``free``. Every activation of the Q ensemble in an update (5 heads x 768 rows x 512 at the 5M size:
7.9 MB) is such a block, so each update page-faults tens of megabytes of new zeroed memory: about 13,000
faults per update at the 5M size, some 10 % of its time. Raising the mmap and trim thresholds keeps
those blocks on the heap, where the next update reuses them (about 300 faults per update).

:func:`keep_freed_memory` does this through ``mallopt`` once per process, on Linux with glibc only;
``learn()`` calls it. The cost is that freed memory stays with the process (its RSS does not shrink
after a peak). ``SB3_TDMPC_KEEP_FREED_MEMORY=0`` in the environment turns it off.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

#: ``mallopt`` parameters (glibc's malloc.h)
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
#: glibc's largest mmap threshold on 64-bit systems (DEFAULT_MMAP_THRESHOLD_MAX)
MMAP_THRESHOLD = 32 * 2**20
TRIM_THRESHOLD = 2**30
TOP_PAD = 64 * 2**20

_done = False


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds (once per process); whether they are now raised."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux") or os.environ.get("SB3_TDMPC_KEEP_FREED_MEMORY", "1") == "0":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _done = all(
        mallopt(param, value) == 1
        for param, value in (
            (M_MMAP_THRESHOLD, MMAP_THRESHOLD),
            (M_TRIM_THRESHOLD, TRIM_THRESHOLD),
            (M_TOP_PAD, TOP_PAD),
        )
    )
    return _done
