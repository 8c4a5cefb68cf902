"""Disparity read-outs over a pixel's K hypotheses: top-2 regression of the aggregated cost, the
attention branch's estimate, and a confidence from the same distributions."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from ..precision import full_precision
from .f2i import top_k_indices

__all__ = ["topk_regression", "attention_regression", "hypothesis_confidence"]


@full_precision
def topk_regression(cost: torch.Tensor, hypotheses: torch.Tensor, k: int = 2) -> torch.Tensor:
    """Softmax over each pixel's ``k`` highest costs, weighted sum of their hypotheses.

    ``cost`` and ``hypotheses`` are ``[B, K, H, W]``; returns ``[B, 1, H, W]``.
    """
    best = top_k_indices(cost, k, dim=1)
    probabilities = F.softmax(torch.gather(cost, 1, best), dim=1)
    return (torch.gather(hypotheses, 1, best) * probabilities).sum(dim=1, keepdim=True)


@full_precision
def attention_regression(
    logits: torch.Tensor, indices: torch.Tensor, hypotheses: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The attention estimate: softmax over the hypotheses' *logits* (not the F2I probabilities).

    ``logits`` ``[B, 1, D, H, W]``, ``indices`` ``[B, 1, K, H, W]``, ``hypotheses`` ``[B, K, H, W]``.
    Returns ``(disparity [B, H, W], probabilities [B, K, H, W])``.
    """
    probabilities = F.softmax(torch.gather(logits, 2, indices).squeeze(1), dim=1)
    return (probabilities * hypotheses).sum(dim=1), probabilities


@full_precision
def hypothesis_confidence(
    probabilities: torch.Tensor, hypotheses: torch.Tensor, estimate: torch.Tensor, radius: float = 1.0
) -> torch.Tensor:
    """Probability mass of the hypotheses within ``radius`` disparity levels of ``estimate``.

    ``probabilities``/``hypotheses`` ``[B, K, H, W]`` (probabilities summing to 1 over K),
    ``estimate`` ``[B, 1, H, W]``, all in the same disparity units; returns ``[B, 1, H, W]`` in [0, 1].
    """
    near = (hypotheses - estimate).abs() <= radius
    return (probabilities * near).sum(dim=1, keepdim=True).clamp(0.0, 1.0)
