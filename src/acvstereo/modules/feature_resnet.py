"""The ResNet-like feature extractor of GwcNet/ACVNet: 1/4-resolution features ``cat(l2, l3, l4)``."""
from __future__ import annotations

import torch
from torch import nn

from .conv_bn import convbn
from .norm import BatchNorm2d

__all__ = ["BasicBlock", "FeatureResNet"]


class BasicBlock(nn.Module):
    """conv-BN-ReLU, conv-BN, plus the (optionally down-sampled) input; no ReLU after the add
    (released code)."""

    def __init__(self, in_channels: int, channels: int, stride: int, dilation: int) -> None:
        super().__init__()
        self.conv1 = nn.Sequential(convbn(in_channels, channels, 3, stride, 1, dilation), nn.ReLU(inplace=True))
        self.conv2 = convbn(channels, channels, 3, 1, 1, dilation)
        self.downsample = None
        if stride != 1 or in_channels != channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, channels, 1, stride=stride, bias=False), BatchNorm2d(channels)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        return self.conv2(self.conv1(x)) + shortcut


def _stage(in_channels: int, channels: int, blocks: int, stride: int, dilation: int) -> nn.Sequential:
    first = BasicBlock(in_channels, channels, stride, dilation)
    rest = [BasicBlock(channels, channels, 1, dilation) for _ in range(blocks - 1)]
    return nn.Sequential(first, *rest)


class FeatureResNet(nn.Module):
    """``[B,3,H,W]`` image → ``[B,320,H/4,W/4]`` features (64 + 128 + 128 channels of l2, l3, l4)."""

    out_channels = 320

    def __init__(self) -> None:
        super().__init__()
        self.firstconv = nn.Sequential(
            convbn(3, 32, 3, 2, 1, 1), nn.ReLU(inplace=True),
            convbn(32, 32, 3, 1, 1, 1), nn.ReLU(inplace=True),
            convbn(32, 32, 3, 1, 1, 1), nn.ReLU(inplace=True),
        )
        self.layer1 = _stage(32, 32, 3, 1, 1)
        self.layer2 = _stage(32, 64, 16, 2, 1)
        self.layer3 = _stage(64, 128, 3, 1, 1)
        self.layer4 = _stage(128, 128, 3, 1, 2)

    def levels(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The three 1/4-resolution levels ``(l2, l3, l4)``: 64, 128 and 128 channels."""
        l2 = self.layer2(self.layer1(self.firstconv(image)))
        l3 = self.layer3(l2)
        return l2, l3, self.layer4(l3)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return torch.cat(self.levels(image), dim=1)
