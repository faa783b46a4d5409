"""The command line's memory policy: freed memory is kept for reuse, not handed back to the OS at once.

record and analyze allocate and free about a mebibyte per chunk, hundreds of times a second, on
several threads. glibc's malloc hands freed memory at the top of a heap back to the OS once more
than a few MiB are free (its trim threshold follows the mmap threshold, 128 KiB to 32 MiB), so the
next chunk's buffers fault their pages in again. A page fault is not free: touching fresh memory
is much slower than touching memory already touched, and a long record takes tens of thousands of
faults; with :func:`keep_freed_memory` it takes a few hundred (the figures: docs/performance.md
§Memory; ``benchmarks/bench_record.py`` and ``benchmarks/bench_analyze.py`` apply it as the
command line does).

Freed memory stays with the process up to :data:`TRIM_THRESHOLD_BYTES` (64 MiB) per heap, which
keeps the peak memory of a 10⁸-slot record or analyze flat (their buffers are a few chunks and a
few blocks). Outside glibc (macOS, musl) nothing changes.
"""

from __future__ import annotations

import ctypes
import sys

#: Blocks up to this size come from malloc's heaps (its largest automatic mmap threshold).
MMAP_THRESHOLD_BYTES = 32 << 20
#: Free memory a heap keeps before malloc gives it back to the OS.
TRIM_THRESHOLD_BYTES = 64 << 20

_M_TRIM_THRESHOLD = -1  # glibc's malloc.h
_M_MMAP_THRESHOLD = -3


def keep_freed_memory() -> bool:
    """Set glibc malloc's mmap and trim thresholds (the module docstring says why); whether it did."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
    )


__all__ = ["MMAP_THRESHOLD_BYTES", "TRIM_THRESHOLD_BYTES", "keep_freed_memory"]
