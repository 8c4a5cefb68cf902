"""Fast-ACVNet / Fast-ACVNet+: fixture parity in every mode, released key sets, contract and errors."""
from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F

from acvstereo.checkpoint import detect_architecture, read_state_dict
from acvstereo.errors import AcvStereoError
from acvstereo.modules.basic_conv import BasicConv, Conv2x
from acvstereo.modules.feature_mobilenet import FeatureUp, MobileNetV2Features, stem_block
from acvstereo.modules.guided_hourglass import ChannelAttention, GuidedHourglass
from acvstereo.registry import create_model, model_entry

from conftest import assert_parity

MODELS = ("fast_acvnet", "fast_acvnet_plus")
PARAMS = {"fast_acvnet": 3_075_361, "fast_acvnet_plus": 3_203_293}


def _reference_keys(reference_dir, name: str) -> dict[str, tuple[int, ...]]:
    keys = {}
    for line in (reference_dir / "keys" / f"{name}.txt").read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        key, shape, _ = line.split("\t")
        keys[key] = tuple(int(n) for n in shape.strip("()").split(",") if n.strip())
    return keys


@pytest.fixture(scope="module")
def loaded(reference_dir):
    """Per model: (full model, attention-only model, pristine state dict, fixture cases)."""
    built = {}
    for name in MODELS:
        checkpoint = reference_dir / "fixtures" / f"{name}.ckpt"
        full = create_model(name, checkpoint=str(checkpoint))
        attention = create_model(name, attention_only=True, checkpoint=str(checkpoint))
        cases = torch.load(reference_dir / "fixtures" / f"{name}_cases.pt", map_location="cpu", weights_only=True)
        built[name] = (full, attention, copy.deepcopy(full.state_dict()), cases["cases"])
    return built


def _small_pair(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    left = torch.randn(1, 3, 64, 96, generator=generator)
    return left, torch.roll(left, shifts=-3, dims=3)


def _run(model, state, left, right, *, train: bool, **kwargs):
    # Train-mode forwards update BatchNorm running stats; every forward starts from the checkpoint.
    model.load_state_dict(state)
    model.train(train)
    with torch.no_grad():
        return model(left, right, **kwargs)


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("mode", ["eval_out", "train_out", "eval_att_only_out"])
def test_fixture_parity(loaded, name, mode):
    full, attention, state, cases = loaded[name]
    model = attention if mode == "eval_att_only_out" else full
    for case_name, case in sorted(cases.items(), key=lambda item: item[0].startswith("noise")):
        outputs = _run(model, state, case["left"], case["right"], train=mode == "train_out")
        assert_parity(outputs, case[mode], f"{name}/{case_name}/{mode}")


@pytest.mark.parametrize("name", MODELS)
def test_state_dict_matches_released_keys_and_params(reference_dir, loaded, name):
    full = loaded[name][0]
    own = {k: tuple(v.shape) for k, v in full.state_dict().items()}
    assert own == _reference_keys(reference_dir, name)
    assert sum(p.numel() for p in full.parameters()) == PARAMS[name]
    assert full.input_multiple == model_entry(name).input_multiple == 32


@pytest.mark.parametrize("name", MODELS)
def test_released_checkpoint_is_recognised(reference_dir, name):
    checkpoint = reference_dir / "fixtures" / f"{name}.ckpt"
    assert detect_architecture(checkpoint) == name
    assert set(read_state_dict(checkpoint)) == set(_reference_keys(reference_dir, name))


@pytest.mark.parametrize("name", MODELS)
def test_attention_only_train_outputs(loaded, name):
    full, attention, state, _ = loaded[name]
    left, right = _small_pair()
    outputs = _run(attention, state, left, right, train=True)
    assert [tuple(o.shape) for o in outputs] == [(1, 64, 96), (1, 16, 24)]
    # The attention branch is the same computation in both builds.
    full_outputs = _run(full, state, left, right, train=True)
    torch.testing.assert_close(outputs, full_outputs[2:])


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("attention_only", [False, True])
def test_return_confidence(loaded, name, attention_only):
    full, attention, state, _ = loaded[name]
    model = attention if attention_only else full
    left, right = _small_pair()
    plain = _run(model, state, left, right, train=False)
    disparity, confidence = _run(model, state, left, right, train=False, return_confidence=True)
    torch.testing.assert_close(disparity, plain[0])
    assert confidence.shape == disparity.shape
    assert 0.0 <= confidence.min() and confidence.max() <= 1.0
    assert confidence.std() > 0  # a real per-pixel measure, not a constant


def test_return_confidence_refused_in_train_mode(loaded):
    full, _, state, _ = loaded["fast_acvnet"]
    with pytest.raises(ValueError, match="eval mode"):
        _run(full, state, *_small_pair(), train=True, return_confidence=True)


@pytest.mark.parametrize(
    "left, right, message",
    [
        (torch.zeros(1, 3, 64, 64), torch.zeros(1, 3, 64, 96), "differ in shape"),
        (torch.zeros(1, 1, 64, 64), torch.zeros(1, 1, 64, 64), "3 \\(RGB\\) channels"),
        (torch.zeros(3, 64, 64), torch.zeros(3, 64, 64), "\\[B,3,H,W\\]"),
        (torch.zeros(1, 3, 64, 80), torch.zeros(1, 3, 64, 80), "pad to 64x96"),
    ],
)
def test_input_errors(loaded, left, right, message):
    model = loaded["fast_acvnet_plus"][0].eval()
    with pytest.raises(ValueError, match=message):
        model(left, right)


def test_builder_options_are_checked():
    with pytest.raises(ValueError, match="frozen-attention"):
        create_model("fast_acvnet", freeze_attention=True)
    with pytest.raises(ValueError, match="k a multiple of 4"):
        create_model("fast_acvnet_plus", k=50)
    with pytest.raises(ValueError, match="max_disp must be a multiple of 32"):
        create_model("fast_acvnet", max_disp=100)


def test_k_is_configurable():
    torch.manual_seed(0)
    model = create_model("fast_acvnet", k=8).eval()
    assert model.sampler.k == 8
    with torch.no_grad():
        (disparity,) = model(torch.randn(1, 3, 64, 64), torch.randn(1, 3, 64, 64))
    assert disparity.shape == (1, 64, 64) and torch.isfinite(disparity).all()


def test_pretrained_backbone_offline_gives_clear_error(monkeypatch):
    import timm

    def offline(*args, pretrained=False, **kwargs):
        raise OSError("We couldn't connect to the hub")

    monkeypatch.setattr(timm, "create_model", offline)
    with pytest.raises(AcvStereoError, match="could not fetch the ImageNet weights.*couldn't connect"):
        MobileNetV2Features(pretrained=True)


def test_backbone_and_featup_shapes():
    torch.manual_seed(0)
    image = torch.randn(1, 3, 64, 96)
    pyramid = MobileNetV2Features().eval()(image)
    assert [tuple(p.shape[1:]) for p in pyramid] == [(24, 16, 24), (32, 8, 12), (96, 4, 6), (160, 2, 3)]
    decoded = FeatureUp().eval()(pyramid)
    assert [p.shape[1] for p in decoded] == [48, 64, 192, 160]
    assert decoded[3] is pyramid[3]


def test_stem_block_shapes_and_keys():
    stem = stem_block(3, 32, 16, stride=2)
    assert stem(torch.randn(1, 3, 32, 32)).shape == (1, 16, 16, 16)
    assert {"0.conv.weight", "0.bn.weight", "1.weight", "2.running_var"} <= set(stem.state_dict())


def test_basic_conv_without_bn_keeps_unused_bn_keys():
    block = BasicConv(2, 3, bn=False, relu=False, kernel_size=1)
    assert {"conv.weight", "bn.weight", "bn.running_mean"} <= set(block.state_dict())
    x = torch.randn(1, 2, 4, 4)
    torch.testing.assert_close(block(x), block.conv(x))
    leaky = BasicConv(2, 3, kernel_size=1).eval()
    torch.testing.assert_close(leaky(x), F.leaky_relu(leaky.bn(leaky.conv(x)), 0.01))


def test_conv2x_resizes_to_odd_skip():
    block = Conv2x(8, 4)
    out = block(torch.randn(1, 8, 3, 3), torch.randn(1, 4, 7, 5))
    assert out.shape == (1, 8, 7, 5)


def test_channel_attention_gates_by_sigmoid():
    gate = ChannelAttention(volume_channels=2, image_channels=4)
    torch.nn.init.zeros_(gate.im_att[1].weight)
    torch.nn.init.constant_(gate.im_att[1].bias, 0.0)
    volume = torch.randn(1, 2, 3, 4, 4)
    torch.testing.assert_close(gate(volume, torch.randn(1, 4, 4, 4)), 0.5 * volume)


@pytest.mark.parametrize("refine_head, multipliers, first_level", [(False, (2, 4), 0), (True, (2, 4), 1), (False, (2, 4, 6), 0)])
def test_guided_hourglass_restores_input_resolution(refine_head, multipliers, first_level):
    pyramid_channels = (6, 6, 10, 12)
    net = GuidedHourglass(4, pyramid_channels, first_level=first_level, multipliers=multipliers, refine_head=refine_head)
    size = 2 ** len(multipliers)
    scale0 = 2 ** first_level
    pyramid = [torch.randn(1, c, 32 // 2**i, 32 // 2**i) for i, c in enumerate(pyramid_channels)]
    volume = torch.randn(1, 4, 2 * size, 32 // scale0, 32 // scale0)
    assert net(volume, pyramid).shape == (1, 1, 2 * size, 32 // scale0, 32 // scale0)
