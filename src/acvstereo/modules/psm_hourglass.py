"""PSMNet's stacked hourglass block: an encoder-decoder whose skip volumes are passed between the
stacked copies (``presqu``/``postsqu``), so later hourglasses reuse the earlier ones' features."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .conv_bn import convbn_3d, deconvbn_3d

__all__ = ["PSMHourglass"]


def _conv_relu(in_channels: int, out_channels: int, stride: int) -> nn.Sequential:
    return nn.Sequential(convbn_3d(in_channels, out_channels, 3, stride, 1), nn.ReLU(inplace=True))


class PSMHourglass(nn.Module):
    """``[B,C,D,H,W]`` → ``(out, pre, post)``: ``out`` has the input's shape; ``pre`` (1/2) and
    ``post`` (1/2) are the skips the next stacked hourglass receives. D, H, W divisible by 4."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = _conv_relu(channels, channels * 2, 2)
        self.conv2 = convbn_3d(channels * 2, channels * 2, 3, 1, 1)
        self.conv3 = _conv_relu(channels * 2, channels * 2, 2)
        self.conv4 = _conv_relu(channels * 2, channels * 2, 1)
        self.conv5 = deconvbn_3d(channels * 2, channels * 2)
        self.conv6 = deconvbn_3d(channels * 2, channels)

    def forward(
        self, x: torch.Tensor, presqu: torch.Tensor | None, postsqu: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        pre = self.conv2(self.conv1(x))
        pre = F.relu(pre if postsqu is None else pre + postsqu, inplace=True)
        out = self.conv4(self.conv3(pre))
        post = F.relu(self.conv5(out) + (pre if presqu is None else presqu), inplace=True)
        return self.conv6(post), pre, post
