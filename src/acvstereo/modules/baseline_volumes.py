"""The cost volumes the ACV replaces: GwcNet's combined volume and PSMNet's concatenation volume.

Both follow the released baselines: the concatenation halves are zero where ``x < d`` (left included,
unlike ACVNet). Neither has attention weights (``attend`` returns None).
"""
from __future__ import annotations

import torch
from torch import nn

from .pipeline_types import Attention, StereoFeatures
from .volumes import concat_volume, groupwise_correlation_volume

__all__ = ["ConcatenationVolume", "CombinedVolume"]


class ConcatenationVolume(nn.Module):
    """PSMNet / GC-Net: ``[B, 2C, D/4, H/4, W/4]`` concatenation of the ``concat`` features."""

    has_attention = False

    def __init__(self, num_disp: int) -> None:
        super().__init__()
        self.num_disp = num_disp

    def attend(self, left: StereoFeatures, right: StereoFeatures) -> Attention | None:
        """No attention weights."""
        return None

    def forward(self, left: StereoFeatures, right: StereoFeatures, attention: Attention | None) -> torch.Tensor:
        return concat_volume(left.concat, right.concat, self.num_disp, zero_left_invalid=True)


class CombinedVolume(ConcatenationVolume):
    """GwcNet: group-wise correlation of the ``matching`` features (``num_groups`` channels)
    concatenated with the concatenation volume."""

    def __init__(self, num_disp: int, num_groups: int = 40) -> None:
        super().__init__(num_disp)
        self.num_groups = num_groups

    def forward(self, left: StereoFeatures, right: StereoFeatures, attention: Attention | None) -> torch.Tensor:
        correlation = groupwise_correlation_volume(left.matching, right.matching, self.num_disp, self.num_groups)
        return torch.cat((correlation, super().forward(left, right, attention)), dim=1)
