"""The weight gradient of 3×3 stride-1 2D convolutions as nine matrix products (fp32 CPU training).

oneDNN's AVX2 weight-gradient kernel for channels-last 2D convolutions runs at a fraction of its
forward's rate (Fast-ACVNet, batch 4, 256×512 on 2 AMD EPYC cores: the 64→64 convolution at 128×256
takes ~370 ms for its weight gradient against ~80 ms for its forward). Written out, that gradient is

    dW[o, c, ky, kx] = Σ_{n, y, x} dY[n, o, y, x] · X[n, c, y + ky - 1, x + kx - 1],

and with both tensors zero-padded by one pixel and flattened to rows of channels ``[N·(H+2)·(W+2), C]``
every kernel tap is one matrix product of ``dYᵀ`` with the rows of ``X`` shifted by a constant
offset: no unfolded copy, nine BLAS calls (there 1.3–2.1× faster alone for 32–192 channels, a whole
training step 0.90–0.92×; docs/training.md). The forward and the input gradient stay oneDNN's.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable

__all__ = ["shifted_weight_grad", "routes_weight_grad", "conv3x3_forward"]

# Below this many input and output channels the products are too thin to beat oneDNN.
_MIN_CHANNELS = 32


def _padded_rows(t: torch.Tensor) -> torch.Tensor:
    """``[N, C, H, W]`` -> ``[N·(H+2)·(W+2), C]``, zero-padded by one pixel on every side."""
    n, c, h, w = t.shape
    rows = t.new_zeros(n, h + 2, w + 2, c)
    rows[:, 1:h + 1, 1:w + 1] = t.permute(0, 2, 3, 1)
    return rows.view(-1, c)


def shifted_weight_grad(x: torch.Tensor, grad_out: torch.Tensor) -> torch.Tensor:
    """The weight gradient ``[O, C, 3, 3]`` (channels-last) of a 3×3, stride-1, padding-1, ungrouped
    convolution with input ``x`` ``[N, C, H, W]`` and output gradient ``grad_out`` ``[N, O, H, W]``."""
    x_rows, g_rows = _padded_rows(x), _padded_rows(grad_out)
    row = x.shape[3] + 2
    # Output rows outside [first, last) are padding (zero gradient); inside, every shifted input row
    # stays within the padded image of the same sample.
    first, last = row + 1, x_rows.shape[0] - row - 1
    g_t = g_rows[first:last].t()
    taps = x.new_empty(3, 3, grad_out.shape[1], x.shape[1])
    for ky in range(3):
        for kx in range(3):
            shift = (ky - 1) * row + (kx - 1)
            torch.mm(g_t, x_rows[first + shift:last + shift], out=taps[ky, kx])
    return taps.permute(2, 3, 0, 1).contiguous(memory_format=torch.channels_last)


def routes_weight_grad(module: nn.Module) -> bool:
    """Whether ``module`` is a convolution whose weight gradient :func:`conv3x3_forward` computes."""
    return (
        type(module) is nn.Conv2d and module.kernel_size == (3, 3) and module.stride == (1, 1)
        and module.padding == (1, 1) and module.dilation == (1, 1) and module.groups == 1
        and module.padding_mode == "zeros"
        and min(module.in_channels, module.out_channels) >= _MIN_CHANNELS
    )


class _Conv3x3(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        return F.conv2d(x, weight, bias, padding=1)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        x, weight = ctx.saved_tensors
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            grad_x = torch.ops.aten.convolution_backward(
                grad_out, x, weight, None, [1, 1], [1, 1], [1, 1], False, [0, 0], 1, [True, False, False])[0]
        if ctx.needs_input_grad[1]:
            grad_w = shifted_weight_grad(x, grad_out)
        if ctx.needs_input_grad[2]:  # False where there is no bias
            grad_b = grad_out.sum((0, 2, 3))
        return grad_x, grad_w, grad_b


def conv3x3_forward(self: nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
    """A routed Conv2d's forward: the same convolution, its weight gradient by
    :func:`shifted_weight_grad` where it records gradients in fp32 on the CPU; anywhere else (eval,
    no grad, autocast, other devices) the plain forward."""
    if not (torch.is_grad_enabled() and self.weight.requires_grad and x.device.type == "cpu"
            and x.dtype == torch.float32 and not torch.is_autocast_enabled("cpu")):
        return nn.Conv2d.forward(self, x)
    return _Conv3x3.apply(x, self.weight, self.bias)
