"""Image-guided 3D hourglasses (CoEx-style) used by Fast-ACVNet and Fast-ACVNet+.

One class covers the three released variants; the state-dict keys come out exactly as released:

- ``hourglass(16)`` (both models, aggregation of the compact ACV): two levels from 1/4, head
  ``conv1_up`` (deconv to 1 channel, no BN/activation);
- Fast-ACVNet ``hourglass_att(12)``: two levels from 1/8, head ``conv1_up_`` (deconv + BN + LeakyReLU)
  then ``conv_final`` (3x3x3 conv to 1 channel);
- Fast-ACVNet+ ``hourglass_att(8)``: three levels from 1/4 (aggregations ``agg_0``, ``agg_1``), head
  ``conv1_up``.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from .basic_conv import BasicConv
from .conv3d import Conv3d
from .conv_bn import init_gwc_weights
from .norm import may_overwrite

__all__ = ["ChannelAttention", "GuidedHourglass"]


class ChannelAttention(nn.Module):
    """Released ``channelAtt``: ``volume * sigmoid(conv1x1(BasicConv1x1(image)))``, the image-derived
    gate broadcast over disparities. ``volume`` is ``[B, C, D, H, W]``, ``image`` ``[B, I, H, W]``."""

    def __init__(self, volume_channels: int, image_channels: int) -> None:
        super().__init__()
        self.im_att = nn.Sequential(
            BasicConv(image_channels, image_channels // 2, kernel_size=1, stride=1, padding=0),
            nn.Conv2d(image_channels // 2, volume_channels, 1),
        )
        init_gwc_weights(self)

    def forward(self, volume: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
        gate = torch.sigmoid(self.im_att(image)).unsqueeze(2)
        if may_overwrite(volume):  # every caller hands over a fresh block output (see modules.norm)
            return volume.mul_(gate)
        return gate * volume


def _conv3d(in_channels: int, out_channels: int, kernel_size: int, stride: int) -> BasicConv:
    return BasicConv(
        in_channels, out_channels, is_3d=True, kernel_size=kernel_size, stride=stride,
        padding=kernel_size // 2,
    )


def _deconv3d(in_channels: int, out_channels: int, *, bn_relu: bool = True) -> BasicConv:
    return BasicConv(
        in_channels, out_channels, deconv=True, is_3d=True, bn=bn_relu, relu=bn_relu,
        kernel_size=4, stride=2, padding=1,
    )


class GuidedHourglass(nn.Module):
    """3D encoder-decoder whose every level is gated by image features of the same scale.

    Level ``j`` (``conv{j}``: stride-2 then stride-1 3x3x3 blocks) has ``multipliers[j-1] * C``
    channels and is gated by ``feature_att_<s>`` with ``pyramid[first_level + j]`` (``pyramid`` is
    the left image features at 1/4, 1/8, 1/16, 1/32; ``<s>`` the scale's denominator). Going up,
    ``conv{j}_up`` (4x4x4 deconv) is concatenated with level ``j-1``, reduced by an aggregation
    (1x1x1 then two 3x3x3 blocks) and gated again (``feature_att_up_<s>``). The head maps level 1
    back to the input resolution with a single output channel: ``[B, 1, D, H, W]`` for input
    ``[B, C, D, H, W]`` (D, H, W divisible by ``2 ** len(multipliers)``). A refine head passes
    through C channels at the input resolution first (:meth:`upsampled_volume`, then :meth:`cost`),
    which is how hourglasses are stacked.
    """

    def __init__(
        self,
        in_channels: int,
        pyramid_channels: Sequence[int],
        *,
        first_level: int,
        multipliers: Sequence[int],
        refine_head: bool,
    ) -> None:
        super().__init__()
        widths = [in_channels] + [m * in_channels for m in multipliers]
        depth = len(multipliers)
        self._depth = depth
        self._first_level = first_level
        self._refine_head = refine_head
        for j in range(1, depth + 1):
            self.add_module(f"conv{j}", nn.Sequential(
                _conv3d(widths[j - 1], widths[j], 3, stride=2), _conv3d(widths[j], widths[j], 3, stride=1)
            ))
        for j in range(depth, 1, -1):
            self.add_module(f"conv{j}_up", _deconv3d(widths[j], widths[j - 1]))
        for j in range(depth, 1, -1):
            self.add_module(self._agg_name(j), nn.Sequential(
                _conv3d(2 * widths[j - 1], widths[j - 1], 1, stride=1),
                _conv3d(widths[j - 1], widths[j - 1], 3, stride=1),
                _conv3d(widths[j - 1], widths[j - 1], 3, stride=1),
            ))
        for j in range(1, depth + 1):
            self.add_module(self._att_name(j), ChannelAttention(widths[j], pyramid_channels[first_level + j]))
        for j in range(depth - 1, 0, -1):
            self.add_module(self._att_name(j, up=True), ChannelAttention(widths[j], pyramid_channels[first_level + j]))
        if refine_head:
            self.conv1_up_ = _deconv3d(widths[1], in_channels)
            self.conv_final = Conv3d(in_channels, 1, 3, 1, 1, bias=False)
        else:
            self.conv1_up = _deconv3d(widths[1], 1, bn_relu=False)

    def _agg_name(self, level: int) -> str:
        # Released names: a single aggregation is ``agg``; with several, ``agg_0`` is the deepest.
        return "agg" if self._depth == 2 else f"agg_{self._depth - level}"

    def _att_name(self, level: int, *, up: bool = False) -> str:
        scale = 4 * 2 ** (self._first_level + level)
        return f"feature_att_{'up_' if up else ''}{scale}"

    def _decode(self, volume: torch.Tensor, pyramid: Sequence[torch.Tensor]) -> torch.Tensor:
        """Encoder and decoder: level 1 (half the input resolution, ``multipliers[0] * C`` channels)."""
        levels = []
        x = volume
        for j in range(1, self._depth + 1):
            x = getattr(self, f"conv{j}")(x)
            x = getattr(self, self._att_name(j))(x, pyramid[self._first_level + j])
            levels.append(x)
        for j in range(self._depth, 1, -1):
            x = torch.cat((getattr(self, f"conv{j}_up")(x), levels[j - 2]), dim=1)
            x = getattr(self, self._agg_name(j))(x)
            x = getattr(self, self._att_name(j - 1, up=True))(x, pyramid[self._first_level + j - 1])
        return x

    def upsampled_volume(self, volume: torch.Tensor, pyramid: Sequence[torch.Tensor]) -> torch.Tensor:
        """The ``[B, C, D, H, W]`` volume at the input resolution before ``conv_final`` (refine head
        only): what a stacked hourglass hands to the next one."""
        if not self._refine_head:
            raise ValueError("upsampled_volume needs a refine head (refine_head=True): the plain head "
                             "up-samples straight to one channel")
        return self.conv1_up_(self._decode(volume, pyramid))

    def cost(self, upsampled: torch.Tensor) -> torch.Tensor:
        """The refine head's ``conv_final``: the ``[B, 1, D, H, W]`` cost of :meth:`upsampled_volume`."""
        return self.conv_final(upsampled)

    def forward(self, volume: torch.Tensor, pyramid: Sequence[torch.Tensor]) -> torch.Tensor:
        if self._refine_head:
            return self.cost(self.upsampled_volume(volume, pyramid))
        return self.conv1_up(self._decode(volume, pyramid))
