"""Fine-to-Important (F2I) sampling (paper Eqs. 10-11): keep each pixel's K most likely disparities.

Selection follows the released code: a descending ``sort`` of the probabilities, the first K indices,
re-sorted ascending. ``torch.topk`` returns the same set except on ties, where it breaks them
differently from ``sort`` (e.g. a flat distribution), so ``sort`` is kept for checkpoint parity.
"""
from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from ..precision import full_precision

__all__ = ["top_k_indices", "Hypotheses", "FineToImportantSampler"]


def top_k_indices(values: torch.Tensor, k: int, dim: int) -> torch.Tensor:
    """Indices of the ``k`` largest entries along ``dim``, largest first, ties broken as the
    released code does (descending ``sort``)."""
    return values.sort(dim, descending=True).indices.narrow(dim, 0, k)


class Hypotheses(NamedTuple):
    """The K disparity hypotheses of every pixel, ascending."""

    probabilities: torch.Tensor  # [B, 1, K, H, W] their softmax probabilities (the F2I attention)
    indices: torch.Tensor  # [B, 1, K, H, W] int64 positions in the full disparity range
    disparities: torch.Tensor  # [B, K, H, W] the same positions as float disparities


class FineToImportantSampler(nn.Module):
    """Turn attention logits ``[B, 1, D, H, W]`` into the ``k`` most probable hypotheses per pixel."""

    def __init__(self, k: int = 24) -> None:
        super().__init__()
        self.k = k

    @full_precision
    def forward(self, logits: torch.Tensor) -> Hypotheses:
        if not 1 <= self.k <= logits.shape[2]:
            raise ValueError(f"F2I k={self.k} must be between 1 and the {logits.shape[2]} disparities")
        probabilities = F.softmax(logits, dim=2)
        indices = top_k_indices(probabilities, self.k, dim=2).sort(dim=2).values
        return Hypotheses(
            probabilities=torch.gather(probabilities, 2, indices),
            indices=indices,
            disparities=indices.squeeze(1).to(logits.dtype),
        )

    def extra_repr(self) -> str:
        return f"k={self.k}"
