"""The 3D hourglass of GwcNet/ACVNet: two stride-2 levels, (ACVNet only) window self-attention at the
bottom, two transposed-conv levels with 1x1x1 skip connections."""
from __future__ import annotations

import torch
from torch import nn

from .fused_conv import conv_add_relu
from .conv_bn import convbn_3d, deconvbn_3d
from .window_attention import WindowAttention3d

__all__ = ["Hourglass"]


def _conv_relu(in_channels: int, out_channels: int, stride: int) -> nn.Sequential:
    return nn.Sequential(convbn_3d(in_channels, out_channels, 3, stride, 1), nn.ReLU(inplace=True))


class Hourglass(nn.Module):
    """``[B,C,D,H,W]`` → same shape; D, H, W must be divisible by 4 (and D/4 by the window depth).

    ``window_attention=False`` gives GwcNet's hourglass (conv4's output goes straight up).
    """

    def __init__(
        self, channels: int, num_heads: int = 16, block: tuple[int, int, int] = (4, 4, 4),
        window_attention: bool = True,
    ) -> None:
        super().__init__()
        self.conv1 = _conv_relu(channels, channels * 2, 2)
        self.conv2 = _conv_relu(channels * 2, channels * 2, 1)
        self.conv3 = _conv_relu(channels * 2, channels * 4, 2)
        self.conv4 = _conv_relu(channels * 4, channels * 4, 1)
        self.attention_block = WindowAttention3d(channels * 4, num_heads, block) if window_attention else None
        self.conv5 = deconvbn_3d(channels * 4, channels * 2)
        self.conv6 = deconvbn_3d(channels * 2, channels)
        self.redir1 = convbn_3d(channels, channels, 1, 1, 0)
        self.redir2 = convbn_3d(channels * 2, channels * 2, 1, 1, 0)

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        conv2 = self.conv2(self.conv1(volume))
        # Released code: the attention output replaces conv4's output (no residual around it).
        bottom = self.conv4(self.conv3(conv2))
        if self.attention_block is not None:
            bottom = self.attention_block(bottom)
        conv5 = conv_add_relu(self.redir2, conv2, self.conv5(bottom))
        return conv_add_relu(self.redir1, volume, self.conv6(conv5))
