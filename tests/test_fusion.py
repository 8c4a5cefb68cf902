"""Inference fusion of the fast precisions: every folded norm is applied to its conv's output,
folding changes no model's output beyond rounding, and the fused ReLUs / skip connections compute
what the unfused modules do."""
from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from acvstereo import create_model
from acvstereo.fusion import fold_batchnorm, foldable_pairs, fuse_conv_activation
from acvstereo.modules.basic_conv import BasicConv
from acvstereo.modules.fused_conv import FusedConvActivation, conv_add_relu
from acvstereo.modules.conv3d import Conv3d
from acvstereo.modules.conv_bn import convbn_3d
from acvstereo.modules.hourglass import Hourglass
from acvstereo.precision import prepare_model
from acvstereo.registry import list_models

_TOP_K_MODELS = ("fast", "vap")  # F2I near-ties of random weights flip under any rounding change


def _randomised_norms(model: nn.Module) -> nn.Module:
    generator = torch.Generator().manual_seed(1)
    for module in model.modules():
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            size = module.num_features
            module.running_mean.copy_(0.2 * torch.randn(size, generator=generator))
            module.running_var.copy_(0.5 + torch.rand(size, generator=generator))
            module.weight.data.copy_(0.8 + 0.4 * torch.rand(size, generator=generator))
            module.bias.data.copy_(0.1 * torch.randn(size, generator=generator))
    return model.eval()


def _pair(size: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
    torch.manual_seed(0)
    return torch.randn(1, 3, size, 2 * size), torch.randn(1, 3, size, 2 * size)


@pytest.mark.parametrize("name", list_models())
def test_every_folded_norm_reads_its_convs_output(name):
    torch.manual_seed(0)
    model = _randomised_norms(create_model(name))
    pairs = foldable_pairs(model)
    assert pairs, f"{name}: nothing to fold"
    outputs, inputs = {}, {}
    hooks = [conv.register_forward_hook(lambda m, a, out: outputs.setdefault(id(m), []).append(out.data_ptr()))
             for _, _, conv, _ in pairs]
    hooks += [norm.register_forward_pre_hook(lambda m, a: inputs.setdefault(id(m), []).append(a[0].data_ptr()))
              for _, _, _, norm in pairs]
    with torch.no_grad():
        model(*_pair())
    for hook in hooks:
        hook.remove()
    for _, name_in_parent, conv, norm in pairs:
        assert inputs.get(id(norm), []) == outputs.get(id(conv), [])[: len(inputs.get(id(norm), []))], name_in_parent


@pytest.mark.parametrize("name", ["acvnet", "fast_acvnet", "fast_acvnet_plus", "gwcnet_fast_acv", "psmnet_acv"])
def test_folding_keeps_the_output(name):
    torch.manual_seed(0)
    model = _randomised_norms(create_model(name))
    folded = copy.deepcopy(model)
    count = fold_batchnorm(folded)
    assert count == len(foldable_pairs(model)) and not foldable_pairs(folded)
    with torch.no_grad():
        expected, actual = model(*_pair())[0], folded(*_pair())[0]
    close = ((expected - actual).abs() <= 1e-3 + 1e-4 * expected.abs()).float().mean().item()
    assert close >= (0.97 if any(part in name for part in _TOP_K_MODELS) else 1.0), close


def test_unused_and_training_norms_are_left_alone():
    block = BasicConv(4, 4, bn=False, kernel_size=3, padding=1)
    assert foldable_pairs(block.eval()) == []
    sequential = nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4))
    assert foldable_pairs(sequential) == []  # training mode: batch statistics, nothing to fold
    assert fold_batchnorm(sequential.eval()) == 1 and isinstance(sequential[1], nn.Identity)


def test_prepare_model_folds_only_eval_models_on_fast_paths():
    def norms(model):
        return sum(isinstance(m, nn.BatchNorm2d) for m in model.modules())

    for precision, training, kept in (("fp32", False, True), ("fp32-fast", True, True), ("fp32-fast", False, False)):
        model = nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4)).train(training)
        prepare_model(model, precision)
        assert (norms(model) == 1) == kept, (precision, training)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_fused_relu_and_skip_connections_keep_the_hourglass(dtype):
    torch.manual_seed(0)
    hourglass = _randomised_norms(Hourglass(8, num_heads=2, block=(2, 2, 2)))
    fused = copy.deepcopy(hourglass)
    fold_batchnorm(fused)
    assert fuse_conv_activation(fused) == 4
    assert isinstance(fused.conv1[0][0], FusedConvActivation) and isinstance(fused.conv1[1], nn.Identity)
    fold_batchnorm(hourglass)
    prepare_model(hourglass.train(), "fp32-fast").eval()  # in train mode: the channels-last hooks only
    prepare_model(fused, "fp32-fast")
    volume = torch.randn(1, 8, 8, 12, 16).contiguous(memory_format=torch.channels_last_3d)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
        expected, actual = hourglass(volume), fused(volume)
    tolerance = 1e-5 if dtype == torch.float32 else 5e-2
    torch.testing.assert_close(actual.float(), expected.float(), rtol=tolerance, atol=tolerance)


@pytest.mark.parametrize("activation", ["relu", "leaky_relu", "relu6"])
@pytest.mark.parametrize("dims", [2, 3])
def test_fused_conv_activation_is_conv_then_activation(activation, dims):
    torch.manual_seed(0)
    conv = nn.Conv2d(4, 6, 3, padding=1) if dims == 2 else Conv3d(4, 6, 3, padding=1)
    layout = torch.channels_last if dims == 2 else torch.channels_last_3d
    conv.weight.data = 3 * conv.weight.data.contiguous(memory_format=layout)  # outputs beyond 6: relu6 clips
    x = torch.randn(1, 4, *([5] * (dims - 2)), 7, 9).contiguous(memory_format=layout)
    plain = {"relu": torch.relu, "leaky_relu": lambda y: F.leaky_relu(y, 0.01), "relu6": lambda y: F.hardtanh(y, 0, 6)}
    expected = plain[activation](conv(x))
    with torch.no_grad():
        fused = FusedConvActivation(conv, activation)(x)
    torch.testing.assert_close(fused, expected, rtol=1e-5, atol=1e-5)
    recorded = FusedConvActivation(conv, activation)(x.contiguous().requires_grad_())  # not fusable: plain
    torch.testing.assert_close(recorded, expected, rtol=1e-5, atol=1e-5)
    assert recorded.requires_grad


def test_prepared_fast_models_fuse_their_activations():
    torch.manual_seed(0)
    model = prepare_model(create_model("fast_acvnet").eval(), "bf16")
    fused = [m.activation for m in model.modules() if isinstance(m, FusedConvActivation)]
    assert {"relu6", "leaky_relu"} <= set(fused)
    assert not any(isinstance(m, nn.ReLU6) for m in model.feature.modules())  # every ReLU6 joined its conv


def test_conv_add_relu_is_the_plain_expression_off_the_fast_path():
    torch.manual_seed(0)
    block = _randomised_norms(convbn_3d(4, 4, 1, 1, 0))
    x, other = torch.randn(1, 4, 3, 5, 6), torch.randn(1, 4, 3, 5, 6)
    expected = torch.relu(other + block(x))
    assert torch.equal(conv_add_relu(block, x, other.clone()), expected)
    fold_batchnorm(block)
    fast = conv_add_relu(block, x.contiguous(memory_format=torch.channels_last_3d), other)
    torch.testing.assert_close(fast, expected, rtol=1e-5, atol=1e-5)
