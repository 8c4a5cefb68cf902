"""Convolution + BatchNorm blocks of the GwcNet/PSMNet/ACVNet family, and that family's weight init.

Each block is ``nn.Sequential(conv, BN)`` so that state-dict keys read ``<name>.0.weight`` and
``<name>.1.*``, exactly as in the released checkpoints.
"""
from __future__ import annotations

import math

from torch import nn

from .conv3d import Conv3d
from .norm import BatchNorm2d, BatchNorm3d

__all__ = ["convbn", "convbn_3d", "convbn_3d_pair", "deconvbn_3d", "init_gwc_weights"]


def convbn(
    in_channels: int, out_channels: int, kernel_size: int, stride: int, pad: int, dilation: int
) -> nn.Sequential:
    """Bias-free ``Conv2d`` + ``BatchNorm2d``; a dilated conv pads by its dilation (keeps the size)."""
    padding = dilation if dilation > 1 else pad
    conv = nn.Conv2d(
        in_channels, out_channels, kernel_size, stride=stride, padding=padding, dilation=dilation,
        bias=False,
    )
    return nn.Sequential(conv, BatchNorm2d(out_channels))


def convbn_3d(in_channels: int, out_channels: int, kernel_size: int, stride: int, pad: int) -> nn.Sequential:
    """Bias-free ``Conv3d`` + ``BatchNorm3d``."""
    conv = Conv3d(in_channels, out_channels, kernel_size, stride=stride, padding=pad, bias=False)
    return nn.Sequential(conv, BatchNorm3d(out_channels))


def convbn_3d_pair(in_channels: int, out_channels: int, *, final_relu: bool = False) -> nn.Sequential:
    """Two 3x3x3 ``convbn_3d`` with a ReLU between them (and after them with ``final_relu``)."""
    layers = [
        convbn_3d(in_channels, out_channels, 3, 1, 1), nn.ReLU(inplace=True),
        convbn_3d(out_channels, out_channels, 3, 1, 1),
    ]
    if final_relu:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def deconvbn_3d(in_channels: int, out_channels: int) -> nn.Sequential:
    """Bias-free ``ConvTranspose3d`` (k3, stride 2, pad 1, output pad 1: doubles D, H, W) + BN."""
    deconv = nn.ConvTranspose3d(
        in_channels, out_channels, 3, stride=2, padding=1, output_padding=1, bias=False
    )
    return nn.Sequential(deconv, BatchNorm3d(out_channels))


def init_gwc_weights(model: nn.Module) -> None:
    """The released init: conv weights ~ N(0, sqrt(2 / (prod(kernel) * out))), BN (1, 0), Linear bias 0.

    Transposed convs, conv biases and Linear weights keep PyTorch's defaults, as in the reference
    (``ConvTranspose3d`` is not an ``nn.Conv3d`` subclass, so the reference loop skips it too).
    """
    for module in model.modules():
        if isinstance(module, (nn.Conv2d, nn.Conv3d)):
            fan_out = math.prod(module.kernel_size) * module.out_channels
            module.weight.data.normal_(0, math.sqrt(2.0 / fan_out))
        elif isinstance(module, (nn.BatchNorm2d, nn.BatchNorm3d)):
            module.weight.data.fill_(1)
            module.bias.data.zero_()
        elif isinstance(module, nn.Linear) and module.bias is not None:
            module.bias.data.zero_()
