"""The Fast Attention Concatenation Volume as a plug-in cost volume (paper Sec. 3.2, Tab. "vs_cascade").

As in Fast-ACVNet: a normalised 12-group correlation at 1/8 resolution is regularised (here with the
host network's blocks: a 3D conv stem, a GwcNet hourglass and a cost head), interpolated to the
1/4-resolution disparity grid and sharpened by Volume Attention Propagation guided by the
``concat`` features; F2I keeps the K most probable hypotheses, whose probabilities filter a compact
concatenation volume. ``attention_filter=False`` keeps the hypotheses but not the weights: the
cascade cost volume of Tab. "fast_acv_performance".

Not given by the paper (so chosen here, see ``docs/model_zoo.md``): the 1/8 features
(a stride-2 3x3 convbn from the host's features to 96 channels, 12 groups of 8 as Fast-ACVNet) and
the attention branch width.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .compact_volume import compact_concat_volume
from .conv_bn import convbn, convbn_3d_pair
from .f2i import FineToImportantSampler
from .hourglass import Hourglass
from .patch_attention import patch_conv
from .pipeline_types import Attention, StereoFeatures
from .regression import cost_head
from .vap import VolumeAttentionPropagation
from .volumes import groupwise_correlation_volume, l2_normalize_groups

__all__ = ["FastAttentionConcatVolume"]

NUM_GROUPS = 12
GROUP_CHANNELS = 8


class FastAttentionConcatVolume(nn.Module):
    """Fast-ACV over ``k`` of ``num_disp`` (= D/4) levels, from ``source`` features (``"matching"``
    or ``"concat"``) of ``in_channels`` channels."""

    has_attention = True

    def __init__(
        self, num_disp: int, in_channels: int, *, source: str = "matching", k: int = 24,
        attention_channels: int = 20, attention_filter: bool = True,
    ) -> None:
        super().__init__()
        if source not in ("matching", "concat"):
            raise ValueError(f"source must be 'matching' or 'concat', got {source!r}")
        self.num_disp = num_disp
        self.source = source
        self.attention_filter = attention_filter
        self.down_8 = nn.Sequential(
            convbn(in_channels, NUM_GROUPS * GROUP_CHANNELS, 3, 2, 1, 1), nn.ReLU(inplace=True)
        )
        self.patch = patch_conv(NUM_GROUPS, 1)
        self.dres1_att = convbn_3d_pair(NUM_GROUPS, attention_channels)
        # D/8 = 24 levels leave 6 at the hourglass bottom: too few for 4-deep attention windows.
        self.dres2_att = Hourglass(attention_channels, window_attention=False)
        self.classif_att = cost_head(attention_channels)
        self.gamma = nn.Parameter(torch.zeros(1))
        self.beta = nn.Parameter(2 * torch.ones(1))
        self.propagation = VolumeAttentionPropagation()
        self.sampler = FineToImportantSampler(k)

    def _coarse_logits(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        left, right = self.down_8(left), self.down_8(right)
        correlation = groupwise_correlation_volume(
            l2_normalize_groups(left, NUM_GROUPS), l2_normalize_groups(right, NUM_GROUPS),
            self.num_disp // 2, NUM_GROUPS,
        )
        return self.classif_att(self.dres2_att(self.dres1_att(self.patch(correlation))))

    def attend(self, left: StereoFeatures, right: StereoFeatures) -> Attention:
        """VAP-propagated logits ``[B,1,D/4,H/4,W/4]`` and their K F2I hypotheses."""
        coarse = self._coarse_logits(getattr(left, self.source), getattr(right, self.source))
        height, width = left.concat.shape[-2:]
        logits = F.interpolate(coarse, [self.num_disp, height, width], mode="trilinear")
        logits, _ = self.propagation(logits, left.concat, right.concat, self.gamma, self.beta)
        return Attention(logits, self.sampler(logits))

    def forward(self, left: StereoFeatures, right: StereoFeatures, attention: Attention) -> torch.Tensor:
        hypotheses = attention.hypotheses
        weights = hypotheses.probabilities
        if not self.attention_filter:
            weights = torch.ones_like(weights)
        return compact_concat_volume(left.concat, right.concat, hypotheses.disparities, weights)
