"""Keep freed memory inside the process (glibc), so that CPU updates stop page-faulting.

glibc hands every block above its mmap threshold (32 MB at most) to the kernel on `free` and
maps fresh pages on the next `malloc`. At the paper config an update's large temporaries (the
images, the first conv layers' activations and their gradients: 100-300 MB each) are allocated
anew on every update, so every update faulted them in again, page by page, a large part of the
update's time on a small CPU machine. With mmap off for large blocks and trimming off, freed
blocks go back to malloc's heap and the next update reuses them: after the first few updates, a
handful of faults per update. The cost is a higher resident set (freed blocks stay mapped, and
the heap fragments a little). The figures: docs/performance.md, "Page faults".

The replay's flat arrays, which must grow in place, live in their own memory maps (replay.py),
untouched by this.

This is the process-wide allocator setting that Intel's PyTorch CPU guide gets by preloading
jemalloc or tcmalloc, done with glibc's own `mallopt` so that nothing needs installing.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import platform

# glibc's <malloc.h>
M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4
_INT_MAX = 2**31 - 1


def _mallopt():
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    mallopt = libc.mallopt
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return mallopt


def retain_freed_memory() -> bool:
    """Turn off mmap for large blocks and heap trimming. False where libc is not glibc."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        mallopt = _mallopt()
    except (OSError, AttributeError):
        return False
    # mallopt returns 1 on success.
    return mallopt(M_MMAP_MAX, 0) == 1 and mallopt(M_TRIM_THRESHOLD, _INT_MAX) == 1
