"""Fast-ACVNet feature extraction: timm MobileNetV2 backbone, the FeatUp decoder, and image stems.

The backbone is timm's ``mobilenetv2_100`` split, as released, into ``block0..block4`` (timm blocks
[0:1], [1:2], [2:3], [3:5], [5:6]); the last timm block (320 channels) is not used. Key names are the
same in timm 0.5.4 (the release) and 1.0.x (which folds the ReLU6 into ``bn1``).
"""
from __future__ import annotations

import torch
from torch import nn

from ..errors import AcvStereoError
from .basic_conv import BasicConv, Conv2x
from .conv_bn import init_gwc_weights
from .norm import BatchNorm2d

__all__ = ["MobileNetV2Features", "FeatureUp", "stem_block", "BACKBONE_NAME", "PYRAMID_CHANNELS"]

BACKBONE_NAME = "mobilenetv2_100"
# timm block index where each released stage ends: block0 = blocks[0:1], ..., block4 = blocks[5:6].
_STAGE_ENDS = (1, 2, 3, 5, 6)
# Channels of the backbone outputs at 1/4, 1/8, 1/16, 1/32.
PYRAMID_CHANNELS = (24, 32, 96, 160)


def _timm_backbone(pretrained: bool) -> nn.Module:
    import timm

    if not pretrained:
        return timm.create_model(BACKBONE_NAME, pretrained=False, features_only=True)
    try:
        return timm.create_model(BACKBONE_NAME, pretrained=True, features_only=True)
    except Exception as exc:  # any download failure: no network, no cache, hub error
        first_line = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise AcvStereoError(
            f"could not fetch the ImageNet weights of {BACKBONE_NAME} (pretrained_backbone=True needs "
            f"network access or a timm/Hugging Face cache): {first_line}"
        ) from None


class MobileNetV2Features(nn.Module):
    """MobileNetV2 (timm ``mobilenetv2_100``) returning ``[x4, x8, x16, x32]``: 24, 32, 96 and 160
    channels at 1/4, 1/8, 1/16 and 1/32 of the input. ``pretrained=True`` downloads ImageNet weights
    (network needed; a clear ``AcvStereoError`` otherwise)."""

    def __init__(self, pretrained: bool = False) -> None:
        super().__init__()
        model = _timm_backbone(pretrained)
        self.conv_stem = model.conv_stem
        self.bn1 = model.bn1  # BatchNormAct2d: BN + ReLU6
        starts = (0,) + _STAGE_ENDS[:-1]
        for index, (start, end) in enumerate(zip(starts, _STAGE_ENDS)):
            self.add_module(f"block{index}", nn.Sequential(*model.blocks[start:end]))

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        x2 = self.block0(self.bn1(self.conv_stem(image)))
        x4 = self.block1(x2)
        x8 = self.block2(x4)
        x16 = self.block3(x8)
        x32 = self.block4(x16)
        return [x4, x8, x16, x32]


class FeatureUp(nn.Module):
    """FeatUp decoder: 1/32 -> 1/16 -> 1/8 -> 1/4 with skips; returns ``[x4, x8, x16, x32]`` with
    48, 64, 192 and 160 channels (x32 passes through)."""

    def __init__(self) -> None:
        super().__init__()
        c4, c8, c16, c32 = PYRAMID_CHANNELS
        self.deconv32_16 = Conv2x(c32, c16)
        self.deconv16_8 = Conv2x(2 * c16, c8)
        self.deconv8_4 = Conv2x(2 * c8, c4)
        self.conv4 = BasicConv(2 * c4, 2 * c4, kernel_size=3, stride=1, padding=1)
        init_gwc_weights(self)

    def forward(self, pyramid: list[torch.Tensor]) -> list[torch.Tensor]:
        x4, x8, x16, x32 = pyramid
        x16 = self.deconv32_16(x32, x16)
        x8 = self.deconv16_8(x16, x8)
        x4 = self.conv4(self.deconv8_4(x8, x4))
        return [x4, x8, x16, x32]


def stem_block(in_channels: int, mid_channels: int, out_channels: int, *, stride: int) -> nn.Sequential:
    """``BasicConv`` 3x3 (LeakyReLU, ``stride``), then bias-free 3x3 conv + BN + ReLU.

    The released image stems (``stem_2``, ``stem_4``, ``stem_8``) and ``spx_4`` are this block.
    """
    return nn.Sequential(
        BasicConv(in_channels, mid_channels, kernel_size=3, stride=stride, padding=1),
        nn.Conv2d(mid_channels, out_channels, 3, 1, 1, bias=False),
        BatchNorm2d(out_channels),
        nn.ReLU(),
    )
