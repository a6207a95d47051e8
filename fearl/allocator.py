"""glibc's heap thresholds for numpy's large temporaries (:func:`tune_malloc`).

The bounds and the search allocate and free many numpy temporaries of 1-30 MB
(a coefficient tensor of ``boxes x rows x inputs`` floats per layer). glibc's
default thresholds are dynamic: an allocation above ``M_MMAP_THRESHOLD`` gets
fresh pages from ``mmap``, and free space above ``M_TRIM_THRESHOLD`` at the top
of the heap goes back to the OS. Both thresholds start at 128 KB and grow only
with what a process has already freed, so a fresh process (every ``fearl``
command, every forked or spawned worker) keeps returning memory and
page-faulting it back in. Measured on a 2 + 8-input 2x32 query of
``benchmarks/bench_fearl_hard.py`` (``exact``'s search alone, each run in a new
process): 5.7-6.6 s by default, 3.2-3.8 s with the thresholds fixed at 32 MB
(mmap) and 1 GB (trim), the same 140,673 nodes.

The price is memory: up to 1 GB that the process freed stays mapped until it
exits (its peak, not more). ``FEARL_MALLOC_TUNE=0`` turns it off; so does any
``MALLOC_*`` variable of glibc's own in the environment (the user's choice wins).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

__all__ = ["tune_malloc", "MMAP_THRESHOLD", "TRIM_THRESHOLD"]

MMAP_THRESHOLD = 32 << 20  #: bytes; glibc's largest allowed value on 64-bit systems
TRIM_THRESHOLD = 1 << 30  #: bytes of free heap top kept mapped

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameter numbers (malloc.h)
_DONE: list = []


def tune_malloc() -> bool:
    """Fix glibc's mmap and trim thresholds for this process (once); ``True`` if they are set.

    A no-op (``False``) off Linux/glibc, with ``FEARL_MALLOC_TUNE=0``, or when the
    environment already sets a ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_``.
    Called by the ``fearl`` CLI, by local and Ray workers and by the benchmarks;
    library users may call it themselves. Results never depend on it, only speed
    and retained memory.
    """
    if _DONE:
        return _DONE[0]
    ok = False
    if (sys.platform.startswith("linux") and os.environ.get("FEARL_MALLOC_TUNE", "1") != "0"
            and not any(k in os.environ for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_"))):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            mallopt = libc.mallopt
        except (OSError, AttributeError):  # not glibc (musl has no mallopt thresholds)
            mallopt = None
        if mallopt is not None:
            mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
            ok = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    _DONE.append(ok)
    return ok
