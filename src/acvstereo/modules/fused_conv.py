"""oneDNN's fused convolution kernels (the ones inductor uses on CPU) for the fast precisions'
inference: an activation, or a sum and a ReLU, computed as the convolution's post-ops instead of
separate passes over its output.

Both run only where oneDNN runs the convolution anyway: a CPU input already in channels-last layout
(what ``acvstereo.precision.prepare_model`` gives the fast precisions), fp32 or bf16, nothing
recording gradients, outside export and compilation. Anywhere else the same modules compute the
plain expression. The kernels are outside autocast, so they take the weights in the input's dtype.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .basic_conv import LEAKY_SLOPE
from .conv3d import Conv3d, channels_last_route_allowed, onednn_enabled

__all__ = ["ACTIVATIONS", "FusedConvActivation", "conv_add_relu"]

# name -> (the plain function, its oneDNN post-op scalars): the activations the models here use.
ACTIVATIONS = {
    "relu": (lambda x: F.relu(x, inplace=True), []),
    "leaky_relu": (lambda x: F.leaky_relu(x, LEAKY_SLOPE, inplace=True), [LEAKY_SLOPE]),
    "relu6": (lambda x: F.hardtanh(x, 0.0, 6.0, inplace=True), [0.0, 6.0]),
}
_KERNELS = hasattr(torch.ops.mkldnn, "_convolution_pointwise")
_ONEDNN_NAMES = {"relu": "relu", "leaky_relu": "leaky_relu", "relu6": "hardtanh"}


def _fusable(conv: nn.Module, x: torch.Tensor) -> bool:
    if not (_KERNELS and isinstance(conv, (nn.Conv2d, nn.Conv3d)) and conv.padding_mode == "zeros"):
        return False
    if isinstance(conv.padding, str) or x.dtype not in (torch.float32, torch.bfloat16):
        return False
    if x.dtype == torch.bfloat16 and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        return False  # oneDNN has no bf16 kernels below AVX-512 (AVX2 CPUs): the stock ops emulate
    if torch.is_grad_enabled() and (x.requires_grad or conv.weight.requires_grad):
        return False
    return channels_last_route_allowed(x) and onednn_enabled()


def _arguments(conv: nn.Module, x: torch.Tensor) -> tuple:
    bias = None if conv.bias is None else conv.bias.to(x.dtype)
    return (conv.weight.to(x.dtype), bias, list(conv.padding), list(conv.stride), list(conv.dilation), conv.groups)


class FusedConvActivation(nn.Module):
    """A convolution and the activation that follows it, one oneDNN kernel where it can be.

    ``conv`` keeps its module (and the channels-last input hook of the fast precisions);
    ``activation`` is a key of :data:`ACTIVATIONS`. A (1, k, k) ``Conv3d`` keeps its per-plane 2D
    route, faster than any 3D kernel, and applies the activation after it.
    """

    def __init__(self, conv: nn.Module, activation: str) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {activation!r}")
        self.conv = conv
        self.activation = activation

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        plain, scalars = ACTIVATIONS[self.activation]
        per_plane = isinstance(self.conv, Conv3d) and self.conv._is_per_plane()
        if per_plane or not _fusable(self.conv, x):
            return plain(self.conv(x))
        return torch.ops.mkldnn._convolution_pointwise(
            x, *_arguments(self.conv, x), _ONEDNN_NAMES[self.activation], scalars, ""
        )

    def extra_repr(self) -> str:
        return f"activation={self.activation}"


def conv_add_relu(block: nn.Module, x: torch.Tensor, other: torch.Tensor) -> torch.Tensor:
    """``relu(other + block(x))`` for a ``convbn_3d`` ``block`` (a Conv3d and its BatchNorm).

    Once the BatchNorm is folded (``acvstereo.fusion``, the fast precisions), oneDNN computes the
    convolution, the sum and the ReLU in one kernel on ``channels_last_3d`` inputs (the hourglass
    skip connections of ACVNet: 104 → 34 ms each over ``[1, 32, 48, 96, 312]`` in bf16); anywhere
    else it is the plain expression, evaluated in that order.
    """
    conv, norm = block[0], block[1]
    if isinstance(conv, Conv3d) and isinstance(norm, nn.Identity) and _fusable(conv, x):
        other = other.to(x.dtype).contiguous(memory_format=torch.channels_last_3d)
        return torch.ops.mkldnn._convolution_pointwise.binary(
            x, other, *_arguments(conv, x), "add", None, "relu", [], ""
        )
    return F.relu(other + block(x), inplace=True)
