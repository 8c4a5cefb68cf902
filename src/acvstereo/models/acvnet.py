"""ACVNet (Xu et al., "Attention Concatenation Volume for Accurate and Efficient Stereo Matching"),
checkpoint-compatible with the authors' released ``acv.py``.

Module names reproduce the released state-dict keys, so released checkpoints load unchanged:
``acvnet`` (released code, attention branch 32 wide, keys ``dres1_att_``...) and ``acvnet_small``
(first release, the paper's 6.22 M parameters: attention branch 16 wide, keys ``dres1_att``...).
"""
from __future__ import annotations

import contextlib

import torch
from torch import nn

from ..modules.conv_bn import convbn, convbn_3d_pair, init_gwc_weights
from ..modules.feature_resnet import FeatureResNet
from ..modules.hourglass import Hourglass
from ..modules.patch_attention import (
    MAPM_LEVELS,
    attention_concat_volume,
    attention_logits,
    multi_level_patch_volume,
    patch_conv,
)
from ..modules.regression import (
    CONFIDENCE_RADIUS,
    cost_head,
    predict_disparity,
    upsampled_regression,
)
from ..modules.stages import stage
from ..modules.volumes import groupwise_correlation_volume
from ._checks import check_stereo_pair
from .registration import register_model

__all__ = ["ACVNet", "acvnet", "acvnet_small"]

NUM_GROUPS = 40
CONCAT_CHANNELS = 32
AGGREGATION_CHANNELS = 32


class ACVNet(nn.Module):
    """ACVNet: group-wise correlation → MAPM → attention weights that filter a concatenation volume,
    then three-hourglass aggregation and soft-argmin regression.

    Inputs: ImageNet-normalised ``[B,3,H,W]`` left/right images, H and W divisible by 16.
    Outputs (list of ``[B,H,W]``): train ``[pred_attention, pred0, pred1, pred2]``
    (``[pred0, pred1, pred2]`` with ``freeze_attention``), eval ``[pred2]``, attention-only
    ``[pred_attention]`` in both modes.

    Args: ``max_disp`` (multiple of 64; volumes hold ``max_disp // 4`` levels), ``attention_only``
    (training stage 1: attention branch only), ``freeze_attention`` (stage 2: features and attention
    run under ``no_grad``), ``attention_channels`` (32 released, 16 first release) and
    ``attention_key_suffix`` (``"_"`` gives the released ``dres1_att_`` keys, ``""`` the first
    release's ``dres1_att``).
    """

    input_multiple = 16

    def __init__(
        self,
        max_disp: int = 192,
        attention_only: bool = False,
        freeze_attention: bool = False,
        attention_channels: int = 32,
        attention_key_suffix: str = "_",
    ) -> None:
        super().__init__()
        if max_disp <= 0 or max_disp % 64:
            raise ValueError(f"max_disp must be a positive multiple of 64 (hourglass windows), got {max_disp}")
        if attention_only and freeze_attention:
            raise ValueError("attention_only and freeze_attention cannot both be set (training stages 1 and 2)")
        self.max_disp = max_disp
        self.attention_only = attention_only
        self.freeze_attention = freeze_attention
        self._att = f"_att{attention_key_suffix}"

        self.feature_extraction = FeatureResNet()
        self.concatconv = nn.Sequential(
            convbn(FeatureResNet.out_channels, 128, 3, 1, 1, 1), nn.ReLU(inplace=True),
            nn.Conv2d(128, CONCAT_CHANNELS, 1, bias=False),
        )
        self.patch = patch_conv(NUM_GROUPS, 1)
        for index, (groups, dilation) in enumerate(MAPM_LEVELS, start=1):
            self.add_module(f"patch_l{index}", patch_conv(groups, dilation))
        self.add_module(f"dres1{self._att}", convbn_3d_pair(NUM_GROUPS, attention_channels))
        self.add_module(f"dres2{self._att}", Hourglass(attention_channels))
        self.add_module(f"classif{self._att}", cost_head(attention_channels))

        self.dres0 = convbn_3d_pair(CONCAT_CHANNELS * 2, AGGREGATION_CHANNELS, final_relu=True)
        self.dres1 = convbn_3d_pair(AGGREGATION_CHANNELS, AGGREGATION_CHANNELS)
        self.dres2 = Hourglass(AGGREGATION_CHANNELS)
        self.dres3 = Hourglass(AGGREGATION_CHANNELS)
        self.classif0 = cost_head(AGGREGATION_CHANNELS)
        self.classif1 = cost_head(AGGREGATION_CHANNELS)
        self.classif2 = cost_head(AGGREGATION_CHANNELS)
        init_gwc_weights(self)

    @property
    def patch_levels(self) -> list[nn.Conv3d]:
        """The MAPM level convs ``patch_l1..patch_l3``."""
        return [self.get_submodule(f"patch_l{i}") for i in range(1, len(MAPM_LEVELS) + 1)]

    def _attention_part(self, part: str) -> nn.Module:
        return self.get_submodule(f"{part}{self._att}")

    def _features_and_attention(
        self, left: torch.Tensor, right: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        with stage("features"):
            features_left = self.feature_extraction(left)
            features_right = self.feature_extraction(right)
        with stage("volumes"):
            correlation = groupwise_correlation_volume(features_left, features_right, self.max_disp // 4, NUM_GROUPS)
        with stage("attention"):
            patch_volume = multi_level_patch_volume(correlation, self.patch, self.patch_levels)
            logits = attention_logits(
                patch_volume, self._attention_part("dres1"), self._attention_part("dres2"),
                self._attention_part("classif"),
            )
        return features_left, features_right, logits

    def _aggregate(
        self, features_left: torch.Tensor, features_right: torch.Tensor, logits: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        with stage("volumes"):
            volume = attention_concat_volume(
                logits, self.concatconv(features_left), self.concatconv(features_right), self.max_disp // 4
            )
        with stage("aggregation"):
            cost0 = self.dres0(volume)
            cost0 = self.dres1(cost0) + cost0
            out1 = self.dres2(cost0)
            out2 = self.dres3(out1)
        return cost0, out1, out2

    def forward(
        self, left: torch.Tensor, right: torch.Tensor, return_confidence: bool = False
    ) -> list[torch.Tensor]:
        """Disparity maps in the released output order (see the class docstring).

        With ``return_confidence=True`` (eval mode only) returns ``[disparity, confidence]``:
        confidence ``[B,H,W]`` in [0, 1] is the probability mass of the final full-resolution softmax
        distribution over disparity levels within ±2 of the soft-argmin estimate.
        """
        check_stereo_pair(left, right, self.input_multiple)
        if return_confidence and self.training:
            raise ValueError("return_confidence needs eval mode: call model.eval() first")
        size = tuple(left.shape[-2:])
        grad_context = torch.no_grad() if self.freeze_attention else contextlib.nullcontext()
        with grad_context:
            features_left, features_right, logits = self._features_and_attention(left, right)

        if self.training:
            return self._train_outputs(features_left, features_right, logits, size)
        # Eval computes only what it returns, the final head, regressed in row chunks.
        if self.attention_only:
            cost = logits
        else:
            aggregated = self._aggregate(features_left, features_right, logits)[2]
            with stage("aggregation"):
                cost = self.classif2(aggregated)
        radius = CONFIDENCE_RADIUS if return_confidence else None
        with stage("regression"):  # fused with the trilinear up-sampling, in row chunks
            disparity, confidence = upsampled_regression(cost, self.max_disp, size, radius)
        return [disparity, confidence] if return_confidence else [disparity]

    def _train_outputs(
        self, features_left: torch.Tensor, features_right: torch.Tensor, logits: torch.Tensor,
        size: tuple[int, int],
    ) -> list[torch.Tensor]:
        if self.attention_only:
            with stage("regression"):
                return [predict_disparity(logits, self.max_disp, size)]
        cost0, out1, out2 = self._aggregate(features_left, features_right, logits)
        with stage("aggregation"):
            costs = [self.classif0(cost0), self.classif1(out1), self.classif2(out2)]
        with stage("regression"):
            outputs = [predict_disparity(cost, self.max_disp, size) for cost in costs]
            if not self.freeze_attention:
                outputs.insert(0, predict_disparity(logits, self.max_disp, size))
        return outputs


@register_model("acvnet", input_multiple=16)
def acvnet(*, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False) -> ACVNet:
    """ACVNet as released (acv.py): 7.17 M parameters, 32-channel attention branch."""
    return ACVNet(max_disp, attention_only, freeze_attention, attention_channels=32, attention_key_suffix="_")


@register_model("acvnet_small", input_multiple=16)
def acvnet_small(*, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False) -> ACVNet:
    """ACVNet, first release (the paper's 6.22 M parameters): 16-channel attention branch."""
    return ACVNet(max_disp, attention_only, freeze_attention, attention_channels=16, attention_key_suffix="")
