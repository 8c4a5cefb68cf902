"""3D window self-attention over a cost volume (the ``attention_block`` of released ACVNet hourglasses).

The volume is split into non-overlapping ``(4, 4, 4)`` windows over (D, H, W); every window is one
attention sequence of 64 tokens, ordered (d, h, w) inside the window. All windows and heads are
processed in one batched attention call — no loop over windows.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .conv3d import Conv3d

__all__ = ["WindowAttention3d", "padding_attention_mask"]

# Additive logit for token pairs that mix padded and real positions (released value).
_MASKED_LOGIT = -1000.0


def padding_attention_mask(
    height: int, width: int, pad_bottom: int, pad_right: int, num_depth_windows: int,
    block: tuple[int, int, int], device: torch.device | None = None,
) -> torch.Tensor | None:
    """Additive mask ``[windows, 1, T, T]`` for a padded ``height x width`` plane, or ``None``.

    ``height``/``width`` are the padded sizes. A pair of tokens gets ``-1000`` when exactly one of
    them is a padded position. Released quirk, reproduced on purpose: the reference fills its mask
    with ``mask[:, -pad_bottom:, :]`` and ``mask[:, :, -pad_right:]``; when either pad is 0 the
    ``[-0:]`` slice selects *everything*, the mask becomes all ones and cancels itself. So the mask
    only acts when both pads are > 0; otherwise padded tokens attend like real ones.
    """
    if not torch.compiler.is_exporting() and (pad_bottom == 0 or pad_right == 0):
        return None
    block_d, block_h, block_w = block
    padded = torch.zeros(height, width, dtype=torch.bool, device=device)
    padded[height - pad_bottom:, :] = True
    padded[:, width - pad_right:] = True
    rows, cols = height // block_h, width // block_w
    plane = padded.view(rows, block_h, cols, block_w).permute(0, 2, 1, 3).reshape(rows * cols, 1, -1)
    tokens = plane.expand(-1, block_d, -1).reshape(rows * cols, -1)  # same plane at every d of a window
    tokens = tokens.repeat(num_depth_windows, 1)  # windows ordered (d, h, w)
    mixed = tokens[:, :, None] != tokens[:, None, :]
    mask = torch.zeros(mixed.shape, device=device).masked_fill_(mixed, _MASKED_LOGIT)
    # The quirk as arithmetic (1 when both pads > 0, else 0): an exported graph with symbolic sizes
    # cannot branch on them.
    effective = torch.sym_min(pad_bottom, 1) * torch.sym_min(pad_right, 1)
    return (mask * effective).unsqueeze(1)


class WindowAttention3d(nn.Module):
    """Multi-head self-attention inside 3D windows, then a 1x1x1 conv; replaces its input (no residual).

    H and W are zero-padded on the bottom/right to multiples of the window; D must already be a
    multiple of the window depth (the released code does not pad D).
    """

    def __init__(self, channels: int, num_heads: int = 16, block: tuple[int, int, int] = (4, 4, 4)) -> None:
        super().__init__()
        if channels % num_heads:
            raise ValueError(f"{channels} channels cannot be split into {num_heads} heads")
        self.block = tuple(block)
        self.num_heads = num_heads
        self.scale = (channels // num_heads) ** -0.5
        self.qkv_3d = nn.Linear(channels, channels * 3, bias=True)
        self.final1x1 = Conv3d(channels, channels, 1)

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        batch, channels, depth, height0, width0 = volume.shape
        block_d, block_h, block_w = self.block
        if depth % block_d:
            raise ValueError(f"volume depth {depth} is not a multiple of the window depth {block_d}")
        pad_right, pad_bottom = -width0 % block_w, -height0 % block_h
        volume = F.pad(volume, (0, pad_right, 0, pad_bottom))
        height, width = volume.shape[-2:]
        d, h, w = depth // block_d, height // block_h, width // block_w
        heads, head_dim = self.num_heads, channels // self.num_heads

        tokens = volume.view(batch, channels, d, block_d, h, block_h, w, block_w)
        tokens = tokens.permute(0, 2, 4, 6, 3, 5, 7, 1).reshape(batch * d * h * w, -1, channels)
        qkv = self.qkv_3d(tokens).view(batch * d * h * w, -1, 3, heads, head_dim).permute(2, 0, 3, 1, 4)
        mask = padding_attention_mask(
            height, width, pad_bottom, pad_right, d, self.block, device=volume.device
        )
        if mask is not None:
            mask = mask.to(volume.dtype).repeat(batch, 1, 1, 1)
        attended = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2], attn_mask=mask, scale=self.scale)

        out = attended.view(batch, d, h, w, heads, block_d, block_h, block_w, head_dim)
        out = out.permute(0, 4, 8, 1, 5, 2, 6, 3, 7).reshape(batch, channels, depth, height, width)
        return self.final1x1(out[:, :, :, :height0, :width0])
