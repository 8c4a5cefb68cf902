"""The ResNet-like unary features of GwcNet and PSMNet, split into matching and concatenation features.

* GwcNet: matching = ``cat(l2, l3, l4)`` (320 channels), concat = ``lastconv`` of it (12 channels in
  GwcNet-gc, 32 in ACV's concatenation volume).
* PSMNet: matching = ``cat(l2, l4, SPP(l4))`` (64 + 128 + 4 x 32 = 320 channels), concat = ``lastconv``
  of it (32 channels, PSMNet's only output).
"""
from __future__ import annotations

import torch
from torch import nn

from .conv_bn import convbn
from .feature_resnet import FeatureResNet
from .pipeline_types import StereoFeatures
from .spp import SpatialPyramidPooling

__all__ = ["compression_conv", "ResNetStereoFeatures"]

MATCHING_CHANNELS = FeatureResNet.out_channels


def compression_conv(in_channels: int, out_channels: int) -> nn.Sequential:
    """GwcNet/PSMNet ``lastconv``: 3x3 convbn to 128 + ReLU, then a bias-free 1x1 conv."""
    return nn.Sequential(
        convbn(in_channels, 128, 3, 1, 1, 1), nn.ReLU(inplace=True),
        nn.Conv2d(128, out_channels, 1, bias=False),
    )


class ResNetStereoFeatures(nn.Module):
    """``[B,3,H,W]`` image → :class:`StereoFeatures` at 1/4 resolution; ``spp=True`` is PSMNet's."""

    def __init__(self, concat_channels: int, *, spp: bool = False) -> None:
        super().__init__()
        self.backbone = FeatureResNet()
        self.spp = SpatialPyramidPooling() if spp else None
        self.lastconv = compression_conv(MATCHING_CHANNELS, concat_channels)
        self.concat_channels = concat_channels

    def forward(self, image: torch.Tensor) -> StereoFeatures:
        l2, l3, l4 = self.backbone.levels(image)
        levels = (l2, l3, l4) if self.spp is None else (l2, l4, self.spp(l4))
        matching = torch.cat(levels, dim=1)
        return StereoFeatures(matching=matching, concat=self.lastconv(matching), image=image)
