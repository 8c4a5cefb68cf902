"""From a cost volume to disparity: the 3D classification head, trilinear up-sampling to full
resolution, softmax over disparities and soft-argmin regression (plus a confidence measure)."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .conv_bn import convbn_3d

__all__ = [
    "cost_head",
    "disparity_regression",
    "disparity_probability",
    "predict_disparity",
    "probability_near",
]


def cost_head(channels: int) -> nn.Sequential:
    """``convbn_3d`` + ReLU + bias-free Conv3d to one channel: ``[B,C,D,H,W]`` → costs ``[B,1,D,H,W]``."""
    return nn.Sequential(
        convbn_3d(channels, channels, 3, 1, 1), nn.ReLU(inplace=True),
        nn.Conv3d(channels, 1, 3, padding=1, bias=False),
    )


def disparity_regression(probability: torch.Tensor) -> torch.Tensor:
    """Soft-argmin: ``sum_d p(d) * d`` over dim 1 of ``[B,D,H,W]`` with d = 0..D-1 → ``[B,H,W]``."""
    values = torch.arange(probability.shape[1], dtype=probability.dtype, device=probability.device)
    return torch.sum(probability * values.view(1, -1, 1, 1), dim=1)


def disparity_probability(cost: torch.Tensor, max_disp: int, size: tuple[int, int]) -> torch.Tensor:
    """Trilinear up-sampling (align_corners=False) of ``[B,1,D',h,w]`` costs to ``[B, max_disp, H, W]``,
    then softmax over disparities."""
    upsampled = F.interpolate(cost, size=(max_disp, *size), mode="trilinear", align_corners=False)
    return F.softmax(upsampled.squeeze(1), dim=1)


def predict_disparity(cost: torch.Tensor, max_disp: int, size: tuple[int, int]) -> torch.Tensor:
    """The released prediction: up-sample → softmax → soft-argmin; ``[B,1,D',h,w]`` → ``[B,H,W]``."""
    return disparity_regression(disparity_probability(cost, max_disp, size))


def probability_near(probability: torch.Tensor, disparity: torch.Tensor, radius: float = 2.0) -> torch.Tensor:
    """Confidence ``[B,H,W]`` in [0, 1]: the probability mass of ``[B,D,H,W]`` on disparity levels
    within ``radius`` of ``disparity`` (``|d - disparity| <= radius``)."""
    values = torch.arange(probability.shape[1], dtype=probability.dtype, device=probability.device)
    near = (values.view(1, -1, 1, 1) - disparity.unsqueeze(1)).abs() <= radius
    return (probability * near).sum(dim=1).clamp_(0.0, 1.0)
