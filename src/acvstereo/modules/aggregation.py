"""Cost aggregation networks: a 3D conv stem, stacked hourglasses and one cost head per output.

* :class:`StackedHourglassAggregation` (GwcNet, ACVNet): ``dres0``, residual ``dres1``, then
  ``num_hourglasses`` hourglasses in sequence (no residual between them); heads after ``dres1`` and
  after every hourglass. ``window_attention`` selects ACVNet's hourglass.
* :class:`PSMAggregation` (PSMNet stackhourglass): hourglasses share skips and add ``cost0``; head
  outputs are cumulative (each adds the previous head's cost).

Both return 1-channel costs ``[B,1,D,H,W]``: every head in training, the last one in eval.
"""
from __future__ import annotations

import torch
from torch import nn

from .conv_bn import convbn_3d_pair
from .hourglass import Hourglass
from .psm_hourglass import PSMHourglass
from .regression import cost_head

__all__ = ["StackedHourglassAggregation", "PSMAggregation"]


def _stem(in_channels: int, channels: int) -> tuple[nn.Sequential, nn.Sequential]:
    return convbn_3d_pair(in_channels, channels, final_relu=True), convbn_3d_pair(channels, channels)


class StackedHourglassAggregation(nn.Module):
    """GwcNet/ACVNet aggregation of a ``[B,in,D,H,W]`` volume."""

    def __init__(
        self, in_channels: int = 64, channels: int = 32, num_hourglasses: int = 3, *,
        window_attention: bool = False,
    ) -> None:
        super().__init__()
        if num_hourglasses < 0:
            raise ValueError(f"num_hourglasses must be >= 0, got {num_hourglasses}")
        self.dres0, self.dres1 = _stem(in_channels, channels)
        self.hourglasses = nn.ModuleList(
            Hourglass(channels, window_attention=window_attention) for _ in range(num_hourglasses)
        )
        self.heads = nn.ModuleList(cost_head(channels) for _ in range(num_hourglasses + 1))

    def forward(self, volume: torch.Tensor) -> list[torch.Tensor]:
        cost = self.dres0(volume)
        volumes = [self.dres1(cost) + cost]
        for hourglass in self.hourglasses:
            volumes.append(hourglass(volumes[-1]))
        if not self.training:
            return [self.heads[-1](volumes[-1])]
        return [head(aggregated) for head, aggregated in zip(self.heads, volumes)]


class PSMAggregation(nn.Module):
    """PSMNet aggregation of a ``[B,in,D,H,W]`` volume (one head per hourglass)."""

    def __init__(self, in_channels: int = 64, channels: int = 32, num_hourglasses: int = 3) -> None:
        super().__init__()
        if num_hourglasses < 1:
            raise ValueError(f"PSMNet aggregation needs at least one hourglass, got {num_hourglasses}")
        self.dres0, self.dres1 = _stem(in_channels, channels)
        self.hourglasses = nn.ModuleList(PSMHourglass(channels) for _ in range(num_hourglasses))
        self.heads = nn.ModuleList(cost_head(channels) for _ in range(num_hourglasses))

    def forward(self, volume: torch.Tensor) -> list[torch.Tensor]:
        cost0 = self.dres0(volume)
        cost0 = self.dres1(cost0) + cost0
        x, presqu, postsqu, total = cost0, None, None, None
        costs = []
        for hourglass, head in zip(self.hourglasses, self.heads):
            out, pre, postsqu = hourglass(x, presqu, postsqu)
            presqu = pre if presqu is None else presqu  # released: every later hourglass gets pre1
            x = out + cost0
            total = head(x) if total is None else head(x) + total
            costs.append(total)
        return costs if self.training else costs[-1:]
