"""A cost-volume stereo network assembled from four exchangeable stages (paper Sec. 1: feature
extraction, cost volume construction, cost aggregation, disparity prediction).

GwcNet, PSMNet and the paper's plug-in variants (ACV, Fast-ACV, VAP) are instances with different
stage modules (``models.gwcnet``, ``models.psmnet``, ``models.plugins``). The stage methods
``features``, ``cost_volume``, ``aggregate`` and ``predict`` are what ``forward`` calls; they mark
their time as the stages of ``modules.stages`` (for ``acvstereo.profiling`` and ``benchmark``).
"""
from __future__ import annotations

import contextlib

import torch
from torch import nn

from ..modules.conv_bn import init_gwc_weights
from ..modules.pipeline_types import Attention, StereoFeatures
from ..modules.stages import in_stage, stage
from ._checks import check_stereo_pair

__all__ = ["CostVolumeNet"]


class CostVolumeNet(nn.Module):
    """``feature_extraction`` (image → :class:`StereoFeatures`), ``volume`` (``has_attention``,
    ``attend`` → attention or None, ``forward`` → 4D volume), ``aggregation`` (volume → list of 1-channel costs) and
    ``prediction`` (costs → disparities).

    Outputs (lists of ``[B,H,W]``): train ``[pred_attention, pred0, ..., predN]`` where
    ``pred_attention`` is present only if ``supervise_attention`` (and attention is not frozen);
    eval ``[predN]`` (``[predN, confidence]`` with ``return_confidence``); attention-only
    ``[pred_attention]``. ``loss_weights`` matches the train outputs.
    """

    def __init__(
        self, feature_extraction: nn.Module, volume: nn.Module, aggregation: nn.Module,
        prediction: nn.Module, *, input_multiple: int, max_disp: int, attention_only: bool = False,
        freeze_attention: bool = False, supervise_attention: bool = False,
        output_weights: tuple[float, ...] = (),
    ) -> None:
        super().__init__()
        if (attention_only or freeze_attention) and not volume.has_attention:
            raise ValueError("this model has no attention branch: attention_only/freeze_attention do not apply")
        if attention_only and freeze_attention:
            raise ValueError("attention_only and freeze_attention cannot both be set (training stages 1 and 2)")
        if attention_only and not supervise_attention:
            raise ValueError("this model's attention is not supervised: attention_only training does not apply")
        self.feature_extraction = feature_extraction
        self.volume = volume
        self.aggregation = aggregation
        self.prediction = prediction
        self.input_multiple = input_multiple
        self.max_disp = max_disp
        self.attention_only = attention_only
        self.freeze_attention = freeze_attention
        self.supervise_attention = supervise_attention
        self.loss_weights = self._loss_weights(output_weights)
        init_gwc_weights(self)

    def _loss_weights(self, output_weights: tuple[float, ...]) -> tuple[float, ...]:
        if self.attention_only:
            return (1.0,)
        if self.supervise_attention and not self.freeze_attention:
            return (0.5, *output_weights)  # paper: lambda_att = 0.5
        return tuple(output_weights)

    @in_stage("features")
    def features(self, left: torch.Tensor, right: torch.Tensor) -> tuple[StereoFeatures, StereoFeatures]:
        """Stage 1: both views' features."""
        return self.feature_extraction(left), self.feature_extraction(right)

    def cost_volume(
        self, left: StereoFeatures, right: StereoFeatures
    ) -> tuple[torch.Tensor | None, Attention | None]:
        """Stage 2: the cost volume (None in attention-only mode) and its attention (or None)."""
        frozen = torch.no_grad() if self.freeze_attention else contextlib.nullcontext()
        with frozen, stage("attention"):
            attention = self.volume.attend(left, right)
        if self.attention_only:
            return None, attention
        with stage("volumes"):
            return self.volume(left, right, attention), attention

    @in_stage("aggregation")
    def aggregate(self, volume: torch.Tensor) -> list[torch.Tensor]:
        """Stage 3: 1-channel costs, every head in training, the last in eval."""
        return self.aggregation(volume)

    @in_stage("regression")  # the plug-in heads up-sample and regress in one
    def predict(
        self, costs: list[torch.Tensor], left: StereoFeatures, right: StereoFeatures,
        attention: Attention | None, size: tuple[int, int], return_confidence: bool = False,
    ) -> list[torch.Tensor]:
        """Stage 4: full-resolution disparities in the output order of the class docstring."""
        if self.attention_only:
            return [self.prediction.attention_disparity(attention, size)]
        if return_confidence:
            return list(self.prediction.disparity_and_confidence(costs[-1], left, right, attention, size))
        outputs = self.prediction(costs, left, right, attention, size)
        if self.training and self.supervise_attention and not self.freeze_attention:
            outputs.insert(0, self.prediction.attention_disparity(attention, size))
        return outputs

    def forward(self, left: torch.Tensor, right: torch.Tensor, return_confidence: bool = False) -> list[torch.Tensor]:
        """Disparities (class docstring); ``return_confidence=True`` (eval, complete model) returns
        ``[disparity, confidence]``, confidence ``[B,H,W]`` in [0, 1] (``StereoMatcher`` asks for it)."""
        check_stereo_pair(left, right, self.input_multiple)
        if return_confidence and (self.training or self.attention_only):
            raise ValueError("return_confidence needs eval mode and the complete model (not attention_only)")
        frozen = torch.no_grad() if self.freeze_attention else contextlib.nullcontext()
        with frozen:
            features_left, features_right = self.features(left, right)
        volume, attention = self.cost_volume(features_left, features_right)
        costs = [] if volume is None else self.aggregate(volume)
        return self.predict(costs, features_left, features_right, attention, tuple(left.shape[-2:]),
                            return_confidence)
