"""``Conv3d`` with the stock convolution's exact numbers, faster at single-pair CPU inference.

PyTorch's dispatch costs most of the Fast-ACVNet forward on a CPU at batch 1, in three places:

- PyTorch runs its native ``slow_conv3d`` instead of oneDNN whenever ``N·C·D·H ≤ 20480``, a rule
  written for 2-D inputs that ignores a cost volume's width (a 32×12×48×156 volume falls under it).
  ``slow_conv3d`` is a column matrix + one GEMM, and it builds the column matrix (27× the input) on
  one thread in freshly faulted memory. We build the same columns with torch's parallel strided
  copy, a few output depth planes at a time into one reused buffer, and run the GEMM on those
  columns: the result is bit-identical and 2–4× faster. Blocks under ~8k columns would be faster
  still, but the BLAS then partitions the sum differently; oneDNN would be fastest but sums in
  another order. Either moves the released checkpoints' Top-K near-ties off the reference fixtures
  (measured: ``fast_acvnet`` real-crop parity 0.9979 → 0.988).
- In ``channels_last_3d`` (the ``fp32-fast`` precision, ``acvstereo.precision``) the native kernel
  is slower still, so channels-last inputs always go to oneDNN: not the stock numbers, but the layout
  was chosen for speed.
- A depthwise (1, k, k) Conv3d (the ACV patch convolutions) is the same computation as a depthwise
  Conv2d over the ``C·D`` planes of a free ``[N, C·D, H, W]`` view, which oneDNN runs 2–3× faster.
  In ``channels_last_3d`` any (1, k, k) Conv3d is a 2D convolution over the free ``[N·D, C, H, W]``
  channels-last view of its depth planes (every dtype, training too): 6× faster dilated.

Apart from that per-plane view, only inference takes these routes: anything recording gradients
keeps the stock path, and so do export, scripting and compilation (the graph then holds the standard convolution). The tests check
bit-identity with ``nn.Conv3d`` on both sides of PyTorch's dispatch rule (``tests/test_conv3d.py``).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .layout import is_channels_last
from .norm import eager_inference

__all__ = ["Conv3d", "channels_last_route_allowed", "onednn_enabled", "stock_uses_slow_conv3d"]


_MIN_CHUNK_COLUMNS = 8192


def _depth_groups(depth: int, plane: int) -> list[tuple[int, int]]:
    """``[start, stop)`` output depth planes per GEMM: each ≥ ``_MIN_CHUNK_COLUMNS`` positions."""
    per_group = max(1, -(-_MIN_CHUNK_COLUMNS // plane))
    starts = list(range(0, depth, per_group))
    if len(starts) > 1 and (depth - starts[-1]) * plane < _MIN_CHUNK_COLUMNS:
        starts.pop()  # a short last group joins the one before it
    return list(zip(starts, starts[1:] + [depth]))


def _inference_route_allowed(x: torch.Tensor, weight: torch.Tensor) -> bool:
    if not eager_inference():
        return False
    if x.device.type != "cpu" or x.dtype != torch.float32 or x.layout != torch.strided:
        return False
    if torch.is_autocast_enabled("cpu"):  # autocast casts inside the stock op only
        return False
    return not (torch.is_grad_enabled() and (x.requires_grad or weight.requires_grad))


def channels_last_route_allowed(x: torch.Tensor) -> bool:
    """A channels-last (2D or 3D) CPU input outside export, scripting and compilation: the fast
    precisions' layout, where the routes here and ``modules.fused_conv`` apply (any dtype)."""
    return eager_inference() and x.device.type == "cpu" and is_channels_last(x)


def onednn_enabled() -> bool:
    return torch.backends.mkldnn.is_available() and torch.backends.mkldnn.enabled


def _in_channels_last_layout(x: torch.Tensor) -> bool:
    """A ``channels_last_3d`` input: the model was prepared for oneDNN's layout (``fp32-fast``)."""
    return is_channels_last(x) and onednn_enabled()


def stock_uses_slow_conv3d(x: torch.Tensor, conv: nn.Conv3d) -> bool:
    """Whether ``F.conv3d`` would dispatch this fp32 CPU convolution to native ``slow_conv3d``.

    PyTorch 2.x's ``ConvParams::use_mkldnn`` for an undilated, ungrouped convolution at batch 1.
    """
    if conv.groups != 1 or any(d != 1 for d in conv.dilation) or x.shape[0] != 1:
        return False
    if not onednn_enabled():
        return True
    kernel_h, kernel_w = conv.kernel_size[1:]
    pointwise_single_thread = (
        all(s == 1 for s in conv.stride) and kernel_h == 1 and kernel_w == 1 and torch.get_num_threads() == 1
    )
    large = (kernel_h > 3 and kernel_w > 3) or x.shape[1] * x.shape[2] * x.shape[3] > 20480
    return pointwise_single_thread or not large


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` with the same parameters, state-dict keys and numbers, faster at CPU inference
    (channels-last inputs: oneDNN's numbers, always)."""

    def _conv_forward(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        if self._is_per_plane() and channels_last_route_allowed(x):
            return self._per_plane(x, weight, bias)
        routable = (
            self.padding_mode == "zeros" and not isinstance(self.padding, str)
            and _inference_route_allowed(x, weight)
        )
        if routable and _in_channels_last_layout(x):
            return torch.ops.aten.mkldnn_convolution(
                x, weight, bias, list(self.padding), list(self.stride), list(self.dilation), self.groups
            )
        if routable and stock_uses_slow_conv3d(x, self):
            return self._column_gemm(x, weight, bias)
        if routable and self._is_depthwise_planar():
            return self._depthwise_planar(x, weight, bias)
        return super()._conv_forward(x, weight, bias)

    def _output_size(self, x: torch.Tensor) -> list[int]:
        return [
            (size + 2 * pad - kernel) // stride + 1
            for size, pad, kernel, stride in zip(x.shape[2:], self.padding, self.kernel_size, self.stride)
        ]

    def _column_gemm(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        """``slow_conv3d``'s column matrix, copied in parallel, and its GEMM over the output positions.

        Large outputs take the GEMM in groups of output depth planes, each of at least
        ``_MIN_CHUNK_COLUMNS`` positions, through one reused column buffer: the whole column matrix
        (27× the input) is never materialised, and fresh memory is slow to fault in. Splitting a
        GEMM's columns leaves each output's sum over the kernel window in the same order; under
        ~8k columns the BLAS may split that sum between threads instead, hence the floor.
        """
        pad_d, pad_h, pad_w = self.padding
        padded = F.pad(x, (pad_w, pad_w, pad_h, pad_h, pad_d, pad_d))
        out_size = self._output_size(x)
        _, s_c, s_d, s_h, s_w = padded.stride()
        window_strides = (s_c, s_d, s_h, s_w)
        position_strides = tuple(s * step for s, step in zip((s_d, s_h, s_w), self.stride))
        matrix = weight.reshape(weight.shape[0], -1)
        out = x.new_empty(1, weight.shape[0], *out_size)
        out_matrix = out.view(weight.shape[0], -1)
        plane = out_size[1] * out_size[2]
        groups = _depth_groups(out_size[0], plane)
        buffer = x.new_empty(matrix.shape[1] * max(stop - start for start, stop in groups) * plane)
        for start, stop in groups:
            window = padded.as_strided(
                (x.shape[1], *self.kernel_size, stop - start, *out_size[1:]),
                (*window_strides, *position_strides),
                padded.storage_offset() + start * position_strides[0],
            )
            columns = buffer[: window.numel()].view(window.shape).copy_(window).view(matrix.shape[1], -1)
            target = out_matrix[:, start * plane : stop * plane]
            if bias is None:
                torch.mm(matrix, columns, out=target)
            else:
                torch.addmm(bias[:, None], matrix, columns, out=target)
        return out

    def _is_per_plane(self) -> bool:
        """A (1, k, k) kernel that maps each depth plane to itself: a 2D convolution per plane."""
        return (
            self.padding_mode == "zeros" and not isinstance(self.padding, str)
            and self.kernel_size[0] == 1 and self.stride[0] == 1 and self.padding[0] == 0
        )

    def _per_plane(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        """The convolution of a ``channels_last_3d`` input as a 2D one over its depth planes: in that
        layout ``[N, C, D, H, W]`` is a free channels-last ``[N·D, C, H, W]`` view, and the output
        comes back as a free view too. oneDNN's 3D depthwise kernel is ~6x slower dilated than
        undilated (ACVNet's MAPM levels, dilations 2 and 3: 118 vs 17 ms for 16 groups over
        ``[1, 16, 48, 96, 312]`` in bf16); its 2D kernel is not (20 ms), and the numbers match."""
        batch, channels, depth, height, width = x.shape
        planes = x.permute(0, 2, 1, 3, 4).reshape(batch * depth, channels, height, width)
        out = F.conv2d(planes, weight[:, :, 0], bias, self.stride[1:], self.padding[1:], self.dilation[1:], self.groups)
        return out.view(batch, depth, *out.shape[1:]).permute(0, 2, 1, 3, 4)

    def _is_depthwise_planar(self) -> bool:
        return self.groups == self.in_channels == self.out_channels and self._is_per_plane()

    def _depthwise_planar(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        batch, channels, depth, height, width = x.shape
        planes = x.reshape(batch, channels * depth, height, width)
        planar_weight = weight[:, :, 0].repeat_interleave(depth, dim=0)
        planar_bias = None if bias is None else bias.repeat_interleave(depth)
        out = F.conv2d(
            planes, planar_weight, planar_bias, self.stride[1:], self.padding[1:], self.dilation[1:],
            channels * depth,
        )
        return out.reshape(batch, channels, depth, *out.shape[-2:])
