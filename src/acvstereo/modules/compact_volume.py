"""Concatenation volumes over per-pixel disparity hypotheses (Fast-ACV's compact volume, paper Eq. 12).

The right features are warped with ``grid_sample`` exactly as released (bilinear, zero padding,
``align_corners=True``, x normalised as ``x / ((W - 1) / 2) - 1``), so fractional hypotheses (VAP's
sampled disparities) and integer ones (F2I's) share one code path and the released numbers.
The fast precisions (channels-last features: inference and bf16 training) build the volume of
integer hypotheses in ``channels_last_3d`` instead, the layout of the 3D convolution that reads it,
by selecting the right features' rows: a sample at an integer position is that column
(``grid_sample`` gets it to rounding). Measured on a 2-core AMX CPU in bf16: Fast-ACVNet's volume at
384x1248 0.11 → 0.04 s (sampling, weighting, concatenation and the layout conversion); in training
(batch 2, 256x512, forward + backward) 84 → 65 ms.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from .layout import is_channels_last

__all__ = ["warp_right_features", "compact_concat_volume"]

# Hypotheses sampled at once by the in-place (inference) build: a sixth of Fast-ACVNet's 24.
_HYPOTHESES_PER_CHUNK = 4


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
    if is_channels_last(left) and _integral(hypotheses):
        return _channels_last_compact_volume(left, right, hypotheses.long(), weights)
    if not torch.is_grad_enabled():
        return _compact_volume_in_place(left, right, hypotheses, weights)
    warped = warp_right_features(right, hypotheses)
    if weights is None:
        return torch.cat((left.unsqueeze(2).expand(-1, -1, hypotheses.shape[1], -1, -1), warped), dim=1)
    return torch.cat((weights * left.unsqueeze(2), weights * warped), dim=1)


def _compact_volume_in_place(
    left: torch.Tensor, right: torch.Tensor, hypotheses: torch.Tensor, weights: torch.Tensor | None
) -> torch.Tensor:
    """The same numbers written into the output as they are made (inference): the right features
    are sampled ``_HYPOTHESES_PER_CHUNK`` hypotheses at a time, so neither the two weighted halves
    nor the whole warped volume exist beside the result (Fast-ACVNet at 384x1248, fp32: the
    forward's peak tensor memory 327 → 281 MB)."""
    channels, num_hypotheses = left.shape[1], hypotheses.shape[1]
    out = left.new_empty(left.shape[0], 2 * channels, num_hypotheses, *left.shape[2:])
    left_half, right_half = out[:, :channels], out[:, channels:]
    if weights is None:
        left_half.copy_(left.unsqueeze(2).expand_as(left_half))
    else:
        torch.mul(weights, left.unsqueeze(2), out=left_half)
    for start in range(0, num_hypotheses, _HYPOTHESES_PER_CHUNK):
        chunk = slice(start, start + _HYPOTHESES_PER_CHUNK)
        warped = warp_right_features(right, hypotheses[:, chunk])
        if weights is None:
            right_half[:, :, chunk].copy_(warped)
        else:
            torch.mul(weights[:, :, chunk], warped, out=right_half[:, :, chunk])
    return out


def _integral(hypotheses: torch.Tensor) -> bool:
    return bool(torch.equal(hypotheses, hypotheses.round()))


def _channels_last_compact_volume(
    left: torch.Tensor, right: torch.Tensor, hypotheses: torch.Tensor, weights: torch.Tensor | None
) -> torch.Tensor:
    """The volume of integer ``hypotheses`` ``[B, K, H, W]`` written as ``[B, K, H, W, 2C]`` blocks
    (``channels_last_3d`` of ``[B, 2C, K, H, W]``) in the features' dtype."""
    batch, channels, height, width = left.shape
    num_hypotheses = hypotheses.shape[1]
    margin = max(int(hypotheses.max()), 0)  # right columns x - d < 0 read zeros from a left margin
    padded_width = margin + width
    right_rows = F.pad(right, (margin, 0)).permute(0, 2, 3, 1).reshape(batch, height * padded_width, channels)
    rows = torch.arange(height, device=left.device).view(1, 1, -1, 1) * padded_width
    positions = (rows + torch.arange(width, device=left.device) + margin - hypotheses).view(batch, -1)
    # index_select per image: 2.4x faster than advanced indexing (forward + backward), 4x than gather
    warped = torch.stack([right_rows[b].index_select(0, positions[b]) for b in range(batch)])
    warped = warped.view(batch, num_hypotheses, height, width, channels)
    left_rows = left.permute(0, 2, 3, 1).unsqueeze(1).expand(-1, num_hypotheses, -1, -1, -1)
    blocks = torch.cat((left_rows, warped), dim=-1)  # [B, K, H, W, 2C]: channels_last_3d once permuted
    if weights is not None:  # one product over whole 2C rows: 2.4x faster than one per half
        scale = weights[:, 0].unsqueeze(-1).to(left.dtype)  # [B, K, H, W, 1]
        blocks = blocks * scale if torch.is_grad_enabled() else blocks.mul_(scale)
    return blocks.permute(0, 4, 1, 2, 3)
