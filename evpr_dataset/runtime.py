"""Process-wide settings of the ``evpr-dataset`` command for streaming work.

Two settings, both about CPU time that does no work:

* :data:`PROCESS_ENV`: environment defaults read by libraries when they load, so set
  before numpy is imported.  numpy's OpenBLAS starts its threads spinning (about 0.1
  CPU-second per process on a laptop); a short spin lets them sleep instead.  Matrix
  products still run on all cores.
* :func:`tune_for_streaming`: keep freed memory in the process (glibc's allocator, Linux).

The streaming commands allocate and free a few buffers of about a megabyte per chunk
(decompressed chunks, event columns, packed packets), on several threads.  With glibc's
defaults each freed buffer above a sliding threshold goes back to the kernel, and the next
one is faulted in again page by page: in cleaning that kernel work was 15–20 % of the
CPU time (about 2 GB of pages faulted in per 100 M events).  :func:`tune_for_streaming` asks
glibc to serve blocks up to :data:`MMAP_THRESHOLD` from its heaps and to return memory
only beyond :data:`TRIM_THRESHOLD` of free space at a heap's top.  Memory then stays at
its peak instead of breathing, which for a streaming command is a few tens of
megabytes more, whatever the recording's length.

The ``evpr-dataset`` command applies both at start; library users may call
:func:`tune_for_streaming` too.  It does nothing elsewhere than glibc, or where the
``MALLOC_MMAP_THRESHOLD_`` or ``MALLOC_TRIM_THRESHOLD_`` environment variables already
choose.
"""

from __future__ import annotations

import ctypes
import os
import platform
from collections.abc import Callable

MMAP_THRESHOLD = 32 << 20
"""Blocks up to this size (bytes) come from the heaps, not from fresh mappings."""
TRIM_THRESHOLD = 256 << 20
"""Free bytes at the top of a heap before any goes back to the kernel."""

PROCESS_ENV = {"OPENBLAS_THREAD_TIMEOUT": "4"}
"""Environment defaults (a user's own values win): OpenBLAS threads spin 2^4 cycles."""

_M_TRIM_THRESHOLD = -1  # mallopt parameters of <malloc.h>
_M_MMAP_THRESHOLD = -3
_ENV = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")
_tuned = False


def tune_for_streaming(*, force: bool = False) -> bool:
    """Set glibc's mmap and trim thresholds for streaming work; return whether it did.

    Safe to call more than once and from any thread (it only sets two numbers).
    ``force`` sets them even where ``MALLOC_*_`` variables are set (for a process whose
    launcher, not its user, chose them: a Dask worker).
    """
    global _tuned
    if _tuned:
        return True
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    if not force and any(name in os.environ for name in _ENV):
        return False  # the user chose
    mallopt = _mallopt()
    if mallopt is None:
        return False
    _tuned = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    return _tuned


def _mallopt() -> Callable[[int, int], int] | None:
    """Glibc's ``mallopt(param, value)``, or None where the C library has none."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return None
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return mallopt
