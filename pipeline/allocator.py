"""The process's heap policy for lfcc's stages: keep freed memory for the next frame.

A frame allocates tens of MiB of tensors (neighbour lists, corner weights, patch buffers) and frees them
at its end. glibc's default gives blocks of that size back to the kernel (mmap'd or trimmed), so the
next frame faults every page in again, zeroed: ~2 us per 4 KiB page on the hosts measured, 5-15 % of a
CPU frame at 8k particles (docs/bench/history.md). Kept, the pages are reused as they are. The cost is
resident memory not returned until exit (at most the trim threshold's worth above the peak's);
blocks above 32 MiB (glibc's largest mmap threshold) are still mapped and returned.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import platform

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h
MMAP_THRESHOLD = 32 << 20  # the largest glibc accepts (HEAP_MAX_SIZE / 2 on 64-bit)
TRIM_THRESHOLD = 1 << 30

_kept: list[bool] = []


def keep_freed_memory() -> bool:
    """Set glibc's malloc to keep freed blocks up to 32 MiB in the heap (once per process). Returns whether
    the policy is in force: False where the C library is not glibc (the default heap then stays)."""
    if not _kept:
        _kept.append(_set_policy())
    return _kept[0]


def freed_memory_kept() -> bool:
    """Whether keep_freed_memory's policy is in force in this process (timings record it)."""
    return bool(_kept and _kept[0])


def _set_policy() -> bool:
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    return bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(libc.mallopt(M_TRIM_THRESHOLD,
                                                                                      TRIM_THRESHOLD))
