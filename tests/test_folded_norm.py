"""Frozen BatchNorm folded into its convolution for training: the same outputs and gradients, the same
state-dict keys, copies (the weight average) that stay folded."""
from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from acvstereo.registry import create_model
from acvstereo.train.folded_norm import fold_frozen_batchnorm
from acvstereo.train.trainer import _freeze_batchnorm


def _frozen_fast_acvnet() -> nn.Module:
    torch.manual_seed(0)
    model = create_model("fast_acvnet", max_disp=192)
    for module in model.modules():  # statistics and affine parameters away from 0 / 1
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.uniform_(0.5, 1.5)
            module.bias.data.uniform_(-0.2, 0.2)
    model.train()
    _freeze_batchnorm(model)
    return model


def _outputs_and_gradients(run, model: nn.Module):
    model.zero_grad()
    outputs = run(model)
    sum(output.float().mean() * (index + 1) for index, output in enumerate(outputs)).backward()
    return outputs, {name: p.grad.clone() for name, p in model.named_parameters() if p.grad is not None}


torch.manual_seed(1)
_IMAGE, _VOLUME = torch.rand(1, 3, 64, 128), torch.rand(1, 32, 4, 16, 32)
# The continuous parts (the F2I top-k selection after them flips on rounding): the 2D features of
# MobileNetV2 (timm's BatchNormAct2d) and FeatUp (BasicConv), and a 3D BasicConv.
_PARTS = {
    "features": lambda model: model.feature_up(model.feature(_IMAGE)),
    "3d": lambda model: [model.concat_stem(_VOLUME)],
}


@pytest.mark.parametrize("part", list(_PARTS))
def test_a_folded_model_trains_like_the_frozen_one(part):
    plain = _frozen_fast_acvnet()
    folded = copy.deepcopy(plain)
    count = fold_frozen_batchnorm(folded)
    assert count > 40 and fold_frozen_batchnorm(folded) == 0  # folds once
    expected, expected_grads = _outputs_and_gradients(_PARTS[part], plain)
    got, got_grads = _outputs_and_gradients(_PARTS[part], folded)
    for a, b in zip(expected, got):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-5 * a.abs().max().item())
    assert got_grads.keys() == expected_grads.keys()
    assert any(name.endswith("bn.weight") or name.endswith("bn1.weight") for name in got_grads)  # gamma learns
    for name, grad in expected_grads.items():
        torch.testing.assert_close(got_grads[name], grad, rtol=1e-3, atol=1e-4 * grad.abs().max().item() + 1e-9,
                                   msg=lambda text: f"{name}: {text}")


def test_folding_keeps_the_keys_and_a_copy_stays_folded():
    model = _frozen_fast_acvnet()
    keys = list(model.state_dict())
    fold_frozen_batchnorm(model)
    assert list(model.state_dict()) == keys
    average = copy.deepcopy(model)
    conv = average.feature.conv_stem
    assert conv.folded_norm is average.feature.bn1 and conv.folded_norm is not model.feature.bn1
    assert isinstance(average.feature.bn1.act, nn.ReLU6)  # timm's BatchNormAct2d keeps its activation
    with torch.no_grad():
        average.feature.bn1.weight.mul_(2)
        x = torch.rand(1, 3, 32, 32)
        model.feature.bn1.weight.mul_(2)
        torch.testing.assert_close(average.feature.bn1(average.feature.conv_stem(x)),
                                   model.feature.bn1(model.feature.conv_stem(x)))


@pytest.mark.parametrize("mode", ["train", "eval"])
def test_training_batch_statistics_are_never_folded(mode):
    model = nn.Sequential(nn.Conv2d(3, 4, 3), nn.BatchNorm2d(4))
    getattr(model, mode)()
    assert fold_frozen_batchnorm(model) == (1 if mode == "eval" else 0)
