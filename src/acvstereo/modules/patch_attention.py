"""Attention weights of the Attention Concatenation Volume (paper Sec. 3.1).

* MAPM, multi-level adaptive patch matching (paper Eq. 1–2): learned 3x3 patch weights applied to the
  group-wise correlation volume per group (bias-free depthwise Conv3d with kernel (1,3,3)); the 40
  groups are split into three levels of growing dilation, so that each level matches patches of a
  different size.
* An attention branch (3D convs + hourglass + head) turns the patch volume into attention logits.
* Attention filtering (paper Eq. 3): ``ACV = softmax_D(logits) ⊙ concat_volume``.
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from ..precision import full_precision
from .conv3d import Conv3d
from .layout import is_channels_last
from .volumes import shifted_right_view

__all__ = [
    "MAPM_LEVELS",
    "patch_conv",
    "multi_level_patch_volume",
    "attention_logits",
    "attention_filtered_volume",
    "attention_concat_volume",
]

# (groups, dilation) of the three MAPM levels over the 40 correlation groups (released ACVNet).
MAPM_LEVELS: tuple[tuple[int, int], ...] = ((8, 1), (16, 2), (16, 3))


def patch_conv(groups: int, dilation: int) -> nn.Conv3d:
    """Per-group learned 3x3 patch weights: bias-free depthwise Conv3d (1,3,3), size-preserving."""
    return Conv3d(
        groups, groups, kernel_size=(1, 3, 3), dilation=(1, dilation, dilation),
        padding=(0, dilation, dilation), groups=groups, bias=False,
    )


def multi_level_patch_volume(
    correlation: torch.Tensor, patch: nn.Conv3d, levels: Sequence[nn.Conv3d]
) -> torch.Tensor:
    """MAPM (paper Eq. 1–2) on a group-wise correlation volume ``[B,G,D,H,W]``.

    Released code: ``patch`` (dilation 1) first runs over all G groups, then each level conv runs on
    its consecutive slice of groups; the level outputs are concatenated back to G channels.
    """
    correlation = patch(correlation)
    parts = correlation.split([level.in_channels for level in levels], dim=1)
    return torch.cat([level(part) for level, part in zip(levels, parts)], dim=1)


def attention_logits(
    patch_volume: torch.Tensor, stem: nn.Module, hourglass: nn.Module, head: nn.Module
) -> torch.Tensor:
    """The attention branch: ``head(hourglass(stem(patch_volume)))`` → logits ``[B,1,D,H,W]``."""
    return head(hourglass(stem(patch_volume)))


def attention_filtered_volume(logits: torch.Tensor, concat_volume: torch.Tensor) -> torch.Tensor:
    """Attention filtering (paper Eq. 3): softmax of ``[B,1,D,H,W]`` logits over D, broadcast over the
    ``[B,2C,D,H,W]`` concatenation volume's channels."""
    return F.softmax(logits, dim=2) * concat_volume


@full_precision
def _attention_weights(logits: torch.Tensor) -> torch.Tensor:
    return F.softmax(logits, dim=2)


def attention_concat_volume(
    logits: torch.Tensor, left: torch.Tensor, right: torch.Tensor, num_disp: int
) -> torch.Tensor:
    """``attention_filtered_volume(logits, concat_volume(left, right, num_disp))`` without
    materialising the unfiltered concatenation volume: each half is weighted as it is written.

    ``logits`` ``[B,1,D,H,W]``, features ``[B,C,H,W]`` → ``[B,2C,D,H,W]``. The softmax runs in
    float32; the product is in the features' dtype (bf16 under autocast).
    """
    attention = _attention_weights(logits).to(left.dtype)
    if not torch.is_grad_enabled() and is_channels_last(left):
        return _channels_last_attention_concat(attention, left, right, num_disp)
    halves = (left.unsqueeze(2), shifted_right_view(right, num_disp).permute(0, 1, 4, 2, 3))
    if torch.is_grad_enabled():  # out= is not differentiable
        return torch.cat([attention * half for half in halves], dim=1)
    out = left.new_empty(left.shape[0], 2 * left.shape[1], *attention.shape[2:])
    for half, target in zip(halves, out.chunk(2, dim=1)):
        torch.mul(attention, half, out=target)
    return out


def _channels_last_attention_concat(
    attention: torch.Tensor, left: torch.Tensor, right: torch.Tensor, num_disp: int
) -> torch.Tensor:
    """The same volume for channels-last features (the fast precisions), written in
    ``channels_last_3d``, the layout of the 3D convolutions that read it: in that layout disparity d
    is one contiguous ``[B, H, W, 2C]`` block, and ``right(x - d)`` a column offset of the
    channels-last right features, so each block is two broadcast products over contiguous rows
    (measured on ACVNet's volume at 384x1248, bf16, 2 cores: 0.24 s for the standard-layout build and
    its conversion, 0.07 s this way; in the whole forward the old build took ~0.49 s)."""
    batch, channels, height, width = left.shape
    out = torch.empty(
        batch, 2 * channels, num_disp, height, width, dtype=left.dtype, device=left.device,
        memory_format=torch.channels_last_3d,
    )
    blocks = out.permute(0, 2, 3, 4, 1)  # [B, D, H, W, 2C], contiguous
    weights = attention[:, 0].unsqueeze(-1)  # [B, D, H, W, 1]
    left_rows, right_rows = left.permute(0, 2, 3, 1), right.permute(0, 2, 3, 1)  # [B, H, W, C] views
    torch.mul(weights, left_rows.unsqueeze(1), out=blocks[..., :channels])
    for d in range(num_disp):
        blocks[:, d, :, :d, channels:].zero_()  # right(x - d) is outside the image
        if d < width:
            torch.mul(weights[:, d, :, d:], right_rows[:, :, : width - d], out=blocks[:, d, :, d:, channels:])
    return out
