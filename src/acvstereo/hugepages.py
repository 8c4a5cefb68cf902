"""Transparent huge pages for PyTorch's CPU tensors, asked for before torch is imported.

A stereo forward allocates and frees volumes of tens to hundreds of MB, and every fresh allocation is
faulted in 4 KiB pages. On a virtual machine that costs more than the arithmetic that fills the
memory: refilling a reused 310 MB buffer took 38 ms here, faulting in a fresh one 229 ms. PyTorch's
allocator backs tensors of 2 MB and more with transparent huge pages when ``THP_MEM_ALLOC_ENABLE=1``,
a variable it reads once, at its first allocation (``import torch``). Importing ``acvstereo`` before
``torch`` therefore sets it, on a kernel that offers THP; a value the user already set (``0`` to opt
out) is kept, and so is a torch that is already imported. Only where memory comes from changes, not
a single number (``scripts/bench_allocation.py`` measures the effect).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = ["THP_VARIABLE", "kernel_offers_thp", "request_torch_hugepages"]

THP_VARIABLE = "THP_MEM_ALLOC_ENABLE"
_KERNEL_SETTING = Path("/sys/kernel/mm/transparent_hugepage/enabled")


def kernel_offers_thp(setting: Path = _KERNEL_SETTING) -> bool:
    """Whether the kernel gives huge pages to memory that asks (THP ``always`` or ``madvise``)."""
    try:
        return "[never]" not in setting.read_text()
    except OSError:  # not Linux, or a kernel without THP
        return False


def request_torch_hugepages(setting: Path = _KERNEL_SETTING) -> bool:
    """Set ``THP_MEM_ALLOC_ENABLE=1`` unless the user chose, torch is imported or THP is off.

    Returns whether this call set it.
    """
    if THP_VARIABLE in os.environ or "torch" in sys.modules or not kernel_offers_thp(setting):
        return False
    os.environ[THP_VARIABLE] = "1"
    return True
