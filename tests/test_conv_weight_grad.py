"""The 3x3 convolutions' weight gradient as shifted matrix products (acvstereo.conv_weight_grad)."""
from __future__ import annotations

import types

import pytest
import torch
from torch import nn

from acvstereo import conv_weight_grad, precision
from acvstereo.conv_weight_grad import conv3x3_forward, routes_weight_grad, shifted_weight_grad
from acvstereo.modules.conv3d import Conv3d
from acvstereo.modules.layout import channels_last_format


def _autograd_weight_grad(x: torch.Tensor, weight: torch.Tensor, grad_out: torch.Tensor) -> torch.Tensor:
    weight = weight.detach().requires_grad_()
    convolution = nn.functional.conv2d if x.dim() == 4 else nn.functional.conv3d
    convolution(x, weight, padding=1).backward(grad_out)
    return weight.grad


@pytest.mark.parametrize("shape", [(2, 32, 48, 5, 7), (1, 3, 2, 1, 1), (3, 8, 8, 2, 9),  # n, c, o, *spatial
                                   (2, 32, 16, 4, 5, 7), (1, 3, 2, 1, 1, 1), (2, 5, 8, 2, 9, 3)])
@pytest.mark.parametrize("channels_last", [False, True])
def test_shifted_weight_grad_equals_the_convolutions(shape, channels_last):
    n, c, o, *spatial = shape
    layout = channels_last_format(len(shape) - 1) if channels_last else torch.contiguous_format
    torch.manual_seed(0)
    x = torch.randn(n, c, *spatial).contiguous(memory_format=layout)
    grad_out = torch.randn(n, o, *spatial).contiguous(memory_format=layout)
    weight = torch.randn(o, c, *(3,) * len(spatial))
    grad = shifted_weight_grad(x, grad_out)
    assert grad.shape == weight.shape
    assert grad.is_contiguous(memory_format=channels_last_format(grad.dim()))
    torch.testing.assert_close(grad, _autograd_weight_grad(x, weight, grad_out), rtol=1e-4, atol=1e-4)


def test_shifted_weight_grad_spans_several_row_chunks(monkeypatch):
    monkeypatch.setattr(conv_weight_grad, "_CHUNK_ROWS", 7)
    torch.manual_seed(2)
    x, grad_out = torch.randn(2, 4, 3, 5, 6), torch.randn(2, 3, 3, 5, 6)
    torch.testing.assert_close(shifted_weight_grad(x, grad_out),
                               _autograd_weight_grad(x, torch.randn(3, 4, 3, 3, 3), grad_out), rtol=1e-4, atol=1e-4)


def test_routes_only_wide_3x3_stride_1_convolutions():
    assert routes_weight_grad(nn.Conv2d(32, 48, 3, padding=1))
    assert routes_weight_grad(nn.Conv2d(64, 64, 3, padding=1, bias=False))
    assert routes_weight_grad(nn.Conv3d(32, 16, 3, padding=1, bias=False))
    assert routes_weight_grad(nn.Conv3d(48, 31, 3, padding=1))
    assert routes_weight_grad(Conv3d(32, 16, 3, padding=1, bias=False))
    for module in (nn.Conv2d(16, 64, 3, padding=1), nn.Conv2d(64, 16, 3, padding=1),
                   nn.Conv3d(32, 32, 3, padding=1), nn.Conv3d(24, 16, 3, padding=1), nn.Conv3d(32, 8, 3, padding=1),
                   nn.Conv3d(32, 16, 3, stride=2, padding=1), nn.Conv3d(32, 16, (1, 3, 3), padding=(0, 1, 1)),
                   nn.Conv2d(64, 64, 3, stride=2, padding=1), nn.Conv2d(64, 64, 3, padding=2, dilation=2),
                   nn.Conv2d(64, 64, 3, padding=1, groups=2), nn.Conv2d(64, 64, 1),
                   nn.Conv2d(64, 64, 3), nn.Conv2d(64, 64, 3, padding=1, padding_mode="reflect"),
                   nn.ConvTranspose2d(64, 64, 3, padding=1), nn.ConvTranspose3d(32, 16, 3, padding=1),
                   nn.Conv3d(64, 64, 3, padding=1), nn.Linear(64, 64)):
        assert not routes_weight_grad(module), module


def _routed_pair(bias: bool, convolution: type = nn.Conv2d, out_channels: int = 32) -> tuple[nn.Module, nn.Module]:
    torch.manual_seed(1)
    plain = convolution(32, out_channels, 3, padding=1, bias=bias)
    routed = convolution(32, out_channels, 3, padding=1, bias=bias)
    routed.load_state_dict(plain.state_dict())
    routed.forward = types.MethodType(conv3x3_forward, routed)
    return plain, routed


@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("convolution, out_channels, shape, layout", [
    (nn.Conv2d, 32, (2, 32, 6, 10), torch.channels_last), (nn.Conv3d, 16, (2, 32, 3, 6, 10), torch.channels_last_3d)])
def test_routed_forward_gives_the_same_outputs_and_gradients(bias, convolution, out_channels, shape, layout):
    plain, routed = _routed_pair(bias, convolution, out_channels)
    x = torch.randn(shape).contiguous(memory_format=layout)
    results = []
    for module in (plain, routed):
        inputs = x.clone().requires_grad_()
        out = module(inputs)
        (out * torch.linspace(-1, 1, out.numel()).view_as(out)).sum().backward()
        results.append((out, inputs.grad, *(p.grad for p in module.parameters())))
    for expected, got in zip(*results):
        torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-5)


def test_routed_forward_is_the_plain_one_without_fp32_gradients():
    plain, routed = _routed_pair(True)
    x = torch.randn(1, 32, 4, 4)
    with torch.no_grad():
        torch.testing.assert_close(routed(x), plain(x))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = routed(x)
    assert out.dtype == torch.bfloat16 and out.grad_fn.name() == "ConvolutionBackward0"
    routed.weight.requires_grad_(False)
    assert routed(x.requires_grad_()).grad_fn.name() == "ConvolutionBackward0"


@pytest.mark.parametrize("flags, mode, routed", [
    ({"avx2"}, "train", True), ({"avx2", "avx512f"}, "train", False), ({"avx2"}, "eval", False)])
def test_prepare_model_routes_training_models_on_cpus_without_avx512(monkeypatch, flags, mode, routed):
    monkeypatch.setattr(precision, "_cpuinfo_flags", lambda path="/proc/cpuinfo": flags)
    model = nn.Sequential(nn.Conv2d(32, 32, 3, padding=1), nn.ReLU(), nn.Conv2d(32, 8, 3, padding=1))
    getattr(model, mode)()
    precision.prepare_model(model, "fp32-fast")
    assert ("forward" in vars(model[0])) == routed
    assert "forward" not in vars(model[2])
