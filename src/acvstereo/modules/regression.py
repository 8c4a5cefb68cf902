"""From a cost volume to disparity: the 3D classification head, trilinear up-sampling to full
resolution, softmax over disparities and soft-argmin regression (plus a confidence measure).

Inference uses :func:`upsampled_regression`, which never holds the full-resolution ``[D,H,W]``
volume: trilinear interpolation is separable, so the low-resolution costs are interpolated along W
once, then along H and D one chunk of output rows at a time, each chunk softmaxed and regressed.
Per output element the arithmetic is ``F.interpolate``'s (W, then H, then D linear blends). Along W
and D the blend is one matrix product (the interpolation matrix has two taps per row; the other
products are exact zeros; along W 5x faster than gathering the taps), and the softmax and the
soft-argmin share one ``exp`` pass: ``sum_d d e_d / sum_d e_d`` with ``e = exp(v - max v)``, both
sums one more product. That is 5 passes over the full-resolution chunk instead of ~15 (ACVNet at
384x1248: 192 x 479k values).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..precision import full_precision
from .chunking import row_chunks
from .conv3d import Conv3d
from .conv_bn import convbn_3d

__all__ = [
    "CONFIDENCE_RADIUS",
    "cost_head",
    "disparity_regression",
    "disparity_probability",
    "predict_disparity",
    "probability_near",
    "linear_upsampling_taps",
    "linear_upsampling_matrix",
    "upsampled_regression",
]

# Confidence of a soft-argmin estimate = probability mass within this many disparity levels of it.
CONFIDENCE_RADIUS = 2.0
# Elements of one chunk's full-resolution probability volume [B, D, rows, W]: 8 MB fp32, which
# stays in the last-level cache between the passes (measured: 0.18 s for ACVNet at 384x1248 on 2 cores,
# 0.20 s at 32 MB, 0.23 s at 2 MB).
_CHUNK_ELEMENTS = 2 * 1024 * 1024
# exp() of arguments below ~-87 underflows to subnormals and zero through a path ~40x slower than the
# vectorised one (measured: 0.95 s instead of 23 ms for ACVNet's 92M values at 384x1248). Levels
# that far below the maximum weigh < 2e-35 against its 1 in the softmax sums, nothing in fp32, so
# the arguments are clamped here first.
_EXP_FLOOR = -80.0


def cost_head(channels: int) -> nn.Sequential:
    """``convbn_3d`` + ReLU + bias-free Conv3d to one channel: ``[B,C,D,H,W]`` → costs ``[B,1,D,H,W]``."""
    return nn.Sequential(
        convbn_3d(channels, channels, 3, 1, 1), nn.ReLU(inplace=True),
        Conv3d(channels, 1, 3, padding=1, bias=False),
    )


def disparity_regression(probability: torch.Tensor) -> torch.Tensor:
    """Soft-argmin: ``sum_d p(d) * d`` over dim 1 of ``[B,D,H,W]`` with d = 0..D-1 → ``[B,H,W]``."""
    values = torch.arange(probability.shape[1], dtype=probability.dtype, device=probability.device)
    return torch.sum(probability * values.view(1, -1, 1, 1), dim=1)


@full_precision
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


def linear_upsampling_taps(
    in_size: int, out_size: int, device: torch.device | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``F.interpolate``'s linear taps (``align_corners=False``) from ``in_size`` to ``out_size``:
    ``out[i] = in[low[i]] * (1 - frac[i]) + in[high[i]] * frac[i]``. Returns ``(low, high, frac)``."""
    scale = torch.tensor(in_size / out_size, dtype=torch.float32)
    source = ((torch.arange(out_size, dtype=torch.float32) + 0.5) * scale - 0.5).clamp_(min=0)
    low = source.long()
    high = torch.where(low < in_size - 1, low + 1, low)
    return low.to(device), high.to(device), (source - low).to(device)


def _blend(x: torch.Tensor, dim: int, taps: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> torch.Tensor:
    low, high, frac = taps
    shape = [1] * x.dim()
    shape[dim] = -1
    frac = frac.view(shape)
    return x.index_select(dim, low) * (1 - frac) + x.index_select(dim, high) * frac


def linear_upsampling_matrix(in_size: int, out_size: int, device: torch.device | None = None) -> torch.Tensor:
    """The ``[out_size, in_size]`` matrix of :func:`linear_upsampling_taps` (``out = A @ in``)."""
    low, high, frac = linear_upsampling_taps(in_size, out_size, device)
    matrix = torch.zeros(out_size, in_size, device=device)
    rows = torch.arange(out_size, device=device)
    matrix.index_put_((rows, low), 1 - frac)
    matrix.index_put_((rows, high), frac, accumulate=True)  # low == high at the clamped ends: 1
    return matrix


@full_precision
def upsampled_regression(
    cost: torch.Tensor, max_disp: int, size: tuple[int, int], confidence_radius: float | None = None
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``predict_disparity`` (and ``probability_near`` of its distribution) in row chunks.

    ``cost`` ``[B,1,D',h,w]`` → disparity ``[B,H,W]`` and, with ``confidence_radius``, the confidence
    ``[B,H,W]``; equal to the full-volume computation to float rounding, with memory bounded by
    ``_CHUNK_ELEMENTS`` instead of ``B * max_disp * H * W``.
    """
    cost = cost.squeeze(1)
    batch, depth, height, width = cost.shape
    out_h, out_w = size
    device = cost.device
    depth_matrix = linear_upsampling_matrix(depth, max_disp, device)
    levels = torch.arange(max_disp, dtype=cost.dtype, device=device)
    moments = torch.stack((torch.ones_like(levels), levels))  # [2, D]: sum e_d, sum d e_d
    row_taps = linear_upsampling_taps(height, out_h, device)
    along_w = torch.matmul(cost, linear_upsampling_matrix(width, out_w, device).T)  # [B, D', h, W]
    disparities, confidences = [], []
    for rows in row_chunks(out_h, batch * max_disp * out_w, _CHUNK_ELEMENTS):
        along_h = _blend(along_w, 2, tuple(t[rows] for t in row_taps))
        volume = torch.matmul(depth_matrix, along_h.flatten(2))  # [B, D, rows * W]
        volume = volume.sub_(volume.amax(dim=1, keepdim=True)).clamp_(min=_EXP_FLOOR).exp_()
        total, weighted = torch.matmul(moments, volume).unbind(1)
        disparity = (weighted / total).view(batch, -1, out_w)
        disparities.append(disparity)
        if confidence_radius is not None:
            probability = (volume / total.unsqueeze(1)).view(batch, max_disp, -1, out_w)
            confidences.append(probability_near(probability, disparity, confidence_radius))
    disparity = torch.cat(disparities, dim=1)
    return disparity, torch.cat(confidences, dim=1) if confidence_radius is not None else None
