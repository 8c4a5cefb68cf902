"""Concatenation volumes over per-pixel disparity hypotheses (Fast-ACV's compact volume, paper Eq. 12).

The right features are warped with ``grid_sample`` exactly as released (bilinear, zero padding,
``align_corners=True``, x normalised as ``x / ((W - 1) / 2) - 1``), so fractional hypotheses (VAP's
sampled disparities) and integer ones (F2I's) share one code path and the released numbers.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["warp_right_features", "compact_concat_volume"]


def warp_right_features(right: torch.Tensor, disparities: torch.Tensor) -> torch.Tensor:
    """Sample ``right`` ``[B, C, H, W]`` at ``x - d`` for every hypothesis ``d`` in ``disparities``
    ``[B, D, H, W]``: returns ``[B, C, D, H, W]``, linear between columns, zero outside the image."""
    batch, channels, height, width = right.shape
    num_hypotheses = disparities.shape[1]
    columns = torch.arange(width, dtype=right.dtype, device=right.device).view(1, 1, 1, width)
    rows = torch.arange(height, dtype=right.dtype, device=right.device).view(1, 1, height, 1)
    grid_x = (columns - disparities) / ((width - 1.0) / 2.0) - 1.0
    grid_y = (rows / ((height - 1.0) / 2.0) - 1.0).expand_as(grid_x)
    grid = torch.stack((grid_x, grid_y), dim=4).view(batch, num_hypotheses * height, width, 2)
    warped = F.grid_sample(right, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return warped.view(batch, channels, num_hypotheses, height, width)


def compact_concat_volume(
    left: torch.Tensor, right: torch.Tensor, hypotheses: torch.Tensor, weights: torch.Tensor | None
) -> torch.Tensor:
    """Fast-ACV (paper Eq. 13): ``weights * cat(left, right(x - d))`` over the hypotheses only.

    ``left``/``right`` ``[B, C, H, W]``, ``hypotheses`` ``[B, K, H, W]`` (disparities in feature
    pixels), ``weights`` ``[B, 1, K, H, W]``; returns ``[B, 2C, K, H, W]``. Weighting each half
    before concatenating gives the same numbers without materialising the unweighted volume.
    ``weights=None`` leaves the volume unfiltered (the paper's cascade cost volume).
    """
    warped = warp_right_features(right, hypotheses)
    if weights is None:
        return torch.cat((left.unsqueeze(2).expand(-1, -1, hypotheses.shape[1], -1, -1), warped), dim=1)
    return torch.cat((weights * left.unsqueeze(2), weights * warped), dim=1)
