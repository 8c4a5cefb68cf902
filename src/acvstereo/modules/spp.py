"""PSMNet's spatial pyramid pooling (SPP): context from average pools of four sizes, up-sampled back."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .conv_bn import convbn

__all__ = ["SpatialPyramidPooling"]

# Released PSMNet pool sizes at 1/4 resolution (branch1..branch4).
POOL_SIZES = (64, 32, 16, 8)


class SpatialPyramidPooling(nn.Module):
    """``[B,C,h,w]`` → ``[B,4*out,h,w]``: per pool size, average pool, 1x1 convbn + ReLU, bilinear
    up-sampling; concatenated smallest pool first (``branch4..branch1``, as released).

    A pool larger than the map (small inputs) is clamped to the map size, so any size works.
    """

    def __init__(self, in_channels: int = 128, out_channels: int = 32) -> None:
        super().__init__()
        for index, _ in enumerate(POOL_SIZES, start=1):
            self.add_module(f"branch{index}", nn.Sequential(
                convbn(in_channels, out_channels, 1, 1, 0, 1), nn.ReLU(inplace=True)
            ))
        self.out_channels = out_channels * len(POOL_SIZES)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        branches = []
        for index, pool in enumerate(POOL_SIZES, start=1):
            kernel = (min(pool, size[0]), min(pool, size[1]))
            pooled = F.avg_pool2d(x, kernel, stride=kernel)
            branch = self.get_submodule(f"branch{index}")(pooled)
            branches.append(F.interpolate(branch, size=size, mode="bilinear", align_corners=False))
        return torch.cat(branches[::-1], dim=1)
