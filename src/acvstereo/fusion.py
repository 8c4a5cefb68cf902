"""Inference-only rewrites of the fast precisions: BatchNorm folded into the convolution that feeds
it, then the activation after a convolution fused into it.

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

After folding, an activation applied straight to a convolution's output joins it in one
:class:`~acvstereo.modules.fused_conv.FusedConvActivation` (oneDNN's kernel with the activation as a
post-op on channels-last inputs: 99 → 84 ms for a 3x3x3 conv + ReLU over ACVNet's
``[1, 32, 48, 96, 312]`` volume in bf16): ``convbn`` + ReLU in the hourglasses and heads, MobileNetV2's
conv + BN + ReLU6, ``BasicConv``'s conv + BN + LeakyReLU.
"""
from __future__ import annotations

import torch
from torch import nn

from .modules.basic_conv import LEAKY_SLOPE, BasicConv
from .modules.conv3d import Conv3d
from .modules.fused_conv import FusedConvActivation

__all__ = ["CONVOLUTION_TYPES", "foldable_pairs", "fold_batchnorm", "fuse_conv_activation"]

# Convolutions a FusedConvActivation runs (not transposed ones: no fused kernel for those here).
_PLAIN_CONVS = (nn.Conv2d, Conv3d)

# Every (transposed) 2D / 3D convolution type: what the fast precisions prepare and fold into.
CONVOLUTION_TYPES = (nn.Conv2d, nn.Conv3d, nn.ConvTranspose2d, nn.ConvTranspose3d)
_NORMS = (nn.BatchNorm2d, nn.BatchNorm3d)
_TRANSPOSED = (nn.ConvTranspose2d, nn.ConvTranspose3d)  # weights [in, out / groups, ...]


def _foldable(conv: nn.Module, norm: nn.Module) -> bool:
    if not isinstance(conv, CONVOLUTION_TYPES) or not isinstance(norm, _NORMS) or norm.training:
        return False
    if norm.running_mean is None or conv.out_channels != norm.num_features:
        return False
    return not (isinstance(conv, _TRANSPOSED) and conv.groups != 1)


@torch.no_grad()
def _fold_pair(conv: nn.Module, norm: nn.Module) -> None:
    scale = norm.weight / torch.sqrt(norm.running_var + norm.eps) if norm.affine else torch.rsqrt(
        norm.running_var + norm.eps
    )
    shift = -norm.running_mean * scale + (norm.bias if norm.affine else 0.0)
    channel_dim = 1 if isinstance(conv, _TRANSPOSED) else 0
    shape = [1] * conv.weight.dim()
    shape[channel_dim] = -1
    conv.weight.mul_(scale.view(shape))
    bias = shift if conv.bias is None else conv.bias * scale + shift
    conv.bias = nn.Parameter(bias.to(conv.weight.dtype), requires_grad=False)


class _FoldedNormActivation(nn.Sequential):
    """What is left of a folded BatchNorm with a built-in activation (timm's ``BatchNormAct2d``)."""


def _replacement(norm: nn.Module) -> nn.Module:
    """What is left of a folded BatchNorm: timm's ``BatchNormAct2d`` keeps its drop and activation."""
    act, drop = getattr(norm, "act", None), getattr(norm, "drop", None)
    rest = [m for m in (drop, act) if m is not None and not isinstance(m, nn.Identity)]
    return _FoldedNormActivation(*rest) if rest else nn.Identity()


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


def _activation_name(module: nn.Module) -> str | None:
    """The :data:`~acvstereo.modules.fused_conv.ACTIVATIONS` name of an activation module, if any."""
    if isinstance(module, _FoldedNormActivation):
        module = module[0]
    if type(module) is nn.ReLU:
        return "relu"
    if type(module) is nn.ReLU6:
        return "relu6"
    if type(module) is nn.LeakyReLU and module.negative_slope == LEAKY_SLOPE:
        return "leaky_relu"
    return None


def _conv_slot(module: nn.Module) -> tuple[nn.Module, str] | None:
    """``(module, "0")`` for a folded ``convbn`` (conv, Identity), whose output is its convolution's;
    else ``None``."""
    if isinstance(module, nn.Sequential) and len(module) == 2 and isinstance(module[1], nn.Identity):
        return (module, "0") if type(module[0]) in _PLAIN_CONVS else None
    return None


def fuse_conv_activation(model: nn.Module) -> int:
    """Put every convolution and the activation applied straight to its output into one
    :class:`~acvstereo.modules.fused_conv.FusedConvActivation` (in place; after :func:`fold_batchnorm`).

    Pairs: a convolution (or folded ``convbn``) and an activation module after it in an
    ``nn.Sequential``; a convolution and what is left of the BatchNorm-with-activation folded into it
    (timm's blocks); a ``BasicConv``'s convolution and its LeakyReLU. Returns how many were fused.
    """
    fused = 0
    for parent in list(model.modules()):
        if isinstance(parent, BasicConv):
            fused += _fuse_basic_conv(parent)
            continue
        children = list(parent.named_children())
        for (name, first), (second_name, second) in zip(children, children[1:]):
            activation = _activation_name(second)
            if activation is None or not (isinstance(parent, nn.Sequential) or isinstance(second, _FoldedNormActivation)):
                continue
            slot = (parent, name) if type(first) in _PLAIN_CONVS else _conv_slot(first)
            if slot is not None:
                owner, conv_name = slot
                setattr(owner, conv_name, FusedConvActivation(getattr(owner, conv_name), activation))
                setattr(parent, second_name, nn.Identity())
                fused += 1
    return fused


def _fuse_basic_conv(block: BasicConv) -> int:
    applies_norm = block.use_bn and not isinstance(block.bn, nn.Identity)
    if not block.relu or applies_norm or type(block.conv) not in _PLAIN_CONVS:
        return 0
    block.conv = FusedConvActivation(block.conv, "leaky_relu")
    block.relu = False
    return 1
