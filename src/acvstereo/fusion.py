"""Inference-only rewrites of the fast precisions: BatchNorm folded into the convolution that feeds
it, then a ReLU that follows a 3D convolution fused into it.

In eval mode ``BN(conv(x)) = conv'(x)`` with ``conv'`` the same convolution, its output channels
scaled by ``gamma / sqrt(var + eps)`` and a bias ``beta - mean * gamma / sqrt(var + eps)`` (plus the
scaled old bias). The BatchNorm pass over the volume disappears: ACVNet has 14 BatchNorm3d over
``[1, 32, 48, 96, 312]`` volumes at 384x1248, ~0.6 s of its bf16 forward on a 2-core CPU. The sums
are regrouped, so this is for ``fp32-fast`` / ``bf16`` only; exact ``fp32`` never folds.

Pairs are found by structure: a BatchNorm registered directly after a convolution in the same parent
module with as many channels (``nn.Sequential(conv, bn)``, ``BasicConv``'s ``conv``/``bn``, timm's
``conv_dw``/``bn2``), which is how every model here applies them; a ``BasicConv`` built with
``bn=False`` owns a BatchNorm it never applies (released keys) and is left alone. The folded
BatchNorm becomes its activation (timm's ``BatchNormAct2d``) or an identity. The tests compare every
registered model with and without folding.

After folding, a ``nn.ReLU`` that directly follows a :class:`~acvstereo.modules.conv3d.Conv3d` in an
``nn.Sequential`` (``convbn_3d`` + ReLU, the hourglasses' and heads' blocks) is applied by that
convolution (``Conv3d.fused_relu``: oneDNN's kernel with the ReLU as a post-op on channels-last
inputs, 99 → 84 ms over ACVNet's ``[1, 32, 48, 96, 312]`` volume in bf16; a separate ReLU anywhere
else).
"""
from __future__ import annotations

import torch
from torch import nn

from .modules.conv3d import Conv3d

__all__ = ["foldable_pairs", "fold_batchnorm", "fuse_conv_relu"]

_CONVS = (nn.Conv2d, nn.Conv3d, nn.ConvTranspose2d, nn.ConvTranspose3d)
_NORMS = (nn.BatchNorm2d, nn.BatchNorm3d)


def _foldable(conv: nn.Module, norm: nn.Module) -> bool:
    if not isinstance(conv, _CONVS) or not isinstance(norm, _NORMS) or norm.training:
        return False
    if norm.running_mean is None or conv.out_channels != norm.num_features:
        return False
    transposed = isinstance(conv, (nn.ConvTranspose2d, nn.ConvTranspose3d))
    return not (transposed and conv.groups != 1)


@torch.no_grad()
def _fold_pair(conv: nn.Module, norm: nn.Module) -> None:
    scale = norm.weight / torch.sqrt(norm.running_var + norm.eps) if norm.affine else torch.rsqrt(
        norm.running_var + norm.eps
    )
    shift = -norm.running_mean * scale + (norm.bias if norm.affine else 0.0)
    channel_dim = 1 if isinstance(conv, (nn.ConvTranspose2d, nn.ConvTranspose3d)) else 0
    shape = [1] * conv.weight.dim()
    shape[channel_dim] = -1
    conv.weight.mul_(scale.view(shape))
    bias = shift if conv.bias is None else conv.bias * scale + shift
    conv.bias = nn.Parameter(bias.to(conv.weight.dtype), requires_grad=False)


def _replacement(norm: nn.Module) -> nn.Module:
    """What is left of a folded BatchNorm: timm's ``BatchNormAct2d`` keeps its drop and activation."""
    act, drop = getattr(norm, "act", None), getattr(norm, "drop", None)
    rest = [m for m in (drop, act) if m is not None and not isinstance(m, nn.Identity)]
    return nn.Sequential(*rest) if rest else nn.Identity()


def foldable_pairs(model: nn.Module) -> list[tuple[nn.Module, str, nn.Module, nn.Module]]:
    """``(parent, norm name, conv, norm)`` of every BatchNorm :func:`fold_batchnorm` would fold."""
    pairs = []
    for parent in model.modules():
        if not getattr(parent, "use_bn", True):  # BasicConv(bn=False): the norm is never applied
            continue
        children = list(parent.named_children())
        for (_, previous), (name, child) in zip(children, children[1:]):
            if _foldable(previous, child):
                pairs.append((parent, name, previous, child))
    return pairs


def fold_batchnorm(model: nn.Module) -> int:
    """Fold every eval-mode BatchNorm into the convolution registered just before it (in place).

    Returns how many were folded. Only for inference: the folded model has no BatchNorm to train.
    """
    pairs = foldable_pairs(model)
    for parent, name, conv, norm in pairs:
        _fold_pair(conv, norm)
        setattr(parent, name, _replacement(norm))
    return len(pairs)


def _final_conv3d(module: nn.Module) -> Conv3d | None:
    """The Conv3d whose output ``module`` returns: itself, or a folded ``convbn_3d`` (conv, Identity)."""
    if isinstance(module, Conv3d):
        return module
    if isinstance(module, nn.Sequential) and len(module) == 2 and isinstance(module[1], nn.Identity):
        return module[0] if isinstance(module[0], Conv3d) else None
    return None


def fuse_conv_relu(model: nn.Module) -> int:
    """Let every Conv3d followed by a ``nn.ReLU`` in an ``nn.Sequential`` apply it (in place; run
    after :func:`fold_batchnorm`). Returns how many were fused."""
    fused = 0
    for parent in list(model.modules()):
        if not isinstance(parent, nn.Sequential):
            continue
        for index in range(len(parent) - 1):
            conv = _final_conv3d(parent[index])
            if conv is not None and not conv.fused_relu and isinstance(parent[index + 1], nn.ReLU):
                conv.fused_relu = True
                parent[index + 1] = nn.Identity()
                fused += 1
    return fused
