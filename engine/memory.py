"""Keeping freed memory for the next frame: glibc's malloc tuned for a loop of frames.

A 640x480 frame allocates about 20 MB of arrays (ray directions, the coarse pass's tile
order, the hits, the picture) and frees them when it is done. glibc serves allocations
above its mmap threshold (128 KiB to start, raised as large blocks are freed) with fresh
pages from the kernel and gives them back on free, so each frame pays a page fault and the
zeroing of every 4 KiB page it writes: measured on this project's 2-core machine, 6.8 ms a
frame's worth of arrays against 0.8 ms when the memory is kept, a sixth of a 512^3 bunny
frame's time. :func:`retain_freed_memory` raises both thresholds so that blocks under 64 MiB
come from the heap and up to 64 MiB of freed heap stays mapped for reuse, per malloc arena
(glibc gives each thread that allocates one, up to 8 per core: a service rendering on N
threads keeps at most about N x 64 MiB that it does not use). Structures and grids (usually
larger) are still mapped and unmapped on their own.

It changes the whole process's allocator, so the engine never calls it by itself: the
service, the command line and the bench call it at start-up; a script rendering many frames
can too. A no-op (returns False) where the C library is not glibc.
"""
from __future__ import annotations

import ctypes
import ctypes.util

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

MMAP_THRESHOLD = 64 << 20   # allocations below this come from the heap, not fresh pages
TRIM_THRESHOLD = 64 << 20   # freed heap kept mapped for reuse, at most this much an arena


def retain_freed_memory(mmap_threshold: int = MMAP_THRESHOLD, trim_threshold: int = TRIM_THRESHOLD) -> bool:
    """Tune glibc's malloc for frame loops (see the module docstring); True when applied. O(1)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold))) and bool(mallopt(_M_TRIM_THRESHOLD, int(trim_threshold)))
