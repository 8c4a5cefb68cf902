"""Freed CPU memory kept in the process for the next training step (glibc's ``mallopt``).

A training step allocates and frees the same few hundred tensors every step, many of them tens of
MB. glibc serves blocks above its mmap threshold (128 KiB, adapting up to 32 MiB) with fresh
mappings and unmaps them when they are freed, so every step the kernel maps, zeroes and faults them
in again. Measured on 2 AVX2 cores of an AMD EPYC (fp32 Fast-ACVNet step, batch 4, 256x512): 20-70
thousand page faults and 1.2-1.8 s of kernel time a step, against ~4 thousand and 0.55-0.68 s with
the heap kept (0.1 s with PyTorch's huge pages off as well; ``acvstereo benchmark --train`` prints
both, docs/training.md). Only where memory comes from changes, not a number.
"""
from __future__ import annotations

import ctypes
import functools

__all__ = ["retain_freed_memory"]

# glibc's <malloc.h>
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_NEVER_TRIM = 2**31 - 1  # the largest value mallopt takes (an int)


@functools.cache
def retain_freed_memory() -> bool:
    """Serve every allocation of this process from its heap and never hand freed heap back to the
    kernel, so a freed block is reused as it is (glibc only; the peak resident memory stays resident).

    Returns whether it applied: False where the C library has no ``mallopt`` (macOS, musl) or
    refuses the settings. Process-wide and not undone; forked data-loader workers inherit it.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library the interpreter runs on
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_MAX, 0)) and bool(mallopt(_M_TRIM_THRESHOLD, _NEVER_TRIM))
