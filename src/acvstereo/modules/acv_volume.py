"""The Attention Concatenation Volume as a plug-in cost volume (paper Sec. 3.1, Tab. "acv").

Attention weights from the multi-level patch matching (MAPM) volume of the ``matching`` features
filter a concatenation volume of the ``concat`` features (built as released ACVNet builds it).
``refine=True`` regularises the MAPM volume with ACVNet's attention branch (``dres1_att``,
``dres2_att`` hourglass, ``classif_att``: Gwc-att-hg); ``refine=False`` is Gwc-att, whose attention
logits are the MAPM volume averaged over its groups (paper Fig. "three_acv" (a); the softmax over D
of Eq. 3 is kept, the paper does not say whether Gwc-att drops it).
"""
from __future__ import annotations

import torch
from torch import nn

from .conv_bn import convbn_3d_pair
from .hourglass import Hourglass
from .patch_attention import (
    MAPM_LEVELS,
    attention_filtered_volume,
    attention_logits,
    multi_level_patch_volume,
    patch_conv,
)
from .pipeline_types import Attention, StereoFeatures
from .regression import cost_head
from .volumes import concat_volume, groupwise_correlation_volume

__all__ = ["AttentionConcatVolume"]

NUM_GROUPS = 40


class AttentionConcatVolume(nn.Module):
    """ACV over ``num_disp`` levels; ``attention_channels`` is the attention branch width (16 in the
    paper's ACVNet, 32 in the later release)."""

    has_attention = True

    def __init__(self, num_disp: int, *, refine: bool = True, attention_channels: int = 16) -> None:
        super().__init__()
        self.num_disp = num_disp
        self.patch = patch_conv(NUM_GROUPS, 1)
        self.patch_levels = nn.ModuleList(patch_conv(groups, dilation) for groups, dilation in MAPM_LEVELS)
        self.refine = refine
        if refine:
            self.dres1_att = convbn_3d_pair(NUM_GROUPS, attention_channels)
            self.dres2_att = Hourglass(attention_channels)
            self.classif_att = cost_head(attention_channels)

    def attend(self, left: StereoFeatures, right: StereoFeatures) -> Attention:
        """Attention logits ``[B,1,D/4,H/4,W/4]``."""
        correlation = groupwise_correlation_volume(left.matching, right.matching, self.num_disp, NUM_GROUPS)
        patch_volume = multi_level_patch_volume(correlation, self.patch, self.patch_levels)
        if not self.refine:
            return Attention(patch_volume.mean(dim=1, keepdim=True))
        return Attention(attention_logits(patch_volume, self.dres1_att, self.dres2_att, self.classif_att))

    def forward(self, left: StereoFeatures, right: StereoFeatures, attention: Attention) -> torch.Tensor:
        concat = concat_volume(left.concat, right.concat, self.num_disp)
        return attention_filtered_volume(attention.logits, concat)
