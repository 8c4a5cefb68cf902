"""The weight gradient of 3×3 and 3×3×3 stride-1 convolutions as matrix products (fp32 CPU training).

oneDNN's AVX2 weight-gradient kernels run at a fraction of their forward's rate (Fast-ACVNet, batch 4,
256×512 on 2 AMD EPYC cores: the 2D 64→64 convolution at 128×256 ~370 ms for its weight gradient
against ~80 ms for its forward; the 3D concatenation stem 32→16 over 24×64×128 ~540 against ~140).
Written out, that gradient is

    dW[o, c, k] = Σ_{n, p} dY[n, o, p] · X[n, c, p + k - 1]      (p, k: the 2 or 3 spatial indices),

and with both tensors zero-padded by one and flattened to rows of channels ``[N·Π(S+2), C]`` every
kernel tap is a matrix product of ``dYᵀ`` with the rows of ``X`` shifted by a constant offset: no
unfolded copy of ``X``. The three taps along the last axis share ``X``'s rows when ``dY``'s rows are
shifted instead, so ``dY`` shifted by +1, 0 and -1 rows side by side (3·O columns, built chunk by
chunk) times the shifted rows of ``X`` gives them in one product: 3 (2D) or 9 (3D) products per
chunk, 3·O rows tall, where this BLAS runs thin products at about half the rate ([16 × K]·[K × 32]
44 GFLOP/s, [48 × K]·[K × 32] 76; docs/training.md). The forward stays oneDNN's; the input
gradient is oneDNN's forward convolution of ``dY`` with the flipped, transposed kernel (the same
sums; the 3D stem's 171 → 158 ms against its backward-data kernel).
"""
from __future__ import annotations

import itertools

import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable

from .modules.conv3d import Conv3d
from .modules.layout import channels_last_format

__all__ = ["shifted_weight_grad", "routes_weight_grad", "conv3x3_forward"]

# Where the products beat oneDNN (alone, batch 4, fp32 forward + backward; docs/training.md): 2D with
# 32 or more input and output channels (0.50-0.91x; 24->24 1.10x, 32->16 1.04x); 3D where oneDNN's
# own GEMM is thin, 16-31 output channels from 32 or more (the stem 32->16: 0.60x; 32->32 0.99x,
# 64->64 1.19x, 24->24 1.11x).
_MIN_CHANNELS = 32
_OUTPUTS_3D = range(16, 32)
# Rows per product: both operands stay in cache across the taps (8,192 measured best of 8k-32k).
_CHUNK_ROWS = 8192


def _padded_channels_last(t: torch.Tensor) -> torch.Tensor:
    """``[N, C, *S]`` -> a contiguous ``[N, *(S+2), C]``, zero-padded by one on both sides of every
    spatial axis."""
    spatial = t.dim() - 2
    padded = t.new_empty(t.shape[0], *(size + 2 for size in t.shape[2:]), t.shape[1])
    padded[(slice(None),) + (slice(1, -1),) * spatial] = t.movedim(1, -1)
    for axis in range(1, 1 + spatial):  # only the border: zeroing all of it first took as long as the copy
        padded.select(axis, 0).zero_()
        padded.select(axis, -1).zero_()
    return padded


def shifted_weight_grad(x: torch.Tensor, grad_out: torch.Tensor) -> torch.Tensor:
    """The weight gradient ``[O, C, 3, 3]`` or ``[O, C, 3, 3, 3]`` (channels-last) of a 3×3 (×3),
    stride-1, padding-1, ungrouped 2D (3D) convolution with input ``x`` ``[N, C, *S]`` and output
    gradient ``grad_out`` ``[N, O, *S]``."""
    spatial, out_channels = x.dim() - 2, grad_out.shape[1]
    x_padded = _padded_channels_last(x)
    x_rows, g_rows = x_padded.view(-1, x.shape[1]), _padded_channels_last(grad_out).view(-1, out_channels)
    strides = [stride // x.shape[1] for stride in x_padded.stride()[1:-1]]  # in rows
    # The first unpadded position's row, and the largest tap offset. Output rows [first, last) hold
    # every unpadded position and one more on each side (the last axis's shifts of dY); the rows of
    # X they are multiplied with stay inside the padded tensor, and the rows outside unpadded
    # positions have a zero gradient.
    margin = sum(strides)
    first, last = margin - 1, x_rows.shape[0] - margin + 1
    offsets = [sum((k - 1) * stride for k, stride in zip(ks, strides))
               for ks in itertools.product(range(3), repeat=spatial - 1)]
    taps = x.new_zeros(len(offsets), 3 * out_channels, x.shape[1])
    g_shifted = x.new_empty(min(_CHUNK_ROWS, last - first), 3, out_channels)
    for start in range(first, last, _CHUNK_ROWS):
        stop = min(start + _CHUNK_ROWS, last)
        rows = stop - start
        for k in range(3):
            g_shifted[:rows, k] = g_rows[start + 1 - k:stop + 1 - k]
        g_t = g_shifted[:rows].view(rows, 3 * out_channels).t()
        for tap, offset in zip(taps, offsets):
            tap.addmm_(g_t, x_rows[start + offset:stop + offset])
    grad = taps.view(*(3,) * spatial, out_channels, x.shape[1]).movedim((-2, -1), (0, 1))
    return grad.contiguous(memory_format=channels_last_format(x.dim()))


def routes_weight_grad(module: nn.Module) -> bool:
    """Whether ``module`` is a convolution whose weight gradient :func:`conv3x3_forward` computes."""
    if type(module) not in (nn.Conv2d, nn.Conv3d, Conv3d):
        return False
    spatial = len(module.kernel_size)
    outputs = module.out_channels
    routed_outputs = outputs in _OUTPUTS_3D if spatial == 3 else outputs >= _MIN_CHANNELS
    return (
        module.kernel_size == (3,) * spatial and module.stride == (1,) * spatial
        and module.padding == (1,) * spatial and module.dilation == (1,) * spatial
        and module.groups == 1 and module.padding_mode == "zeros"
        and module.in_channels >= _MIN_CHANNELS and routed_outputs
    )


def _convolution(spatial: int):
    return F.conv2d if spatial == 2 else F.conv3d


class _Conv3x3(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        return _convolution(x.dim() - 2)(x, weight, bias, padding=1)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        x, weight = ctx.saved_tensors
        spatial = x.dim() - 2
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            flipped = weight.flip(tuple(range(2, 2 + spatial))).transpose(0, 1)
            flipped = flipped.contiguous(memory_format=channels_last_format(x.dim()))
            grad_x = _convolution(spatial)(grad_out, flipped, padding=1)
        if ctx.needs_input_grad[1]:
            grad_w = shifted_weight_grad(x, grad_out)
        if ctx.needs_input_grad[2]:  # False where there is no bias
            grad_b = grad_out.sum((0, *range(2, 2 + spatial)))
        return grad_x, grad_w, grad_b


def conv3x3_forward(self: nn.Conv2d | nn.Conv3d, x: torch.Tensor) -> torch.Tensor:
    """A routed convolution's forward: the same convolution, its gradients by :class:`_Conv3x3`
    where it records gradients in fp32 on the CPU; anywhere else (eval, no grad, autocast, other
    devices) the plain forward."""
    if not (torch.is_grad_enabled() and self.weight.requires_grad and x.device.type == "cpu"
            and x.dtype == torch.float32 and not torch.is_autocast_enabled("cpu")):
        return type(self).forward(self, x)
    return _Conv3x3.apply(x, self.weight, self.bias)
