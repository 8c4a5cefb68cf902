"""BatchNorm that, at inference, normalises its input in place.

Every BatchNorm here follows the convolution that made its input (``convbn``'s ``nn.Sequential``,
``BasicConv``), so nobody else holds that tensor: without gradients an eval-mode norm writes into it
instead of allocating a second volume-sized tensor. The same CPU kernel runs (``native_batch_norm``
with ``out=`` the input; the transform is element-wise), so the numbers are bit-identical. Measured:
Fast-ACVNet's exact 384x1248 forward peaks at the concatenation stem, whose 44 MB output and its
normalised copy were alive beside the 88 MB compact volume. Training, ``freeze_bn`` (eval mode with
gradients), export, scripting and compilation take the stock forward. Module and key names are
those of ``nn.BatchNorm2d`` / ``nn.BatchNorm3d``, so released checkpoints load unchanged.
"""
from __future__ import annotations

import torch
from torch import nn

__all__ = ["BatchNorm2d", "BatchNorm3d", "eager_inference", "may_overwrite"]


def eager_inference() -> bool:
    """Outside scripting, tracing, compilation and export: where eager-only shortcuts may run."""
    if torch.jit.is_scripting() or torch.jit.is_tracing():
        return False
    return not (torch.compiler.is_compiling() or torch.compiler.is_exporting())


def may_overwrite(x: torch.Tensor) -> bool:
    """Whether a block may write its result into ``x``, a tensor it was handed fresh: no gradients
    are being recorded and the call is eager."""
    return not torch.is_grad_enabled() and eager_inference() and x.layout == torch.strided


class _InPlaceInference:
    """Mixin over ``nn.modules.batchnorm._BatchNorm``: the in-place eval forward described above."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # CPU only: on CUDA the stock eval forward is cuDNN's kernel, whose numbers may differ.
        if self.training or not self.track_running_stats or not may_overwrite(x) or \
                x.device.type != "cpu" or self.weight is None or x.dtype != self.weight.dtype:
            return super().forward(x)
        self._check_input_dim(x)
        empty = x.new_empty(0)
        torch.ops.aten.native_batch_norm.out(
            x, self.weight, self.bias, self.running_mean, self.running_var, False, 0.0, self.eps,
            out=x, save_mean=empty, save_invstd=empty,
        )
        return x


class BatchNorm2d(_InPlaceInference, nn.BatchNorm2d):
    """``nn.BatchNorm2d`` whose eval forward without gradients overwrites its input (same numbers)."""


class BatchNorm3d(_InPlaceInference, nn.BatchNorm3d):
    """``nn.BatchNorm3d`` whose eval forward without gradients overwrites its input (same numbers)."""
