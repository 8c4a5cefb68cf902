"""ACVNet / ACVNet-small: fixture parity in every mode, released state-dict layout, input checks, and
the building blocks they are made of."""
from __future__ import annotations

import copy
import math
import re

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from acvstereo import create_model
from acvstereo.models._checks import check_stereo_pair, padded_size
from acvstereo.models.acvnet import ACVNet
from acvstereo.modules.conv_bn import convbn, convbn_3d, convbn_3d_pair, deconvbn_3d, init_gwc_weights
from acvstereo.modules.feature_resnet import BasicBlock, FeatureResNet
from acvstereo.modules.hourglass import Hourglass
from acvstereo.modules import patch_attention as mapm
from acvstereo.modules import regression as reg
from acvstereo.modules.volumes import concat_volume
from acvstereo.modules.window_attention import WindowAttention3d, padding_attention_mask
from conftest import assert_parity

MODELS = ("acvnet", "acvnet_small")
PARAMETERS = {"acvnet": 7_173_488, "acvnet_small": 6_230_944}


def _fixture(reference_dir, name: str):
    return torch.load(reference_dir / "fixtures" / f"{name}_cases.pt", weights_only=True)


@pytest.fixture(scope="module")
def loaded(reference_dir):
    """Per model: (eval model, attention-only model, fixture cases), each built once."""
    torch.manual_seed(0)
    built = {}
    for name in MODELS:
        checkpoint = str(reference_dir / "fixtures" / f"{name}.ckpt")
        full = create_model(name, checkpoint=checkpoint).eval()
        attention = create_model(name, attention_only=True, checkpoint=checkpoint).eval()
        built[name] = (full, attention, _fixture(reference_dir, name)["cases"])
    return built


# --------------------------------------------------------------------------------------- parity
@pytest.mark.parametrize("name", MODELS)
def test_eval_matches_reference(loaded, name):
    model, _, cases = loaded[name]
    with torch.no_grad():
        for case_name, case in cases.items():
            assert_parity(model(case["left"], case["right"]), case["eval_out"], f"{name}/{case_name}/eval")


@pytest.mark.parametrize("name", MODELS)
def test_train_mode_matches_reference(loaded, name):
    model = copy.deepcopy(loaded[name][0]).train()  # train mode updates BN running stats: use a copy
    with torch.no_grad():
        for case_name, case in loaded[name][2].items():
            outputs = model(case["left"], case["right"])
            assert_parity(outputs, case["train_out"], f"{name}/{case_name}/train")


@pytest.mark.parametrize("name", MODELS)
def test_attention_only_matches_reference(loaded, name):
    _, model, cases = loaded[name]
    with torch.no_grad():
        for case_name, case in cases.items():
            outputs = model(case["left"], case["right"])
            assert_parity(outputs, case["eval_att_only_out"], f"{name}/{case_name}/attention-only")


def test_frozen_attention_train_returns_three_refined_predictions(loaded, reference_dir):
    checkpoint = str(reference_dir / "fixtures" / "acvnet_small.ckpt")
    model = create_model("acvnet_small", freeze_attention=True, checkpoint=checkpoint).train()
    case = next(iter(loaded["acvnet_small"][2].values()))
    with torch.no_grad():
        outputs = model(case["left"], case["right"])
    assert len(outputs) == 3
    assert_parity(outputs, case["train_out"][1:], "acvnet_small/frozen-attention/train")


def test_attention_only_train_returns_the_attention_prediction(loaded):
    model = copy.deepcopy(loaded["acvnet_small"][1]).train()
    case = next(iter(loaded["acvnet_small"][2].values()))
    with torch.no_grad():
        outputs = model(case["left"], case["right"])
    assert len(outputs) == 1
    assert_parity(outputs, case["train_out"][:1], "acvnet_small/attention-only/train")


# ------------------------------------------------------------------------------ released layout
def _key_list(reference_dir, name: str) -> dict[str, tuple[int, ...]]:
    keys = {}
    for line in (reference_dir / "keys" / f"{name}.txt").read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        key, shape, _ = line.split("\t")
        keys[key] = tuple(int(n) for n in re.findall(r"\d+", shape))
    return keys


@pytest.mark.parametrize("name", MODELS)
def test_state_dict_equals_released_key_list(reference_dir, name):
    with torch.device("meta"):
        model = create_model(name)
    ours = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    assert ours == _key_list(reference_dir, name)
    assert sum(p.numel() for p in model.parameters()) == PARAMETERS[name]


def test_model_attributes_from_registry():
    with torch.device("meta"):
        model = create_model("acvnet_small")
    assert model.model_name == "acvnet_small" and model.input_multiple == 16


# --------------------------------------------------------------------------- behaviour, errors
@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    return create_model("acvnet_small").eval()


def _pair(height: int = 32, width: int = 64, batch: int = 1):
    generator = torch.Generator().manual_seed(1)
    return (torch.randn(batch, 3, height, width, generator=generator),
            torch.randn(batch, 3, height, width, generator=generator))


def test_confidence_is_probability_mass_near_the_estimate(tiny_model):
    left, right = _pair()
    with torch.no_grad():
        (plain,) = tiny_model(left, right)
        disparity, confidence = tiny_model(left, right, return_confidence=True)
    torch.testing.assert_close(disparity, plain)
    assert confidence.shape == disparity.shape == (1, 32, 64)
    assert confidence.min() >= 0 and confidence.max() <= 1
    assert confidence.std() > 0  # depends on the pixel's distribution, not a constant


def test_confidence_needs_eval_mode(tiny_model):
    model = copy.deepcopy(tiny_model).train()
    with pytest.raises(ValueError, match="eval"):
        model(*_pair(), return_confidence=True)


def test_frozen_attention_gets_no_gradient():
    torch.manual_seed(0)
    model = create_model("acvnet_small", freeze_attention=True).train()
    loss = sum(out.mean() for out in model(*_pair()))
    loss.backward()
    assert model.feature_extraction.firstconv[0][0].weight.grad is None
    assert model.patch.weight.grad is None and model.classif_att[2].weight.grad is None
    assert model.classif2[2].weight.grad is not None and model.concatconv[2].weight.grad is not None


@pytest.mark.parametrize(
    "left_shape, right_shape, message",
    [
        ((1, 3, 375, 1242), (1, 3, 375, 1242), r"divisible by 16: pad to 384x1248.*StereoMatcher"),
        ((1, 3, 32, 64), (1, 3, 32, 80), r"differ in shape"),
        ((3, 32, 64), (3, 32, 64), r"\[B,3,H,W\]"),
        ((1, 1, 32, 64), (1, 1, 32, 64), r"3 \(RGB\) channels"),
    ],
)
def test_bad_input_is_a_clear_value_error(tiny_model, left_shape, right_shape, message):
    with pytest.raises(ValueError, match=message):
        tiny_model(torch.zeros(left_shape), torch.zeros(right_shape))


def test_check_stereo_pair_rules():
    check_stereo_pair(torch.zeros(2, 3, 64, 96), torch.zeros(2, 3, 64, 96), 32)
    with pytest.raises(ValueError, match="float"):
        check_stereo_pair(torch.zeros(1, 3, 32, 32, dtype=torch.uint8), torch.zeros(1, 3, 32, 32), 16)
    with pytest.raises(ValueError, match="left image .* list"):
        check_stereo_pair([1, 2], torch.zeros(1, 3, 32, 32), 16)
    with pytest.raises(ValueError, match="pad to 64x128"):
        check_stereo_pair(torch.zeros(1, 3, 50, 100), torch.zeros(1, 3, 50, 100), 32)


def test_padded_size():
    assert padded_size(375, 1242, 16) == (384, 1248)
    assert padded_size(384, 1248, 16) == (384, 1248)
    assert padded_size(1, 33, 32) == (32, 64)


def test_constructor_rejects_unsupported_options():
    with pytest.raises(ValueError, match="multiple of 64"):
        ACVNet(max_disp=100)
    with pytest.raises(ValueError, match="cannot both"):
        ACVNet(attention_only=True, freeze_attention=True)


def test_other_max_disp_changes_the_volume_depth():
    torch.manual_seed(0)
    model = create_model("acvnet_small", max_disp=128).train()
    with torch.no_grad():
        outputs = model(*_pair())
    assert len(outputs) == 4 and all(o.shape == (1, 32, 64) for o in outputs)
    assert all(float(o.max()) <= 127 for o in outputs)


# ----------------------------------------------------------------------------- building blocks
def test_conv_bn_blocks_have_released_key_layout_and_shapes():
    assert set(convbn(3, 8, 3, 1, 1, 1).state_dict()) >= {"0.weight", "1.running_mean"}
    assert convbn(4, 4, 3, 1, 1, 2)(torch.zeros(1, 4, 9, 9)).shape == (1, 4, 9, 9)  # dilation pads
    assert convbn_3d(4, 6, 3, 2, 1)(torch.zeros(1, 4, 8, 8, 8)).shape == (1, 6, 4, 4, 4)
    pair = convbn_3d_pair(4, 6, final_relu=True)
    assert [type(m) for m in pair] == [nn.Sequential, nn.ReLU, nn.Sequential, nn.ReLU]
    assert len(convbn_3d_pair(4, 6)) == 3
    assert deconvbn_3d(6, 4)(torch.zeros(1, 6, 3, 4, 5)).shape == (1, 4, 6, 8, 10)


def test_init_gwc_weights_follows_the_released_rule():
    torch.manual_seed(0)
    model = nn.Sequential(nn.Conv3d(8, 64, 3), nn.BatchNorm3d(64), nn.Linear(8, 8), nn.ConvTranspose3d(4, 4, 3))
    model[1].weight.data.fill_(3)
    default_deconv = model[3].weight.detach().clone()
    init_gwc_weights(model)
    assert model[0].weight.std().item() == pytest.approx(math.sqrt(2 / (27 * 64)), rel=0.05)
    assert torch.all(model[1].weight == 1) and torch.all(model[1].bias == 0)
    assert torch.all(model[2].bias == 0)
    torch.testing.assert_close(model[3].weight, default_deconv)


def test_basic_block_has_no_relu_after_the_add():
    block = BasicBlock(4, 8, stride=2, dilation=1).eval()
    for module in block.modules():
        if isinstance(module, nn.BatchNorm2d):
            module.bias.data.fill_(-5.0)  # makes the sum negative
    out = block(torch.randn(1, 4, 8, 8))
    assert out.shape == (1, 8, 4, 4) and out.min() < 0


def test_feature_resnet_is_quarter_resolution_320_channels():
    features = FeatureResNet().eval()
    assert features(torch.randn(1, 3, 32, 48)).shape == (1, 320, 8, 12)


def _released_window_attention(block: WindowAttention3d, x: torch.Tensor) -> torch.Tensor:
    """The released attention_block forward, line by line (mask built with its ``[-0:]`` slices)."""
    B, C, D, H0, W0 = x.shape
    b0, b1, b2 = block.block
    pad_r, pad_b = (b2 - W0 % b2) % b2, (b1 - H0 % b1) % b1
    x = F.pad(x, (0, pad_r, 0, pad_b))
    B, C, D, H, W = x.shape
    d, h, w = D // b0, H // b1, W // b2
    x = x.view(B, C, d, b0, h, b1, w, b2).permute(0, 2, 4, 6, 3, 5, 7, 1)
    qkv = block.qkv_3d(x).reshape(B, d * h * w, b0 * b1 * b2, 3, block.num_heads, C // block.num_heads)
    q, k, v = qkv.permute(3, 0, 1, 4, 2, 5)
    attn = (q @ k.transpose(-2, -1)) * block.scale
    if pad_r > 0 or pad_b > 0:
        mask = torch.zeros((1, H, W))
        mask[:, -pad_b:, :].fill_(1)
        mask[:, :, -pad_r:].fill_(1)
        mask = mask.reshape(1, h, b1, w, b2).transpose(2, 3).reshape(1, h * w, b1 * b2)
        attn_mask = mask.unsqueeze(2) - mask.unsqueeze(3)
        attn_mask = attn_mask.masked_fill(attn_mask != 0, -1000.0).masked_fill(attn_mask == 0, 0.0)
        attn = attn + attn_mask.repeat(1, d, b0, b0).unsqueeze(2)
    attn = torch.softmax(attn, dim=-1)
    x = (attn @ v).view(B, d, h, w, block.num_heads, b0, b1, b2, -1).permute(0, 4, 8, 1, 5, 2, 6, 3, 7)
    x = x.reshape(B, C, D, H, W)[:, :, :, :H0, :W0]
    return block.final1x1(x)


@pytest.mark.parametrize("height, width", [(6, 13), (8, 13), (6, 16), (8, 8)])
def test_window_attention_equals_released_block_including_mask_quirk(height, width):
    torch.manual_seed(0)
    block = WindowAttention3d(32, num_heads=16)
    volume = torch.randn(2, 32, 8, height, width)
    with torch.no_grad():
        torch.testing.assert_close(block(volume), _released_window_attention(block, volume), atol=1e-5, rtol=1e-5)


def test_padding_attention_mask_only_acts_with_both_pads():
    assert padding_attention_mask(8, 16, 0, 3, 2, (4, 4, 4)) is None
    assert padding_attention_mask(8, 16, 2, 0, 2, (4, 4, 4)) is None
    mask = padding_attention_mask(8, 8, 2, 3, 2, (4, 4, 4))
    assert mask.shape == (2 * 2 * 2, 1, 64, 64)
    # Window (d=0, h=0, w=0) holds only real positions: nothing masked there.
    assert torch.all(mask[0] == 0)
    # Last window: token (0, 0, 0) is real, token (0, 3, 3) padded → masked pair.
    assert mask[-1, 0, 0, 15] == -1000.0 and mask[-1, 0, 15, 15] == 0.0


def test_hourglass_keeps_shape():
    hourglass = Hourglass(4, num_heads=4).eval()
    assert hourglass(torch.randn(1, 4, 16, 8, 12)).shape == (1, 4, 16, 8, 12)


def test_patch_conv_is_depthwise_and_size_preserving():
    conv = mapm.patch_conv(4, dilation=3)
    assert conv.weight.shape == (4, 1, 1, 3, 3) and conv.bias is None
    assert conv(torch.randn(1, 4, 2, 9, 9)).shape == (1, 4, 2, 9, 9)


def test_multi_level_patch_volume_applies_each_level_to_its_groups():
    patch, levels = mapm.patch_conv(5, 1), [mapm.patch_conv(2, 1), mapm.patch_conv(3, 2)]
    with torch.no_grad():
        patch.weight.zero_()[:, 0, 0, 1, 1] = 1.0  # identity
    volume = torch.randn(1, 5, 2, 6, 6)
    out = mapm.multi_level_patch_volume(volume, patch, levels)
    torch.testing.assert_close(out[:, :2], levels[0](volume[:, :2]))
    torch.testing.assert_close(out[:, 2:], levels[1](volume[:, 2:]))


def test_attention_logits_chains_stem_hourglass_head():
    stem, hourglass, head = nn.Identity(), nn.Identity(), nn.Conv3d(3, 1, 1)
    volume = torch.randn(1, 3, 2, 4, 4)
    torch.testing.assert_close(mapm.attention_logits(volume, stem, hourglass, head), head(volume))


def test_attention_filtered_volume_is_softmax_over_disparity_times_volume():
    logits, volume = torch.randn(1, 1, 5, 3, 3), torch.randn(1, 4, 5, 3, 3)
    filtered = mapm.attention_filtered_volume(logits, volume)
    torch.testing.assert_close(filtered, volume * logits.softmax(dim=2))
    torch.testing.assert_close(mapm.attention_filtered_volume(logits, torch.ones(1, 2, 5, 3, 3)).sum(2), torch.ones(1, 2, 3, 3))


def test_regression_functions():
    probability = torch.zeros(1, 6, 1, 2)
    probability[0, 2, 0, 0], probability[0, 3, 0, 0] = 0.5, 0.5
    probability[0, 0, 0, 1], probability[0, 5, 0, 1] = 0.5, 0.5
    disparity = reg.disparity_regression(probability)
    torch.testing.assert_close(disparity, torch.tensor([[[2.5, 2.5]]]))
    torch.testing.assert_close(reg.probability_near(probability, disparity), torch.tensor([[[1.0, 0.0]]]))
    cost = torch.randn(1, 1, 3, 2, 2)
    probability = reg.disparity_probability(cost, 12, (8, 8))
    assert probability.shape == (1, 12, 8, 8)
    torch.testing.assert_close(probability.sum(1), torch.ones(1, 8, 8))
    torch.testing.assert_close(reg.predict_disparity(cost, 12, (8, 8)), reg.disparity_regression(probability))
    head = reg.cost_head(4)
    assert head(torch.randn(1, 4, 3, 4, 4)).shape == (1, 1, 3, 4, 4) and head[2].bias is None



@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_channels_last_attention_concat_volume_is_the_standard_one(dtype):
    torch.manual_seed(0)
    width = 9 if dtype == torch.float32 else 4  # bf16: more disparities than columns
    logits, left, right = torch.randn(2, 1, 6, 3, width), torch.randn(2, 4, 3, width), torch.randn(2, 4, 3, width)
    expected = mapm.attention_filtered_volume(logits, concat_volume(left, right, 6))
    fast_left, fast_right = (t.to(dtype).contiguous(memory_format=torch.channels_last) for t in (left, right))
    with torch.no_grad():
        volume = mapm.attention_concat_volume(logits, fast_left, fast_right, 6)
    assert volume.is_contiguous(memory_format=torch.channels_last_3d) and volume.dtype == dtype
    torch.testing.assert_close(volume.float(), expected, atol=0 if dtype == torch.float32 else 2e-2, rtol=0 if dtype == torch.float32 else 1e-2)

def test_linear_upsampling_matrix_is_interpolate():
    values = torch.randn(2, 7, 5)
    matrix = reg.linear_upsampling_matrix(7, 23)
    expected = F.interpolate(values.transpose(1, 2), size=23, mode="linear", align_corners=False)
    torch.testing.assert_close(matrix @ values, expected.transpose(1, 2))
    torch.testing.assert_close(matrix.sum(1), torch.ones(23))


@pytest.mark.parametrize("chunk_elements", [64, 1 << 20])
def test_upsampled_regression_matches_full_volume(monkeypatch, chunk_elements):
    monkeypatch.setattr(reg, "_CHUNK_ELEMENTS", chunk_elements)
    torch.manual_seed(0)
    cost = 3 * torch.randn(2, 1, 12, 10, 14)
    cost[0, 0, 3, 2, 5] += 300.0  # a spike no up-sampled level reaches: the max must be taken after the blend
    size = (40, 56)
    disparity, confidence = reg.upsampled_regression(cost, 48, size, confidence_radius=2.0)
    probability = reg.disparity_probability(cost, 48, size)
    expected = reg.disparity_regression(probability)
    torch.testing.assert_close(disparity, expected, atol=1e-4, rtol=0)
    torch.testing.assert_close(confidence, reg.probability_near(probability, expected, 2.0), atol=1e-5, rtol=0)
    assert reg.upsampled_regression(cost, 48, size)[1] is None
