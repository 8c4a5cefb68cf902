"""CoEx-style convolution blocks of the Fast-ACVNet family: conv + BN + LeakyReLU, and 2x up-fusion.

Key names follow the released ``submodule.py`` (``<name>.conv.*`` and ``<name>.bn.*``) so released
checkpoints load unchanged.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .conv3d import Conv3d
from .norm import BatchNorm2d, BatchNorm3d, may_overwrite

__all__ = ["LEAKY_SLOPE", "BasicConv", "Conv2x"]

LEAKY_SLOPE = 0.01  # nn.LeakyReLU's default, as released


class BasicConv(nn.Module):
    """Bias-free (transposed) 2D/3D convolution, then optional BatchNorm and LeakyReLU(0.01).

    With ``bn=False`` the block still owns its ``bn`` module, unused, because released checkpoints
    hold its keys (e.g. ``hourglass.conv1_up.bn.*``). ``conv_kwargs`` go to the convolution.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        *,
        deconv: bool = False,
        is_3d: bool = False,
        bn: bool = True,
        relu: bool = True,
        **conv_kwargs,
    ) -> None:
        super().__init__()
        if is_3d:
            conv_type = nn.ConvTranspose3d if deconv else Conv3d
            norm_type = BatchNorm3d
        else:
            conv_type = nn.ConvTranspose2d if deconv else nn.Conv2d
            norm_type = BatchNorm2d
        self.conv = conv_type(in_channels, out_channels, bias=False, **conv_kwargs)
        self.bn = norm_type(out_channels)
        self.use_bn = bn
        self.relu = relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        if self.use_bn:
            x = self.bn(x)
        if self.relu:
            x = F.leaky_relu(x, LEAKY_SLOPE, inplace=may_overwrite(x))
        return x


class Conv2x(nn.Module):
    """Up-fuse a coarse map into a skip twice its size: 4x4 stride-2 deconv block, concatenate the
    skip, 3x3 block over the ``2 * out_channels`` concatenation (output ``2 * out_channels``)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv1 = BasicConv(in_channels, out_channels, deconv=True, kernel_size=4, stride=2, padding=1)
        self.conv2 = BasicConv(2 * out_channels, 2 * out_channels, kernel_size=3, stride=1, padding=1)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = self.conv1(x)
        if x.shape[-2:] != skip.shape[-2:]:
            x = F.interpolate(x, size=skip.shape[-2:], mode="nearest")
        return self.conv2(torch.cat((x, skip), dim=1))
