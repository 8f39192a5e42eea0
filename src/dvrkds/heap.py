"""The process's heap for frame loops: keep freed image-sized blocks for reuse.

glibc's malloc serves blocks above its mmap threshold (128 KiB at first, then raised as such blocks
are freed) with fresh pages from the OS and gives them back on free, and it trims the heap's top
back to the OS. A loop that allocates and frees the same few-MB images every frame (a decoded JPEG,
its HSV planes, masks) then pays a page fault per 4 KiB page each frame: on this project's 2-core
machine a 640x480 cv2.split took 1.2 ms that way instead of 0.08 ms. `keep_freed_blocks` sets
fixed thresholds (M_MMAP_THRESHOLD, M_TRIM_THRESHOLD, M_TOP_PAD, mallopt(3)) so that such blocks
stay in the heap: the process keeps its peak heap instead of returning it.
"""

from __future__ import annotations

import ctypes
import ctypes.util

#: mallopt(3) parameters (glibc's malloc.h)
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
#: blocks up to this come from the heap (glibc's largest mmap threshold on 64-bit: 32 MiB)
MMAP_THRESHOLD = 32 << 20
#: the free memory at the heap's top kept from the OS, and the extra asked for each time it grows
TRIM_THRESHOLD, TOP_PAD = 256 << 20, 64 << 20


def keep_freed_blocks() -> bool:
    """Sets the thresholds above for this process (glibc only); True when they were set, False where
    the C library has no mallopt (musl, macOS: nothing changes)."""
    name = ctypes.util.find_library("c")
    try:
        mallopt = ctypes.CDLL(name).mallopt if name else None
    except (OSError, AttributeError):
        return False
    if mallopt is None:
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return all(mallopt(p, v) == 1 for p, v in ((_M_MMAP_THRESHOLD, MMAP_THRESHOLD), (_M_TRIM_THRESHOLD, TRIM_THRESHOLD),
                                               (_M_TOP_PAD, TOP_PAD)))
