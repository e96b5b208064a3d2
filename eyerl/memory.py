"""Process memory settings that matter for large per-step tensors."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import sys

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


@functools.cache
def reuse_freed_memory(threshold_bytes: int = 64 << 20) -> bool:
    """Ask glibc to serve large allocations from its heap and keep freed blocks for reuse.

    An environment allocates its observations (tens of MB at B = 16) every step. glibc maps
    blocks above 32 MB straight from the kernel and unmaps them on free, so every step pays
    the page faults of touching fresh memory again: about 40% of an EyeGym step on 2 cores
    (benchmarks/env.py). Raising the mmap and trim thresholds (to 64 MB by default) lets freed
    blocks of that size be reused; larger ones (e.g. whole collected batches) still go back to
    the kernel, so a long run does not keep its peak memory.
    Process-wide and idempotent; a no-op (returns False) where glibc is not the allocator.
    """
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        ok = libc.mallopt(_M_MMAP_THRESHOLD, threshold_bytes) == 1
        return ok and libc.mallopt(_M_TRIM_THRESHOLD, 2 * threshold_bytes) == 1
    except (OSError, AttributeError):
        return False
