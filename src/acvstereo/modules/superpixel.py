"""Superpixel (context) up-sampling: each full-resolution pixel is a learned convex combination of
the 3x3 low-resolution neighbourhood around its parent pixel (CoEx; released ``context_upsample``)."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from ..precision import full_precision

__all__ = ["superpixel_upsample"]


@full_precision
def superpixel_upsample(low: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Up-sample ``low`` ``[B, 1, h, w]`` by the factor ``s = H / h`` with ``weights`` ``[B, 9, H, W]``
    (softmax over the 9 neighbours, row-major 3x3, zero outside the image). Returns ``[B, H, W]``.

    Values are not rescaled: callers multiply disparities by ``s`` themselves.
    """
    batch, _, height, width = low.shape
    scale = weights.shape[-2] // height
    neighbours = F.unfold(low, 3, padding=1).view(batch, 9, height, 1, width, 1)
    weights = weights.view(batch, 9, height, scale, width, scale)
    return (neighbours * weights).sum(dim=1).reshape(batch, height * scale, width * scale)
