"""Training loss of the released code: weighted smooth L1 over the model's outputs.

A stage without ``loss_weights`` uses :func:`default_loss_weights`: the released weights for the
four reference models, otherwise the model's own ``loss_weights`` attribute.

Every output is compared on the pixels ``0 < gt < max_disp`` with ``F.smooth_l1_loss`` (beta 1,
mean over those pixels). Outputs smaller than the ground truth (Fast-ACVNet's 1/4 maps) are compared
with the ground truth down-sampled by nearest neighbour; its values are *not* divided by 4 because
the models already return those maps in full-resolution pixels (the released ``disparity_low`` is a
``cv2.INTER_NEAREST`` resize, which picks the same pixels as ``F.interpolate(mode="nearest")``).
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "REFERENCE_LOSS_WEIGHTS",
    "training_mode",
    "reference_loss_weights",
    "default_loss_weights",
    "valid_disparity_mask",
    "ground_truth_like",
    "masked_smooth_l1",
    "multi_output_loss",
]

# Per model family and training mode, the released loss weights in the model's output order.
# Fast-ACVNet(+) attention-only training zips its 2 outputs with the 4 weights of the complete
# model, hence [1.0, 0.3] (released code; the paper gives no separate weights).
REFERENCE_LOSS_WEIGHTS: dict[str, dict[str, tuple[float, ...]]] = {
    "acvnet": {
        "attention_only": (1.0,),
        "freeze_attention": (0.5, 0.7, 1.0),
        "full": (0.5, 0.5, 0.7, 1.0),
    },
    "fast_acvnet": {
        "attention_only": (1.0, 0.3),
        "full": (1.0, 0.3, 0.5, 0.3),
    },
}
_FAMILY = {
    "acvnet": "acvnet",
    "acvnet_small": "acvnet",
    "fast_acvnet": "fast_acvnet",
    "fast_acvnet_plus": "fast_acvnet",
}


def training_mode(attention_only: bool, freeze_attention: bool) -> str:
    """The key of :data:`REFERENCE_LOSS_WEIGHTS` for a stage's flags."""
    if attention_only:
        return "attention_only"
    return "freeze_attention" if freeze_attention else "full"


def reference_loss_weights(
    model_name: str, attention_only: bool = False, freeze_attention: bool = False
) -> tuple[float, ...] | None:
    """The released weights for ``model_name`` in that mode; None for a model or mode without them."""
    family = _FAMILY.get(model_name)
    if family is None:
        return None
    return REFERENCE_LOSS_WEIGHTS[family].get(training_mode(attention_only, freeze_attention))


def default_loss_weights(
    model_name: str, model: nn.Module, attention_only: bool = False, freeze_attention: bool = False
) -> tuple[float, ...] | None:
    """The weights of a stage whose config gives none: :func:`reference_loss_weights` for the
    reference models, else ``model.loss_weights`` (one per training output of ``model``, built in
    the stage's mode); None if there are neither."""
    reference = reference_loss_weights(model_name, attention_only, freeze_attention)
    if reference is not None:
        return reference
    own = getattr(model, "loss_weights", None)
    return None if own is None else tuple(float(weight) for weight in own)


def valid_disparity_mask(gt: torch.Tensor, max_disp: float) -> torch.Tensor:
    """Pixels that count in the loss: ``0 < gt < max_disp``."""
    return (gt > 0) & (gt < max_disp)


def ground_truth_like(gt: torch.Tensor, prediction: torch.Tensor) -> torch.Tensor:
    """``gt`` ``[B,H,W]`` at the prediction's resolution (nearest, values unchanged)."""
    if gt.shape[-2:] == prediction.shape[-2:]:
        return gt
    return F.interpolate(gt.unsqueeze(1), size=prediction.shape[-2:], mode="nearest").squeeze(1)


def masked_smooth_l1(prediction: torch.Tensor, gt: torch.Tensor, max_disp: float) -> torch.Tensor:
    """Smooth L1 (beta 1, mean) of one output on the valid pixels of ``gt`` at its resolution.

    Zero (with a gradient path) when no pixel is valid, instead of the NaN of an empty mean.
    The released mean over the selected pixels, taken as a masked sum over all of them: a boolean
    selection costs an index pass forward and a scatter backward (four outputs of 4×256×512 on 2
    AMD EPYC cores: 61 → 11 ms for loss and gradient). Unknown ground truth (any value, NaN too) is
    replaced before the difference, so it reaches neither the loss nor the gradient.
    """
    gt = ground_truth_like(gt, prediction)
    mask = valid_disparity_mask(gt, max_disp)
    target = torch.where(mask, gt, torch.zeros_like(gt)).float()
    per_pixel = F.smooth_l1_loss(prediction.float(), target, beta=1.0, reduction="none")
    return torch.where(mask, per_pixel, torch.zeros_like(per_pixel)).sum() / mask.sum().clamp_min(1)


def multi_output_loss(
    outputs: Sequence[torch.Tensor], gt: torch.Tensor, weights: Sequence[float], max_disp: float
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """The weighted sum of :func:`masked_smooth_l1` over the outputs, and each (unweighted) term."""
    if len(outputs) != len(weights):
        raise ValueError(
            f"the model returned {len(outputs)} outputs but {len(weights)} loss weights are configured"
        )
    terms = [masked_smooth_l1(output, gt, max_disp) for output in outputs]
    total = sum(weight * term for weight, term in zip(weights, terms))
    return total, terms
