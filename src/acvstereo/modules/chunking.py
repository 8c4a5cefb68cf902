"""Row chunks that bound the memory of a per-row computation (cost volumes, final up-sampling)."""
from __future__ import annotations

__all__ = ["row_chunks"]


def row_chunks(height: int, elements_per_row: int, budget: int) -> list[slice]:
    """Slices of ``range(height)`` holding at most ``budget`` elements each (at least one row).

    One chunk for a symbolic ``height`` (a dynamic-shape export): a graph cannot loop over it. A
    static export unrolls the chunks, which bounds the exported graph's memory in the same way.
    """
    if not isinstance(height, int) or not isinstance(elements_per_row, int):
        return [slice(0, height)]
    rows = max(1, budget // max(1, elements_per_row))
    return [slice(start, min(start + rows, height)) for start in range(0, height, rows)]
