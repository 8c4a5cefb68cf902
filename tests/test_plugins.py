"""GwcNet/PSMNet baselines, the ACV / Fast-ACV / VAP plug-ins, the ablations and the profiler."""
from __future__ import annotations

import json

import pytest
import torch

from acvstereo import cli
from acvstereo.modules.compact_volume import compact_concat_volume
from acvstereo.modules.feature_resnet import FeatureResNet
from acvstereo.modules.guided_hourglass import GuidedHourglass
from acvstereo.modules.hourglass import Hourglass
from acvstereo.modules.psm_hourglass import PSMHourglass
from acvstereo.modules import stages
from acvstereo.modules.spp import SpatialPyramidPooling
from acvstereo.modules.volumes import concat_volume
from acvstereo.models.gwcnet import deep_supervision_weights
from acvstereo.profiling import (
    PAPER_STAGES,
    STAGE_NAMES,
    count_flops,
    count_parameters,
    fine_stage_breakdown,
    parse_size,
    profile_model,
    stage_breakdown,
)
from acvstereo.registry import create_model

from conftest import assert_parity, parity_fraction

# Paper Tabs. "acv", "acv_performance", "vs_cascade" (millions of parameters).
PAPER_PARAMS = {
    "gwcnet": 6.91, "gwc_att": 7.02, "gwc_att_hg": 7.40, "gwc_att_hg_s": 7.40, "gwc_acv_3": 7.40,
    "gwcnet_acv": 7.40, "gwc_acv_2": 6.22, "gwc_acv_1": 5.04, "gwc_acv_0": 3.86, "psmnet": 5.22,
    "psmnet_acv": 5.53, "psmnet_fast_acv": 4.52, "gwcnet_fast_acv": 5.35,
}
# (numerator, denominator, paper ratio) of FLOPs at 960x512 (Tab. "vs_cascade").
PAPER_FLOP_RATIOS = [
    ("gwcnet_fast_acv", "gwcnet", 456.5 / 976.4),
    ("psmnet_fast_acv", "psmnet", 436.8 / 961.9),
    ("gwcnet_acv", "gwcnet", 1071.9 / 976.4),
]
ACV_FAMILY = ["gwcnet", "gwcnet_vap", "gwcnet_acv", "gwc_att", "gwc_att_hg", "gwc_acv_0", "gwc_acv_1"]
PSM_FAMILY = ["psmnet", "psmnet_vap", "psmnet_acv"]
FAST_FAMILY = ["gwcnet_fast_acv", "psmnet_fast_acv"]


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny 3D volumes run fastest on one thread (and do not fight other processes for cores)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("name, paper", sorted(PAPER_PARAMS.items()))
def test_parameter_counts_match_the_paper(name, paper):
    count = count_parameters(create_model(name))
    assert abs(count / 1e6 - paper) / paper < 0.03, f"{name}: {count} vs {paper} M"


def test_gwc_acv_2_is_the_papers_acvnet():
    assert count_parameters(create_model("gwc_acv_2")) == count_parameters(create_model("acvnet_small"))


@pytest.mark.parametrize("numerator, denominator, paper", PAPER_FLOP_RATIOS)
def test_flop_ratios_match_the_paper(numerator, denominator, paper):
    ratio = count_flops(numerator, 512, 960, convention="paper") / count_flops(denominator, 512, 960, convention="paper")
    assert abs(ratio - paper) / paper < 0.10, f"{numerator}/{denominator} = {ratio:.3f}, paper {paper:.3f}"


def test_paper_convention_reproduces_the_gwcnet_count():
    paper_macs = count_flops("gwcnet", 512, 960, convention="paper")
    assert abs(paper_macs / 1e9 - 976.4) / 976.4 < 0.03
    assert count_flops("gwcnet", 512, 960) > 2 * paper_macs * 0.6  # torch: 2 per MAC, deconvs by input


def test_count_flops_rejects_an_unknown_convention():
    with pytest.raises(ValueError, match="convention"):
        count_flops("gwcnet", 64, 128, convention="thop")


def _pair(height, width, batch=1, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return tuple(torch.randn(batch, 3, height, width, generator=generator) for _ in range(2))


def _forward_backward(name, height, width, batch, **kwargs):
    torch.manual_seed(0)
    model = create_model(name, max_disp=64, **kwargs).train()
    left, right = _pair(height, width, batch)
    outputs = model(left, right)
    assert len(outputs) == len(model.loss_weights)
    assert all(out.shape == (batch, height, width) and torch.isfinite(out).all() for out in outputs)
    sum(weight * out.mean() for weight, out in zip(model.loss_weights, outputs)).backward()
    trained = [p for p in model.parameters() if p.grad is not None and p.grad.abs().sum() > 0]
    assert len(trained) > 0.8 * len(list(model.parameters()))
    model.eval()
    with torch.no_grad():
        (final,) = model(left, right)
    assert final.shape == (batch, height, width)
    return model, outputs


@pytest.mark.parametrize("name", ACV_FAMILY + PSM_FAMILY)
def test_forward_and_backward(name):
    _forward_backward(name, 16, 32, batch=2 if name in PSM_FAMILY else 1)


@pytest.mark.parametrize("name", FAST_FAMILY)
def test_fast_acv_plugins_forward_and_backward(name):
    model, _ = _forward_backward(name, 32, 64, batch=2, k=8)
    assert model.volume.sampler.k == 8


@pytest.mark.parametrize("name, height, width, options", [
    ("psmnet", 16, 32, {}), ("gwcnet_vap", 16, 32, {}), ("psmnet_fast_acv", 32, 64, {"k": 8})])
def test_eval_confidence_of_each_prediction_stage(name, height, width, options):
    torch.manual_seed(0)
    model = create_model(name, max_disp=64, **options).eval()
    left, right = _pair(height, width)
    with torch.no_grad():
        (plain,) = model(left, right)
        disparity, confidence = model(left, right, return_confidence=True)
    assert torch.allclose(disparity, plain, atol=1e-4)
    assert confidence.shape == plain.shape and 0 <= confidence.min() and confidence.max() <= 1
    with pytest.raises(ValueError, match="eval mode"):
        model.train()(left, right, return_confidence=True)


def test_attention_supervision_is_a_training_setting():
    supervised, unsupervised = create_model("gwc_att_hg_s"), create_model("gwc_att_hg")
    assert supervised.supervise_attention and not unsupervised.supervise_attention
    assert count_parameters(supervised) == count_parameters(unsupervised)
    assert len(supervised.loss_weights) == len(unsupervised.loss_weights) + 1 == 5
    assert not create_model("gwc_att").supervise_attention


def test_attention_only_mode():
    model = create_model("gwcnet_acv", max_disp=64, attention_only=True).train()
    (attention,) = model(*_pair(16, 32))
    assert attention.shape == (1, 16, 32) and model.loss_weights == (1.0,)
    with pytest.raises(ValueError, match="no attention branch"):
        create_model("gwcnet", attention_only=True)
    with pytest.raises(ValueError, match="not supervised"):
        create_model("gwc_att_hg", attention_only=True)


def test_bad_sizes_and_options_are_one_line_errors():
    with pytest.raises(ValueError, match="multiple of 64"):
        create_model("gwcnet_acv", max_disp=96)
    with pytest.raises(ValueError, match="k must be"):
        create_model("gwcnet_fast_acv", k=50)
    with pytest.raises(ValueError, match="divisible by 32"):
        create_model("psmnet_fast_acv", max_disp=64, k=8).eval()(*_pair(16, 32))


def test_fast_acvnet_k_is_a_parameter():
    for k in (16, 24, 32, 48):
        assert create_model("fast_acvnet", k=k).sampler.k == k


def test_deep_supervision_weights():
    assert deep_supervision_weights(4) == (0.5, 0.5, 0.7, 1.0)
    assert deep_supervision_weights(3) == (0.5, 0.7, 1.0)
    assert deep_supervision_weights(1) == (1.0,)
    assert deep_supervision_weights(0) == ()


# ----------------------------------------------------------------------------- shared blocks


def test_concat_volume_can_zero_the_left_half():
    left, right = torch.ones(1, 2, 3, 5), torch.ones(1, 2, 3, 5)
    masked = concat_volume(left, right, 4, zero_left_invalid=True)
    assert torch.equal(masked[:, :2], masked[:, 2:])  # both halves zero exactly where x < d
    assert masked[0, 0, 3, 0, :3].sum() == 0 and masked[0, 0, 3, 0, 3:].sum() == 2
    assert concat_volume(left, right, 4)[:, :2].min() == 1


def test_hourglass_without_window_attention():
    plain = Hourglass(4, window_attention=False)
    assert plain.attention_block is None
    assert count_parameters(plain) < count_parameters(Hourglass(4))
    assert plain(torch.randn(1, 4, 8, 8, 8)).shape == (1, 4, 8, 8, 8)


def test_feature_levels_are_the_forward_channels():
    features = FeatureResNet().eval()
    image = torch.randn(1, 3, 16, 16)
    with torch.no_grad():
        levels = features.levels(image)
        assert [level.shape[1] for level in levels] == [64, 128, 128]
        assert torch.equal(torch.cat(levels, dim=1), features(image))


def test_spp_and_psm_hourglass_shapes():
    spp = SpatialPyramidPooling().eval()
    assert spp(torch.randn(1, 128, 6, 10)).shape == (1, 128, 6, 10)
    out, pre, post = PSMHourglass(4)(torch.randn(1, 4, 8, 8, 8), None, None)
    assert out.shape == (1, 4, 8, 8, 8) and pre.shape == post.shape == (1, 8, 4, 4, 4)


# ----------------------------------------------------------------------------- profiling


def test_parse_size():
    assert parse_size("512x960") == (512, 960)
    for bad in ("512", "0x3", "ax3", "1x2x3"):
        with pytest.raises(ValueError, match="HxW"):
            parse_size(bad)


def test_stage_clock_charges_the_innermost_stage(monkeypatch):
    ticks = iter([0.0, 0.001, 0.003, 0.004, 0.006, 0.010])  # enter, open, open inner, close, close, exit
    monkeypatch.setattr(stages.StageClock, "_now", lambda self: next(ticks))
    with stages.StageClock() as clock:
        with stages.stage("aggregation"):
            with stages.stage("volumes"):
                pass
    assert clock.ms == pytest.approx({"features": 0.0, "volumes": 1.0, "attention": 0.0, "aggregation": 4.0,
                                      "regression": 0.0, "upsampling": 0.0, "other": 5.0})


def test_stage_marks_outside_a_clock_and_their_errors():
    with stages.stage("features"):  # no clock: nothing to charge
        pass
    assert stages.in_stage("features")(lambda x: 2 * x)(3) == 6
    with pytest.raises(ValueError, match="unknown stage 'voxels'"):
        with stages.StageClock(), stages.stage("voxels"):
            pass
    with pytest.raises(RuntimeError, match="already running"):
        with stages.StageClock(), stages.StageClock():
            pass
    class Unmarked(torch.nn.Module):
        def forward(self, left, right):
            return [left - right]

    with pytest.raises(ValueError, match="Unmarked marks no stages"):
        fine_stage_breakdown(Unmarked(), *_pair(4, 4), repeats=1)


@pytest.mark.parametrize("name, unmarked", [
    ("acvnet_small", {"upsampling"}),        # its up-sampling is fused with the regression
    ("fast_acvnet", set()), ("fast_acvnet_plus", set()),
    ("gwc_acv_0", {"upsampling"}), ("psmnet", {"upsampling"}),  # (psmnet: an empty attention stage)
])
def test_every_model_marks_its_stages(name, unmarked):
    fine, total = fine_stage_breakdown(create_model(name).eval(), *_pair(64, 96), repeats=1, warmup=0)
    assert {stage for stage, ms in fine.items() if ms == 0} == unmarked
    assert fine["other"] < 0.05 * total


def test_stage_breakdown_covers_the_forward():
    model = create_model("gwc_acv_0", max_disp=64).eval()
    coarse, total = stage_breakdown(model, *_pair(16, 32), repeats=1)
    assert tuple(coarse) == STAGE_NAMES == tuple(PAPER_STAGES) and all(ms > 0 for ms in coarse.values())
    assert sum(coarse.values()) == pytest.approx(total, rel=1e-6)


def test_profile_model_without_timing():
    profile = profile_model("psmnet", 64, 128, timing=False)
    assert profile.parameters == count_parameters(create_model("psmnet"))
    assert profile.paper_macs < profile.flops and profile.total_ms is None


def test_profile_command_json_and_errors(tmp_path, capsys):
    target = tmp_path / "profile.json"
    assert cli.main(["profile", "gwc_acv_0", "--size", "16x32", "--repeats", "1", "--json", str(target)]) == 0
    (row,) = json.loads(target.read_text())
    assert row["model"] == "gwc_acv_0" and set(row["stage_ms"]) == {
        "feature_extraction", "cost_volume", "aggregation", "prediction"}
    assert "gwc_acv_0" in capsys.readouterr().out
    assert cli.main(["profile", "gwc_acv_0", "--no-timing", "--json", str(target)]) == 2
    assert "exists" in capsys.readouterr().err
    assert cli.main(["profile"]) == 2
    assert cli.main(["profile", "gwcnet", "--size", "20x32", "--no-timing"]) == 2
    assert "divisible by 16" in capsys.readouterr().err


# ----------------------------------------------------------------------------- Fast-ACV cascade ablation


CASCADES = ["fast_cascade_hg1", "fast_cascade_hg2", "fast_cascade_hg3"]


def _key_shapes(name):
    return {k: tuple(v.shape) for k, v in create_model(name).state_dict().items()}


def test_cascade_hg1_has_fast_acvnets_keys_and_more_hourglasses_only_add_keys():
    previous = _key_shapes("fast_acvnet")
    assert _key_shapes("fast_cascade_hg1") == previous
    for index, name in enumerate(CASCADES[1:]):
        keys = _key_shapes(name)
        added = {".".join(k.split(".")[:2]) for k in set(keys) - set(previous)}
        assert set(previous) <= set(keys) and added == {f"stacked_hourglasses.{index}"}, (name, added)
        previous = keys


@pytest.mark.parametrize("name", CASCADES)
def test_cascade_train_outputs_and_loss_weights(name):
    count = int(name[-1])
    model, outputs = _forward_backward_fast(name)
    assert len(outputs) == len(model.loss_weights) == 4 + 2 * (count - 1)
    quarter = [tuple(out.shape) for out in outputs[1::2]]
    assert all(tuple(out.shape) == (2, 64, 128) for out in outputs[::2]) and set(quarter) == {(2, 16, 32)}
    assert model.loss_weights[:4] == (1.0, 0.3, 0.5, 0.3)
    extra = model.loss_weights[4:]
    assert extra == {1: (), 2: (0.7, 0.21), 3: (0.5, 0.15, 0.7, 0.21)}[count]
    assert create_model(name, attention_only=True).loss_weights == (1.0, 0.3)


def _forward_backward_fast(name):
    torch.manual_seed(0)
    model = create_model(name, max_disp=96).train()
    left, right = _pair(64, 128, batch=2)
    outputs = model(left, right)
    assert all(torch.isfinite(out).all() for out in outputs)
    sum(weight * out.mean() for weight, out in zip(model.loss_weights, outputs)).backward()
    untrained = {n for n, p in model.named_parameters() if p.grad is None}
    assert untrained == {"hourglass.conv1_up.bn.weight", "hourglass.conv1_up.bn.bias"}  # released, unused
    model.eval()
    with torch.no_grad():
        assert [tuple(out.shape) for out in model(left, right)] == [(2, 64, 128)]
    return model, outputs


def test_cascade_keeps_the_hypotheses_but_not_the_attention_filter(reference_dir):
    """With Fast-ACVNet's fixture weights, the attention outputs (features, correlation, VAP, F2I) are
    the reference's, while the final disparity changes because the volume is no longer weighted."""
    checkpoint = str(reference_dir / "fixtures" / "fast_acvnet.ckpt")
    cases = torch.load(reference_dir / "fixtures" / "fast_acvnet_cases.pt", map_location="cpu", weights_only=True)
    case = cases["cases"]["noise_128x256"]
    cascade = create_model("fast_cascade_hg1", checkpoint=checkpoint).train()
    with torch.no_grad():
        outputs = cascade(case["left"], case["right"])
    assert_parity(outputs[2:], case["train_out"][2:], "fast_cascade_hg1 attention outputs")
    assert parity_fraction(outputs[0], case["train_out"][0]) < 0.5


def test_compact_volume_without_weights_is_the_plain_concatenation():
    generator = torch.Generator().manual_seed(0)
    left, right = torch.randn(1, 2, 3, 8, generator=generator), torch.randn(1, 2, 3, 8, generator=generator)
    hypotheses = torch.randint(0, 4, (1, 5, 3, 8), generator=generator).float()
    unweighted = compact_concat_volume(left, right, hypotheses, None)
    assert torch.equal(unweighted, compact_concat_volume(left, right, hypotheses, torch.ones(1, 1, 5, 3, 8)))


def test_stacked_guided_hourglass_hands_on_its_volume():
    pyramid_channels = (6, 6, 10, 12)
    refine = GuidedHourglass(4, pyramid_channels, first_level=0, multipliers=(2, 4), refine_head=True).eval()
    pyramid = [torch.randn(1, c, 16 // 2**i, 16 // 2**i) for i, c in enumerate(pyramid_channels)]
    volume = torch.randn(1, 4, 8, 16, 16)
    with torch.no_grad():
        upsampled = refine.upsampled_volume(volume, pyramid)
        assert upsampled.shape == volume.shape
        torch.testing.assert_close(refine.cost(upsampled), refine(volume, pyramid), rtol=0, atol=0)
    plain = GuidedHourglass(4, pyramid_channels, first_level=0, multipliers=(2, 4), refine_head=False)
    with pytest.raises(ValueError, match="refine head"):
        plain.upsampled_volume(volume, pyramid)


def test_num_hourglasses_must_be_positive():
    with pytest.raises(ValueError, match="num_hourglasses"):
        create_model("fast_acvnet", num_hourglasses=0)
