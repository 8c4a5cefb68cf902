"""The inference routes of ``modules.conv3d.Conv3d`` give ``nn.Conv3d``'s numbers bit for bit."""
from __future__ import annotations

import pytest
import torch
from torch import nn
from torch.profiler import ProfilerActivity, profile

from acvstereo.modules.conv3d import _MIN_CHUNK_COLUMNS, Conv3d, _depth_groups, stock_uses_slow_conv3d

# (input shape, Conv3d kwargs): both sides of PyTorch's slow_conv3d / oneDNN rule, strides, a bias,
# one output channel (a GEMV), pointwise, outputs large enough for the GEMM in depth groups (with
# a short last group merged, with a stride), and the (dilated) depthwise patch convolutions.
CASES = [
    ((1, 32, 12, 16, 32), dict(in_channels=32, out_channels=32, kernel_size=3, padding=1)),
    ((1, 12, 24, 20, 36), dict(in_channels=12, out_channels=1, kernel_size=3, padding=1)),
    ((1, 24, 12, 24, 78), dict(in_channels=24, out_channels=48, kernel_size=3, stride=2, padding=1)),
    ((1, 16, 6, 8, 12), dict(in_channels=16, out_channels=16, kernel_size=1, bias=True)),
    ((1, 7, 5, 9, 11), dict(in_channels=7, out_channels=3, kernel_size=3, padding=1, bias=True)),
    ((1, 32, 24, 40, 72), dict(in_channels=32, out_channels=16, kernel_size=3, padding=1)),
    ((2, 8, 6, 8, 12), dict(in_channels=8, out_channels=8, kernel_size=3, padding=1)),
    ((1, 8, 10, 40, 72), dict(in_channels=8, out_channels=16, kernel_size=3, padding=1, bias=True)),
    ((1, 8, 7, 40, 72), dict(in_channels=8, out_channels=1, kernel_size=3, padding=1)),
    ((1, 4, 32, 64, 96), dict(in_channels=4, out_channels=8, kernel_size=3, stride=2, padding=1)),
    ((1, 12, 24, 20, 36), dict(in_channels=12, out_channels=12, kernel_size=(1, 3, 3), padding=(0, 1, 1), groups=12)),
    ((1, 16, 12, 20, 36), dict(
        in_channels=16, out_channels=16, kernel_size=(1, 3, 3), padding=(0, 3, 3), dilation=(1, 3, 3), groups=16,
    )),
]


def _pair(kwargs):
    kwargs = {"bias": False, **kwargs}
    torch.manual_seed(0)
    stock = nn.Conv3d(**kwargs)
    ours = Conv3d(**kwargs)
    ours.load_state_dict(stock.state_dict())
    return stock, ours


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("shape,kwargs", CASES)
def test_inference_is_bit_identical_to_nn_conv3d(shape, kwargs, threads):
    torch.set_num_threads(threads)
    stock, ours = _pair(kwargs)
    x = torch.randn(shape, generator=torch.Generator().manual_seed(1))
    with torch.inference_mode():
        assert torch.equal(ours(x), stock(x))


@pytest.mark.parametrize("depth,plane", [(10, 2880), (7, 2880), (16, 1536), (12, 7488), (3, 100), (1, 50000)])
def test_depth_groups_cover_the_output_in_large_enough_gemms(depth, plane):
    groups = _depth_groups(depth, plane)
    assert [start for start, _ in groups] == [0] + [stop for _, stop in groups[:-1]] and groups[-1][1] == depth
    assert len(groups) == 1 or all((stop - start) * plane >= _MIN_CHUNK_COLUMNS for start, stop in groups)


def test_state_dict_keys_match_nn_conv3d():
    stock, ours = _pair(CASES[3][1])
    assert ours.state_dict().keys() == stock.state_dict().keys()


def test_training_keeps_autograd():
    stock, ours = _pair(CASES[0][1])
    x = torch.randn(CASES[0][0], requires_grad=True)
    ours(x).square().sum().backward()
    stock(x).square().sum().backward()
    assert torch.allclose(ours.weight.grad, stock.weight.grad, rtol=1e-4, atol=1e-3)


def _stock_ran_slow_conv3d(conv: nn.Conv3d, x: torch.Tensor) -> bool:
    with torch.inference_mode(), profile(activities=[ProfilerActivity.CPU]) as prof:
        conv(x)
    return any(event.key == "aten::slow_conv3d_forward" for event in prof.key_averages())


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("shape,kwargs", [case for case in CASES if case[1].get("groups", 1) == 1])
def test_slow_conv3d_rule_matches_pytorch_dispatch(shape, kwargs, threads):
    torch.set_num_threads(threads)
    stock, _ = _pair(kwargs)
    x = torch.randn(shape)
    assert stock_uses_slow_conv3d(x, stock) == _stock_ran_slow_conv3d(stock, x)


@pytest.mark.parametrize("shape,kwargs", [CASES[0], CASES[5], CASES[-2]])
def test_channels_last_inputs_always_run_in_onednn(shape, kwargs):
    stock, ours = _pair(kwargs)
    stock.to(memory_format=torch.channels_last_3d)
    ours.to(memory_format=torch.channels_last_3d)
    x = torch.randn(shape).contiguous(memory_format=torch.channels_last_3d)
    with torch.inference_mode():
        expected = stock(x)
        torch.testing.assert_close(ours(x), expected, rtol=1e-5, atol=1e-5)
        if not stock_uses_slow_conv3d(x, stock):  # the stock path is oneDNN too: the same kernel
            assert torch.equal(ours(x), expected)
    assert not _stock_ran_slow_conv3d(ours, x)


@pytest.mark.parametrize("kwargs", [
    CASES[-2][1], CASES[-1][1],
    dict(in_channels=6, out_channels=4, kernel_size=(1, 3, 3), padding=(0, 2, 2), dilation=(1, 2, 2), bias=True),
    dict(in_channels=6, out_channels=6, kernel_size=(1, 3, 3), stride=(1, 2, 2), padding=(0, 1, 1), groups=3),
])
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_channels_last_one_plane_kernels_run_per_plane(kwargs, dtype):
    stock, ours = _pair(kwargs)
    stock.to(memory_format=torch.channels_last_3d)
    ours.to(memory_format=torch.channels_last_3d)
    x = torch.randn(2, kwargs["in_channels"], 5, 12, 20).contiguous(memory_format=torch.channels_last_3d)
    x.requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
        expected, actual = stock(x), ours(x)
    assert actual.is_contiguous(memory_format=torch.channels_last_3d) and actual.dtype == expected.dtype
    tolerance = 1e-5 if dtype == torch.float32 else 1e-2
    torch.testing.assert_close(actual, expected, rtol=tolerance, atol=tolerance)
    (grad,) = torch.autograd.grad(actual.float().sum(), x)
    (expected_grad,) = torch.autograd.grad(expected.float().sum(), x)
    torch.testing.assert_close(grad, expected_grad, rtol=tolerance, atol=tolerance)
