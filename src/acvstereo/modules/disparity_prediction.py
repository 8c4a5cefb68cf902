"""Disparity prediction stages of the plug-in networks: 1-channel costs → full-resolution disparities.

* :class:`SoftArgminPrediction` (GwcNet, PSMNet, ACV): trilinear up-sampling, softmax, soft-argmin.
* :class:`VAPPrediction` (GwcNet-VAP, PSMNet-VAP, paper Tab. "vap"): Volume Attention Propagation
  refines the trilinearly up-sampled volume before the softmax, guided by full-resolution image
  stems of both views. The stem (3x3 convs, 16 channels) is not given by the paper; it is chosen
  here as the smallest Fast-ACVNet-style stem.
* :class:`HypothesisPrediction` (Fast-ACV): top-2 regression over the K hypotheses at 1/4, then
  bilinear up-sampling (values times 4).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .feature_mobilenet import stem_block
from .pipeline_types import Attention, StereoFeatures
from .regression import (
    CONFIDENCE_RADIUS, disparity_regression, predict_disparity, probability_near, upsampled_regression,
)
from .topk_regression import attention_regression, hypothesis_confidence, topk_regression
from .vap import VolumeAttentionPropagation

__all__ = ["SoftArgminPrediction", "VAPPrediction", "HypothesisPrediction"]

_SCALE = 4  # costs live at 1/4 resolution


class SoftArgminPrediction(nn.Module):
    """Each ``[B,1,D/4,H/4,W/4]`` cost → ``[B,H,W]`` by up-sampling to ``max_disp`` levels.

    Every prediction stage is called as ``stage(costs, left, right, attention, size)`` with the
    views' :class:`StereoFeatures` and the cost volume's :class:`Attention` (or None), and has
    ``disparity_and_confidence(cost, left, right, attention, size)`` for the final cost in eval.
    """

    def __init__(self, max_disp: int) -> None:
        super().__init__()
        self.max_disp = max_disp

    def forward(
        self, costs: list[torch.Tensor], left: StereoFeatures, right: StereoFeatures,
        attention: Attention | None, size: tuple[int, int],
    ) -> list[torch.Tensor]:
        return [predict_disparity(cost, self.max_disp, size) for cost in costs]

    def disparity_and_confidence(
        self, cost: torch.Tensor, left: StereoFeatures, right: StereoFeatures,
        attention: Attention | None, size: tuple[int, int],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``[B,H,W]`` disparity and confidence (probability mass within ``CONFIDENCE_RADIUS`` levels
        of it), in row chunks as ACVNet's eval: the full-resolution volume is never held whole."""
        return upsampled_regression(cost, self.max_disp, size, CONFIDENCE_RADIUS)

    def attention_disparity(self, attention: Attention, size: tuple[int, int]) -> torch.Tensor:
        """The supervised attention estimate: the attention logits predicted like a cost."""
        return predict_disparity(attention.logits, self.max_disp, size)


class VAPPrediction(SoftArgminPrediction):
    """Soft-argmin of the VAP-propagated full-resolution volume."""

    def __init__(self, max_disp: int, guidance_channels: int = 16) -> None:
        super().__init__(max_disp)
        self.stem = stem_block(3, guidance_channels, guidance_channels, stride=1)
        self.gamma = nn.Parameter(torch.zeros(1))
        self.beta = nn.Parameter(2 * torch.ones(1))
        self.propagation = VolumeAttentionPropagation()

    def _probability(
        self, cost: torch.Tensor, guides: tuple[torch.Tensor, torch.Tensor], size: tuple[int, int]
    ) -> torch.Tensor:
        """``[B,max_disp,H,W]`` probabilities of the up-sampled, propagated volume."""
        volume = F.interpolate(cost, size=(self.max_disp, *size), mode="trilinear", align_corners=False)
        volume, _ = self.propagation(volume, *guides, self.gamma, self.beta)
        return F.softmax(volume.squeeze(1), dim=1)

    def forward(
        self, costs: list[torch.Tensor], left: StereoFeatures, right: StereoFeatures,
        attention: Attention | None, size: tuple[int, int],
    ) -> list[torch.Tensor]:
        guides = self.stem(left.image), self.stem(right.image)
        return [disparity_regression(self._probability(cost, guides, size)) for cost in costs]

    def disparity_and_confidence(
        self, cost: torch.Tensor, left: StereoFeatures, right: StereoFeatures,
        attention: Attention | None, size: tuple[int, int],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Disparity and confidence of the propagated volume (the full-resolution volume is VAP's input)."""
        probability = self._probability(cost, (self.stem(left.image), self.stem(right.image)), size)
        disparity = disparity_regression(probability)
        return disparity, probability_near(probability, disparity, CONFIDENCE_RADIUS)


def _upsample(disparity: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``[B,1,h,w]`` disparities in 1/4 pixels → ``[B,H,W]`` full-resolution pixels."""
    return F.interpolate(disparity * _SCALE, size=size, mode="bilinear", align_corners=False).squeeze(1)


class HypothesisPrediction(nn.Module):
    """Each ``[B,1,K,H/4,W/4]`` cost over the F2I hypotheses → ``[B,H,W]``."""

    top = 2  # released Fast-ACVNet regression

    def forward(
        self, costs: list[torch.Tensor], left: StereoFeatures, right: StereoFeatures,
        attention: Attention | None, size: tuple[int, int],
    ) -> list[torch.Tensor]:
        disparities = attention.hypotheses.disparities
        return [_upsample(topk_regression(cost.squeeze(1), disparities, self.top), size) for cost in costs]

    def disparity_and_confidence(
        self, cost: torch.Tensor, left: StereoFeatures, right: StereoFeatures,
        attention: Attention | None, size: tuple[int, int],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Fast-ACVNet's confidence: the hypotheses' probability mass within one 1/4-resolution level
        of the estimate, bilinearly up-sampled."""
        disparities = attention.hypotheses.disparities
        estimate = topk_regression(cost.squeeze(1), disparities, self.top)
        confidence = hypothesis_confidence(F.softmax(cost.squeeze(1), dim=1), disparities, estimate)
        confidence = F.interpolate(confidence, size=size, mode="bilinear", align_corners=False)
        return _upsample(estimate, size), confidence.squeeze(1).clamp(0.0, 1.0)

    def attention_disparity(self, attention: Attention, size: tuple[int, int]) -> torch.Tensor:
        """Softmax over the hypotheses' attention logits, weighted sum of the hypotheses."""
        hypotheses = attention.hypotheses
        disparity, _ = attention_regression(attention.logits, hypotheses.indices, hypotheses.disparities)
        return _upsample(disparity.unsqueeze(1), size)
