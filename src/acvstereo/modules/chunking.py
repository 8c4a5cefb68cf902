"""Row chunks that bound the memory of a per-row computation (cost volumes, final up-sampling)."""
from __future__ import annotations

import torch

__all__ = ["row_chunks"]


def row_chunks(height: int, elements_per_row: int, budget: int) -> list[slice]:
    """Slices of ``range(height)`` holding at most ``budget`` elements each (at least one row).

    One chunk while exporting: an exported graph must not depend on a Python loop over a symbolic size.
    """
    if torch.compiler.is_exporting():
        return [slice(0, height)]
    rows = max(1, budget // max(1, elements_per_row))
    return [slice(start, min(start + rows, height)) for start in range(0, height, rows)]
