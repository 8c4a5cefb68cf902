"""Frozen BatchNorm folded into the convolution before it while training (``freeze_bn`` in the fast
precisions).

A BatchNorm on its running statistics is a per-channel affine map, so ``BN(conv(x))`` is the same
convolution with its output channels scaled by ``gamma / sqrt(var + eps)`` and a bias
``beta - mean * gamma / sqrt(var + eps)`` (plus the scaled old bias). Computed from the parameters at
every call, that product is differentiable: the convolution's weights, ``gamma`` and ``beta`` get
the gradients they would get through the separate norm, and the norm's passes over the activations
(forward and backward) disappear. Measured on a 2-core Sapphire Rapids CPU (Fast-ACVNet, batch 2,
256x512, bf16 autocast + channels-last, with the backbone's first blocks frozen): removing those
passes takes the step from 0.90 to 0.75 s.

Pairs are those :func:`acvstereo.fusion.foldable_pairs` finds (a BatchNorm registered straight after
the convolution that feeds it), minus transposed convolutions. Modules keep their parameters, buffers
and state-dict keys: each one's class is swapped for a subclass that computes the fold (the
convolution) or applies only what follows the normalisation (the norm: timm's ``BatchNormAct2d``
keeps its activation). The sums are regrouped, so the trainer folds only in its reduced precisions;
exact fp32 keeps the separate norm.
"""
from __future__ import annotations

import functools

import torch
from torch import nn

from ..fusion import foldable_pairs

__all__ = ["fold_frozen_batchnorm"]

_FOLDABLE_CONVOLUTIONS = (nn.Conv2d, nn.Conv3d)


class _FoldedConvolution:
    """Mixin over a convolution class: its convolution also applies the frozen BatchNorm after it."""

    folded_norm: nn.modules.batchnorm._BatchNorm

    def _conv_forward(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        norm = self.folded_norm
        scale = norm.weight * torch.rsqrt(norm.running_var + norm.eps)
        shift = norm.bias - norm.running_mean * scale
        folded_bias = shift if bias is None else bias * scale + shift
        folded_weight = weight * scale.view(-1, *([1] * (weight.dim() - 1)))
        return super()._conv_forward(x, folded_weight, folded_bias)  # type: ignore[misc]


class _FoldedNorm:
    """Mixin over a BatchNorm class whose convolution applies it: only its dropout and activation
    (timm's ``BatchNormAct2d``) are left."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for name in ("drop", "act"):
            module = getattr(self, name, None)
            if module is not None:
                x = module(x)
        return x


@functools.cache
def _folded_class(mixin: type, base: type) -> type:
    return type(f"Folded{base.__name__}", (mixin, base), {"__module__": __name__})


def fold_frozen_batchnorm(model: nn.Module) -> int:
    """Fold every eval-mode affine BatchNorm of ``model`` into the (non-transposed) convolution just
    before it, in place and differentiably; returns how many. The norms must stay frozen (their
    running statistics are used whatever the module's mode)."""
    folded = 0
    for _, _, conv, norm in foldable_pairs(model):
        if not isinstance(conv, _FOLDABLE_CONVOLUTIONS) or isinstance(conv, _FoldedConvolution) or not norm.affine:
            continue
        conv.__class__ = _folded_class(_FoldedConvolution, type(conv))
        object.__setattr__(conv, "folded_norm", norm)  # a reference, not a submodule: keys unchanged
        norm.__class__ = _folded_class(_FoldedNorm, type(norm))
        folded += 1
    return folded
