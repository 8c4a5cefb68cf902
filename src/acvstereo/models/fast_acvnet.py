"""Fast-ACVNet (1/8 correlation + VAP) and Fast-ACVNet+ (1/4 correlation), checkpoint-exact.

Both share the pipeline of the released ``Fast_ACV.py`` / ``Fast_ACV_plus.py``: MobileNetV2 + FeatUp
features with image stems; attention logits over D/4 = 48 disparities at 1/4 resolution (model
specific); F2I keeps the K most probable hypotheses; the compact ACV is aggregated by the guided
hourglass; top-2 regression; superpixel up-sampling. Outputs are full-resolution pixels (times 4).

The paper's Fast-ACV ablation (Tab. "fast_acv_performance") is the same class with two options:
``attention_filter=False`` keeps the F2I hypotheses but not their weights (the cascade cost volume)
and ``num_hourglasses`` stacks guided hourglasses; ``fast_cascade_hg{1,2,3}`` register the rows
without the filter.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import partial

import torch
import torch.nn.functional as F
from torch import nn

from ..modules.basic_conv import BasicConv, Conv2x
from ..modules.compact_volume import compact_concat_volume
from ..modules.conv3d import Conv3d
from ..modules.stages import in_stage, stage
from ..modules.f2i import FineToImportantSampler, Hypotheses
from ..modules.feature_mobilenet import FeatureUp, MobileNetV2Features, stem_block
from ..modules.guided_hourglass import ChannelAttention, GuidedHourglass
from ..modules.superpixel import superpixel_upsample
from ..modules.topk_regression import attention_regression, hypothesis_confidence, topk_regression
from ..modules.vap import VolumeAttentionPropagation
from ..modules.volumes import groupwise_correlation_volume, l2_normalize_groups
from ._checks import check_stereo_pair
from .gwcnet import deep_supervision_weights
from .registration import register_model

__all__ = ["FastACVNet", "FastACVNetPlus", "fast_acvnet", "fast_acvnet_plus", "fast_cascade"]

_SCALE = 4  # the hypotheses live at 1/4 resolution
_REGRESSION_TOP = 2  # released top-k of the final regression
# Released loss weights of the (full-resolution, 1/4) outputs: disparity 1.0, 0.3; attention 0.5, 0.3.
_QUARTER_WEIGHT = 0.3
_ATTENTION_WEIGHT = 0.5


@dataclass
class _ViewFeatures:
    pyramid: list[torch.Tensor]  # 1/4, 1/8, 1/16, 1/32 (stems concatenated where released)
    stem_2: torch.Tensor
    stem_4: torch.Tensor


class _FastACVFamily(nn.Module, ABC):
    """What Fast-ACVNet and Fast-ACVNet+ share; subclasses build the attention logits.

    ``loss_weights`` (one per training output) are the released ``[1.0, 0.3, 0.5, 0.3]``
    (attention-only ``[1.0, 0.3]``), followed by ``(w, 0.3 w)`` for each extra hourglass head, ``w``
    GwcNet's deep-supervision weight of that hourglass (0.7 for the one before the last, then 0.5).
    """

    input_multiple = 32
    pyramid_channels: tuple[int, ...] = ()  # channels of _ViewFeatures.pyramid, per subclass

    def __init__(
        self, *, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False,
        k: int = 24, pretrained_backbone: bool = False, attention_filter: bool = True,
        num_hourglasses: int = 1,
    ) -> None:
        """``k``: F2I hypotheses kept per pixel; ``pretrained_backbone``: ImageNet MobileNetV2 weights
        (downloads; only for training from scratch). ``freeze_attention`` is refused: these models
        train attention-only, then complete.

        Ablation options (the defaults are the released models, keys and numbers unchanged):
        ``attention_filter=False`` concatenates the features at the F2I hypotheses without
        multiplying by their probabilities; ``num_hourglasses`` > 1 puts that many - 1 guided
        hourglasses with refine heads (``stacked_hourglasses.<i>``: deconv to 16 channels, then
        ``conv_final``) before the released ``hourglass``, each feeding its 16-channel volume to the
        next and, in training, its own cost to an extra output."""
        super().__init__()
        if freeze_attention:
            raise ValueError(
                f"{type(self).__name__} has no frozen-attention stage (it trains attention-only, then "
                f"complete); use attention_only=True for stage 1"
            )
        # Both attention hourglasses halve D/4 three times (Fast from D/8 twice); the cost hourglass
        # halves K twice.
        if max_disp % 32 or not 4 <= k <= max_disp // _SCALE or k % 4:
            raise ValueError(
                f"max_disp must be a multiple of 32 and k a multiple of 4 between "
                f"4 and max_disp/4; got max_disp={max_disp}, k={k}"
            )
        if num_hourglasses < 1:
            raise ValueError(f"num_hourglasses must be >= 1, got {num_hourglasses}")
        self.max_disp = max_disp
        self.attention_only = attention_only
        self.attention_filter = attention_filter
        self.loss_weights = self._loss_weights(num_hourglasses)
        self.feature = MobileNetV2Features(pretrained_backbone)
        self.feature_up = FeatureUp()
        self.stem_2 = stem_block(3, 32, 32, stride=2)
        self.stem_4 = stem_block(32, 48, 48, stride=2)
        self.sampler = FineToImportantSampler(k)
        self.concat_feature = nn.Sequential(
            BasicConv(96, 32, kernel_size=3, stride=1, padding=1), nn.Conv2d(32, 16, 3, 1, 1, bias=False)
        )
        self.concat_stem = BasicConv(32, 16, is_3d=True, kernel_size=3, stride=1, padding=1)
        self.concat_feature_att_4 = ChannelAttention(16, self.pyramid_channels[0])
        self.stacked_hourglasses = nn.ModuleList(
            GuidedHourglass(16, self.pyramid_channels, first_level=0, multipliers=(2, 4), refine_head=True)
            for _ in range(num_hourglasses - 1)
        )
        self.hourglass = GuidedHourglass(
            16, self.pyramid_channels, first_level=0, multipliers=(2, 4), refine_head=False
        )
        self.spx_4 = stem_block(96, 24, 24, stride=1)
        self.spx_2 = Conv2x(24, 32)
        self.spx = nn.Sequential(nn.ConvTranspose2d(64, 9, kernel_size=4, stride=2, padding=1))

    def _loss_weights(self, num_hourglasses: int) -> tuple[float, ...]:
        if self.attention_only:
            return (1.0, _QUARTER_WEIGHT)
        weights = [1.0, _QUARTER_WEIGHT, _ATTENTION_WEIGHT, _QUARTER_WEIGHT]
        for weight in deep_supervision_weights(num_hourglasses)[:-1]:
            weights += [weight, round(_QUARTER_WEIGHT * weight, 6)]
        return tuple(weights)

    def _view_features(self, image: torch.Tensor) -> _ViewFeatures:
        pyramid = self.feature_up(self.feature(image))
        stem_2 = self.stem_2(image)
        stem_4 = self.stem_4(stem_2)
        pyramid[0] = torch.cat((pyramid[0], stem_4), dim=1)
        return _ViewFeatures(pyramid, stem_2, stem_4)

    @abstractmethod
    def _attention_logits(
        self, left: _ViewFeatures, right: _ViewFeatures
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Attention logits ``[B, 1, D/4, H/4, W/4]`` and an optional ``[B, 1, H/4, W/4]`` confidence."""

    def _aggregated_costs(self, left: _ViewFeatures, right: _ViewFeatures, hyp: Hypotheses) -> list[torch.Tensor]:
        """The compact ACV over the hypotheses, aggregated: ``[B, K, H/4, W/4]`` costs of the final
        hourglass, then (training only) of each stacked hourglass in order."""
        with stage("volumes"):
            volume = compact_concat_volume(
                self.concat_feature(left.pyramid[0]), self.concat_feature(right.pyramid[0]),
                hyp.disparities, hyp.probabilities if self.attention_filter else None,
            )
        with stage("aggregation"):
            volume = self.concat_feature_att_4(self.concat_stem(volume), left.pyramid[0])
            intermediate = []
            for hourglass in self.stacked_hourglasses:
                volume = hourglass.upsampled_volume(volume, left.pyramid)
                if self.training:
                    intermediate.append(hourglass.cost(volume).squeeze(1))
            return [self.hourglass(volume, left.pyramid).squeeze(1), *intermediate]

    @in_stage("upsampling")
    def _superpixel_weights(self, left: _ViewFeatures) -> torch.Tensor:
        return F.softmax(self.spx(self.spx_2(self.spx_4(left.pyramid[0]), left.stem_2)), dim=1)

    def _cost_prediction(
        self, cost: torch.Tensor, hyp: Hypotheses, spx_weights: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(pred_up [B, H, W], pred [B, 1, H/4, W/4])`` of one ``[B, K, H/4, W/4]`` cost; ``pred_up``
        in full-resolution pixels, ``pred`` in 1/4-resolution pixels."""
        with stage("regression"):
            pred = topk_regression(cost, hyp.disparities, _REGRESSION_TOP)
        with stage("upsampling"):
            return superpixel_upsample(pred, spx_weights) * _SCALE, pred

    def _attention_prediction(
        self, logits: torch.Tensor, hyp: Hypotheses, spx_weights: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(pred_att_up, pred_att)`` in full-resolution pixels and the attention distribution."""
        with stage("regression"):
            pred_att, probabilities = attention_regression(logits, hyp.indices, hyp.disparities)
        with stage("upsampling"):
            pred_att_up = superpixel_upsample(pred_att.unsqueeze(1), spx_weights)
        return pred_att_up * _SCALE, pred_att * _SCALE, probabilities

    def forward(
        self, left: torch.Tensor, right: torch.Tensor, return_confidence: bool = False
    ) -> list[torch.Tensor]:
        """Disparities of ImageNet-normalised ``[B, 3, H, W]`` pairs (H, W divisible by 32).

        Train: ``[pred_up, pred (1/4), pred_att_up, pred_att (1/4)]`` (attention-only:
        ``[pred_att_up, pred_att]``); eval: ``[pred_up]`` (attention-only: ``[pred_att_up]``).
        With ``num_hourglasses`` N > 1 the train list goes on with ``pred{i}_up, pred{i} (1/4)`` of
        stacked hourglass i = 1 .. N - 1 (the released ``hourglass`` gives ``pred_up``/``pred``).

        ``return_confidence=True`` (eval only) returns ``[disparity, confidence]``, confidence
        ``[B, H, W]`` in [0, 1] defined as follows. Over the K hypotheses take the network's final
        distribution (softmax of the aggregated costs; attention-only: softmax of the attention
        logits) and sum the mass of the hypotheses within 1 disparity level (at 1/4 resolution,
        i.e. 4 px) of the 1/4-resolution estimate. Fast-ACVNet multiplies this by the VAP
        confidence ``sigmoid(beta + gamma * variance)``. The 1/4 map is up-sampled with the same
        superpixel weights as the disparity (a convex combination, zero outside the image).
        """
        check_stereo_pair(left, right, self.input_multiple)
        if return_confidence and self.training:
            raise ValueError("return_confidence needs the model in eval mode (call model.eval())")
        with stage("features"):
            left_view, right_view = self._view_features(left), self._view_features(right)
        with stage("attention"):
            logits, vap_confidence = self._attention_logits(left_view, right_view)
            hyp = self.sampler(logits)
        spx_weights = self._superpixel_weights(left_view)

        if self.attention_only:
            pred_att_up, pred_att, distribution = self._attention_prediction(logits, hyp, spx_weights)
            if self.training:
                return [pred_att_up, pred_att]
            disparity, estimate = pred_att_up, pred_att.unsqueeze(1) / _SCALE
        else:
            cost, *intermediate = self._aggregated_costs(left_view, right_view, hyp)
            disparity, pred = self._cost_prediction(cost, hyp, spx_weights)
            if self.training:
                pred_att_up, pred_att, _ = self._attention_prediction(logits, hyp, spx_weights)
                outputs = [disparity, pred.squeeze(1) * _SCALE, pred_att_up, pred_att]
                for extra_cost in intermediate:
                    extra_up, extra = self._cost_prediction(extra_cost, hyp, spx_weights)
                    outputs += [extra_up, extra.squeeze(1) * _SCALE]
                return outputs
            distribution, estimate = F.softmax(cost, dim=1), pred
        if not return_confidence:
            return [disparity]
        with stage("regression"):
            confidence = hypothesis_confidence(distribution, hyp.disparities, estimate)
            if vap_confidence is not None:
                confidence = confidence * vap_confidence
        with stage("upsampling"):
            return [disparity, superpixel_upsample(confidence, spx_weights).clamp(0.0, 1.0)]


class FastACVNet(_FastACVFamily):
    """Fast-ACVNet: 12-group normalised correlation at 1/8, hourglass, trilinear up-sampling to 1/4,
    then Volume Attention Propagation guided by the 1/4 image stems."""

    pyramid_channels = (96, 96, 192, 160)

    def __init__(self, **options) -> None:
        super().__init__(**options)
        self.gamma = nn.Parameter(torch.zeros(1))
        self.beta = nn.Parameter(2 * torch.ones(1))
        self.stem_8 = stem_block(48, 48, 32, stride=2)
        self.patch = Conv3d(12, 12, kernel_size=(1, 3, 3), padding=(0, 1, 1), groups=12, bias=False)
        self.corr_feature_att_8 = ChannelAttention(12, self.pyramid_channels[1])
        self.hourglass_att = GuidedHourglass(
            12, self.pyramid_channels, first_level=1, multipliers=(2, 4), refine_head=True
        )
        self.propagation = VolumeAttentionPropagation()

    def _view_features(self, image: torch.Tensor) -> _ViewFeatures:
        view = super()._view_features(image)
        view.pyramid[1] = torch.cat((view.pyramid[1], self.stem_8(view.stem_4)), dim=1)
        return view

    def _attention_logits(
        self, left: _ViewFeatures, right: _ViewFeatures
    ) -> tuple[torch.Tensor, torch.Tensor]:
        groups = 12
        with stage("volumes"):
            volume = groupwise_correlation_volume(
                l2_normalize_groups(left.pyramid[1], groups), l2_normalize_groups(right.pyramid[1], groups),
                self.max_disp // 8, groups,
            )
        volume = self.corr_feature_att_8(self.patch(volume), left.pyramid[1])
        coarse = self.hourglass_att(volume, left.pyramid)
        height, width = left.stem_4.shape[-2:]
        logits = F.interpolate(coarse, [self.max_disp // _SCALE, height, width], mode="trilinear")
        return self.propagation(logits, left.stem_4, right.stem_4, self.gamma, self.beta)


class FastACVNetPlus(_FastACVFamily):
    """Fast-ACVNet+: single-channel normalised correlation directly at 1/4 (no VAP), three-level
    guided hourglass; its logits are the attention weights."""

    pyramid_channels = (96, 64, 192, 160)

    def __init__(self, **options) -> None:
        super().__init__(**options)
        self.conv = BasicConv(96, 48, kernel_size=3, padding=1, stride=1)
        self.desc = nn.Conv2d(48, 48, kernel_size=1, padding=0, stride=1)
        self.corr_stem = BasicConv(1, 8, is_3d=True, kernel_size=3, stride=1, padding=1)
        self.corr_feature_att_4 = ChannelAttention(8, self.pyramid_channels[0])
        self.hourglass_att = GuidedHourglass(
            8, self.pyramid_channels, first_level=0, multipliers=(2, 4, 6), refine_head=False
        )

    def _attention_logits(self, left: _ViewFeatures, right: _ViewFeatures) -> tuple[torch.Tensor, None]:
        match_left = l2_normalize_groups(self.desc(self.conv(left.pyramid[0])), 1)
        match_right = l2_normalize_groups(self.desc(self.conv(right.pyramid[0])), 1)
        with stage("volumes"):
            volume = groupwise_correlation_volume(match_left, match_right, self.max_disp // _SCALE, 1)
        volume = self.corr_feature_att_4(self.corr_stem(volume), left.pyramid[0])
        return self.hourglass_att(volume, left.pyramid), None


@register_model("fast_acvnet", input_multiple=32)
def fast_acvnet(**kwargs) -> FastACVNet:
    """Fast-ACVNet (1/8 correlation + VAP, F2I top-k, 3.08 M params)."""
    return FastACVNet(**kwargs)


@register_model("fast_acvnet_plus", input_multiple=32)
def fast_acvnet_plus(**kwargs) -> FastACVNetPlus:
    """Fast-ACVNet+ (1/4 correlation, no VAP, F2I top-k, 3.20 M params)."""
    return FastACVNetPlus(**kwargs)


def fast_cascade(num_hourglasses: int, **kwargs) -> FastACVNet:
    """Fast-ACVNet without the attention filter (the paper's cascade cost volume: the F2I
    hypotheses are kept, their probabilities do not weight the volume) and ``num_hourglasses``
    stacked guided hourglasses. ``fast_cascade_hg1`` has Fast-ACVNet's keys and parameters."""
    return FastACVNet(attention_filter=False, num_hourglasses=num_hourglasses, **kwargs)


for _count in (1, 2, 3):
    register_model(
        f"fast_cascade_hg{_count}", input_multiple=32,
        description=f"Fast-ACV without attention filter (cascade volume), {_count} guided hourglass(es)",
    )(partial(fast_cascade, _count))
