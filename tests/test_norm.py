"""modules.norm: BatchNorm that overwrites its input at inference, with the stock numbers."""
from __future__ import annotations

import pytest
import torch
from torch import nn

from acvstereo.modules.basic_conv import BasicConv
from acvstereo.modules.guided_hourglass import ChannelAttention
from acvstereo.modules.norm import BatchNorm2d, BatchNorm3d, eager_inference, may_overwrite
from acvstereo.registry import create_model


def _randomised(norm: nn.modules.batchnorm._BatchNorm) -> nn.modules.batchnorm._BatchNorm:
    generator = torch.Generator().manual_seed(3)
    channels = norm.num_features
    norm.running_mean.copy_(torch.randn(channels, generator=generator))
    norm.running_var.copy_(torch.rand(channels, generator=generator) + 0.5)
    norm.weight.data.copy_(torch.randn(channels, generator=generator))
    norm.bias.data.copy_(torch.randn(channels, generator=generator))
    return norm


@pytest.mark.parametrize("ours, stock, shape, layout", [
    (BatchNorm2d, nn.BatchNorm2d, (2, 8, 9, 11), torch.contiguous_format),
    (BatchNorm2d, nn.BatchNorm2d, (2, 8, 9, 11), torch.channels_last),
    (BatchNorm3d, nn.BatchNorm3d, (1, 16, 5, 9, 11), torch.contiguous_format),
    (BatchNorm3d, nn.BatchNorm3d, (1, 16, 5, 9, 11), torch.channels_last_3d),
])
def test_inference_overwrites_the_input_with_the_stock_numbers(ours, stock, shape, layout):
    norm = _randomised(ours(shape[1])).eval()
    reference = stock(shape[1]).eval()
    reference.load_state_dict(norm.state_dict())
    x = torch.randn(shape).contiguous(memory_format=layout)
    expected = reference(x)
    with torch.no_grad():
        given = x.clone(memory_format=torch.preserve_format)
        out = norm(given)
    assert out.data_ptr() == given.data_ptr() and torch.equal(out, expected)
    with torch.inference_mode():
        assert torch.equal(norm(x.clone()), expected)


def test_training_gradients_and_freeze_bn_take_the_stock_forward():
    norm = _randomised(BatchNorm2d(4))
    x = torch.randn(2, 4, 5, 6)
    with torch.no_grad():  # training mode: batch statistics, a new tensor
        assert norm(x).data_ptr() != x.data_ptr()
    norm.eval()  # eval mode while recording gradients (freeze_bn): not in place, differentiable
    leaf = x.clone().requires_grad_()
    out = norm(leaf)
    assert out.data_ptr() != leaf.data_ptr() and out.requires_grad
    out.sum().backward()
    assert torch.allclose(leaf.grad, (norm.weight / (norm.running_var + norm.eps).sqrt()).view(1, 4, 1, 1).expand_as(x))


def test_mixed_dtypes_and_export_take_the_stock_forward(monkeypatch):
    norm = _randomised(BatchNorm2d(4)).eval()
    x = torch.randn(1, 4, 3, 3)
    with torch.no_grad():
        reduced = x.bfloat16()  # bf16 activations, fp32 parameters: the stock mixed-type kernel
        assert norm(reduced).data_ptr() != reduced.data_ptr()
        monkeypatch.setattr(torch.compiler, "is_exporting", lambda: True)
        assert not eager_inference() and not may_overwrite(x)
        assert norm(x).data_ptr() != x.data_ptr()


def test_released_keys_are_those_of_the_stock_norm():
    assert list(BatchNorm3d(4).state_dict()) == list(nn.BatchNorm3d(4).state_dict())
    assert isinstance(BatchNorm3d(4), nn.BatchNorm3d) and isinstance(BatchNorm2d(4), nn.BatchNorm2d)


def test_blocks_overwrite_only_without_gradients():
    torch.manual_seed(0)
    block = BasicConv(4, 6, is_3d=True, kernel_size=3, padding=1).eval()
    attention = ChannelAttention(6, 5).eval()
    volume, image = torch.randn(1, 4, 3, 8, 8), torch.randn(1, 5, 8, 8)
    expected = attention(block(volume), image)
    with torch.no_grad():
        stem = block(volume)
        out = attention(stem, image)
    assert out.data_ptr() == stem.data_ptr() and torch.equal(out, expected)
    kept = block(volume)  # recording gradients: the attention leaves its input alone
    out = attention(kept, image)
    assert out.data_ptr() != kept.data_ptr() and torch.equal(out, expected) and out.requires_grad


@pytest.mark.parametrize("name", ["fast_acvnet", "acvnet"])
def test_whole_models_give_the_same_numbers_with_and_without_overwriting(name):
    """Without gradients the blocks overwrite; in grad mode with frozen weights the same routes run
    out of place: both forwards must agree bit for bit."""
    torch.manual_seed(0)
    model = create_model(name).eval().requires_grad_(False)
    left, right = torch.randn(1, 3, 64, 128), torch.randn(1, 3, 64, 128)
    with torch.no_grad():
        overwritten = model(left, right)[0]
    with torch.enable_grad():
        stock = model(left, right)[0]
    assert torch.equal(overwritten, stock)
