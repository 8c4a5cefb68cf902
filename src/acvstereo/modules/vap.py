"""Volume Attention Propagation (VAP), Fast-ACVNet's content- and confidence-aware interpolation.

Paper, Sec. "Volume Attention Propagation", Eqs. 5-9 (numbered as in the LaTeX source):

- Eq. 5, matching score ``S_m(i) = <F_l(i), F_r(i - D_m(i))>`` of each sampled neighbour disparity
  (released: the channel *mean* of the product, on the 48-channel ``stem_4`` features);
- Eq. 6, uncertainty ``U(i) = sum_d P_d(i) (d - D(i))^2`` of the interpolated volume's softmax;
- Eq. 7, confidence from learned scalars (released: ``beta + gamma * U``, top-level parameters);
- Eq. 8, weight ``W_m(i) = S_m(i) * sigmoid(C_m(i))``;
- Eq. 9, ``V_p(i, d) = sum_m V_m(i, d) softmax_m(W_m(i))``, the propagated logit volume.

The paper describes a "+"-shaped (cross) neighbourhood; the released code, which wins here, samples a
diagonal X: (dy, dx) = (-1,-1), (0,0), (+1,+1), (+1,-1), (-1,+1), with replicate padding.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..precision import full_precision
from .compact_volume import warp_right_features

__all__ = ["NEIGHBOUR_OFFSETS", "sample_neighbours", "disparity_moments", "VolumeAttentionPropagation"]

# (dy, dx) of the released one-hot sampling filters, in their order (a diagonal X, see above).
NEIGHBOUR_OFFSETS = ((-1, -1), (0, 0), (1, 1), (1, -1), (-1, 1))


def sample_neighbours(x: torch.Tensor) -> torch.Tensor:
    """``[B, C, H, W]`` -> ``[B, 5, C, H, W]``: entry ``m`` at ``(y, x)`` is the input at
    ``(y + dy_m, x + dx_m)`` (``NEIGHBOUR_OFFSETS``), borders replicated."""
    height, width = x.shape[-2:]
    padded = F.pad(x, (1, 1, 1, 1), mode="replicate")
    return torch.stack(
        [padded[..., 1 + dy:1 + dy + height, 1 + dx:1 + dx + width] for dy, dx in NEIGHBOUR_OFFSETS],
        dim=1,
    )


def disparity_moments(probabilities: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and variance (Eq. 6) of ``[B, D, H, W]`` distributions over disparities ``0..D-1``;
    both ``[B, 1, H, W]``."""
    levels = torch.arange(probabilities.shape[1], dtype=probabilities.dtype, device=probabilities.device)
    levels = levels.view(1, -1, 1, 1)
    mean = (probabilities * levels).sum(dim=1, keepdim=True)
    variance = (probabilities * (levels - mean) ** 2).sum(dim=1, keepdim=True)
    return mean, variance


class VolumeAttentionPropagation(nn.Module):
    """Propagate confident, well-matching neighbours' logits into each pixel of an interpolated volume.

    Parameter-free: the learned ``gamma``/``beta`` (Eq. 7) live on the model, where released
    checkpoints keep them, and are passed in.
    """

    @full_precision
    def forward(
        self,
        logits: torch.Tensor,
        left_features: torch.Tensor,
        right_features: torch.Tensor,
        gamma: torch.Tensor,
        beta: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``logits`` ``[B, 1, D, H, W]``; features ``[B, C, H, W]`` at the same resolution.

        Returns the propagated logits ``[B, 1, D, H, W]`` and the confidence
        ``sigmoid(beta + gamma * variance)`` ``[B, 1, H, W]`` of the input volume.
        """
        disparity, variance = disparity_moments(F.softmax(logits.squeeze(1), dim=1))
        confidence = torch.sigmoid(beta + gamma * variance)
        sampled_confidence = sample_neighbours(confidence).squeeze(2)
        sampled_disparity = sample_neighbours(disparity).squeeze(2)
        warped = warp_right_features(right_features, sampled_disparity)
        strength = (left_features.unsqueeze(2) * warped).mean(dim=1)
        weights = F.softmax(strength * sampled_confidence, dim=1)
        propagated = (sample_neighbours(logits.squeeze(1)) * weights.unsqueeze(2)).sum(dim=1, keepdim=True)
        return propagated, confidence
