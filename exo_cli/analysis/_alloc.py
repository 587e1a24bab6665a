"""Keep freed memory in the process while many trial files are analysed (glibc only).

Measured on a 2-core machine with 100 trial files of 82 000 samples: glibc returns the freed
~650 kB numpy arrays to the kernel after every file (heap trimming, mmap'd chunks) and faults
fresh pages back in for the next one, which doubled the analysis time (8.4 against 16-17 ms per
file). Raising the trim and mmap thresholds, as ``MALLOC_TRIM_THRESHOLD_`` etc. would at start-up,
removes that. The cost: up to :data:`TRIM_BYTES` of freed heap stays with the process instead of
going back to the OS. Set ``EXO_NO_MALLOC_TUNING=1`` to leave the allocator alone.
"""

from __future__ import annotations

import os
import sys

#: keep up to this much free memory at the top of the heap before returning it (M_TRIM_THRESHOLD)
TRIM_BYTES = 64 << 20
#: blocks up to this size come from the heap, not fresh mmap'd pages (M_MMAP_THRESHOLD)
MMAP_BYTES = 16 << 20
#: extra heap grown at once (M_TOP_PAD)
TOP_PAD_BYTES = 16 << 20

_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3

_done = False


def tune_allocator() -> bool:
    """Apply the thresholds once per process; True when glibc accepted them."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux") or os.environ.get("EXO_NO_MALLOC_TUNING"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        ok = (
            libc.mallopt(_M_MMAP_THRESHOLD, MMAP_BYTES) == 1
            and libc.mallopt(_M_TRIM_THRESHOLD, TRIM_BYTES) == 1
            and libc.mallopt(_M_TOP_PAD, TOP_PAD_BYTES) == 1
        )
    except (OSError, AttributeError):  # not glibc (musl, macOS): nothing to tune
        return False
    _done = bool(ok)
    return _done
