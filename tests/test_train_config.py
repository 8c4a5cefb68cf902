"""Training configs: losses, schedules, shipped configs, overrides, the checks before a run."""
from __future__ import annotations

import json
import warnings

import pytest
import torch
import yaml

from acvstereo.cli import main as cli_main
from acvstereo.train.config import (
    ConfigError,
    DataConfig,
    StageConfig,
    apply_overrides,
    config_from_dict,
    config_to_dict,
    load_config,
    resolve_config_path,
    shipped_configs,
)
from acvstereo.train.checks import validate_config
from acvstereo.train.losses import (
    ground_truth_like,
    masked_smooth_l1,
    multi_output_loss,
    reference_loss_weights,
    training_mode,
    valid_disparity_mask,
)
from acvstereo.train.schedule import lr_at_epoch, lr_at_step
from acvstereo.train.trainer import run_training

from train_fixtures import TINY_CONFIG, helper, train_records  # noqa: F401  (fixtures)


# ----------------------------------------------------------------------------- losses and schedule


def test_masked_smooth_l1_counts_only_valid_pixels():
    gt = torch.tensor([[[0.0, 5.0, 250.0, 10.0]]])
    prediction = torch.tensor([[[9.0, 5.5, 0.0, 13.0]]])
    # Valid: 5.0 (|e|=0.5 -> 0.125) and 10.0 (|e|=3 -> 2.5); 0 and >= max_disp are skipped.
    assert masked_smooth_l1(prediction, gt, 192) == pytest.approx((0.125 + 2.5) / 2)
    assert valid_disparity_mask(gt, 192).tolist() == [[[False, True, False, True]]]
    empty = masked_smooth_l1(prediction.requires_grad_(), torch.zeros_like(gt), 192)
    assert empty.item() == 0.0 and empty.requires_grad


def test_masked_smooth_l1_equals_the_released_selection_mean_and_ignores_unknown_pixels():
    generator = torch.Generator().manual_seed(0)
    gt = torch.rand(2, 16, 24, generator=generator) * 250
    gt[:, ::3] = 0.0
    gt[0, 1, :5] = float("nan")
    prediction = (torch.rand(2, 16, 24, generator=generator) * 200).requires_grad_()
    mask = valid_disparity_mask(gt, 192)
    reference = prediction.detach().clone().requires_grad_()
    released = torch.nn.functional.smooth_l1_loss(reference[mask], gt[mask], beta=1.0, reduction="mean")
    loss = masked_smooth_l1(prediction, gt, 192)
    loss.backward(), released.backward()
    assert loss.item() == pytest.approx(released.item(), rel=1e-6)
    assert torch.allclose(prediction.grad, reference.grad, atol=1e-9)
    assert torch.isfinite(prediction.grad).all() and (prediction.grad[~mask] == 0).all()


def test_low_resolution_outputs_use_nearest_ground_truth_unscaled():
    gt = torch.arange(64, dtype=torch.float32).view(1, 8, 8) + 1
    low = ground_truth_like(gt, torch.zeros(1, 2, 2))
    assert torch.equal(low, gt[:, ::4, ::4])  # cv2.INTER_NEAREST picks the same pixels
    outputs = [gt.clone(), gt[:, ::4, ::4] + 1.0]
    total, terms = multi_output_loss(outputs, gt, [1.0, 0.3], 192)
    assert terms[0].item() == 0.0 and terms[1].item() == pytest.approx(0.5)
    assert total.item() == pytest.approx(0.15)
    with pytest.raises(ValueError, match="2 outputs but 3 loss weights"):
        multi_output_loss(outputs, gt, [1.0, 0.3, 0.5], 192)


def test_reference_loss_weights():
    assert reference_loss_weights("acvnet", attention_only=True) == (1.0,)
    assert reference_loss_weights("acvnet_small", freeze_attention=True) == (0.5, 0.7, 1.0)
    assert reference_loss_weights("acvnet") == (0.5, 0.5, 0.7, 1.0)
    assert reference_loss_weights("fast_acvnet_plus") == (1.0, 0.3, 0.5, 0.3)
    assert reference_loss_weights("fast_acvnet", attention_only=True) == (1.0, 0.3)
    assert reference_loss_weights("fast_acvnet", freeze_attention=True) is None
    assert reference_loss_weights("unknown") is None
    assert training_mode(False, True) == "freeze_attention"


def test_lr_milestones_halve_or_divide_by_ten():
    sceneflow = StageConfig(lr=1e-3, lr_milestones=[20, 32, 40, 48, 56], lr_gamma=0.5)
    assert [lr_at_epoch(sceneflow, e) for e in (0, 19, 20, 31, 32, 63)] == pytest.approx(
        [1e-3, 1e-3, 5e-4, 5e-4, 2.5e-4, 1e-3 / 32])
    kitti = StageConfig(lr=1e-3, lr_milestones=[400], lr_gamma=0.1)
    assert lr_at_epoch(kitti, 399) == pytest.approx(1e-3) and lr_at_epoch(kitti, 400) == pytest.approx(1e-4)


def test_warmup_ramps_the_lr_linearly_then_follows_the_epochs():
    stage = StageConfig(lr=1e-3, lr_milestones=[2], warmup_steps=4)
    assert [lr_at_step(stage, 0, step) for step in range(5)] == pytest.approx([2.5e-4, 5e-4, 7.5e-4, 1e-3, 1e-3])
    assert lr_at_step(stage, 2, 20) == pytest.approx(5e-4)
    assert lr_at_step(StageConfig(lr=1e-3), 0, 0) == pytest.approx(1e-3)


def test_training_applies_the_warmup_per_step(helper, tmp_path):
    raw = {**TINY_CONFIG, "save_every_steps": 0, "steps_per_epoch": 3,
           "stages": [{"epochs": 2, "lr": 0.01, "warmup_steps": 4, "loss_weights": [1.0, 0.3]}]}
    run_training(config_from_dict(raw), tmp_path / "run", train_set=helper.ShiftedPairs(12))
    logged = [record["lr"] for _, record in sorted(train_records(tmp_path / "run").items())]
    assert logged == pytest.approx([0.0025, 0.005, 0.0075, 0.01, 0.01, 0.01])


# ----------------------------------------------------------------------------- configs


def test_shipped_configs_load_by_name_and_validate():
    names = shipped_configs()
    for expected in ("acvnet_sceneflow", "acvnet_kitti", "fast_acvnet_sceneflow", "fast_acvnet_plus_kitti",
                     "synthetic_fast_acvnet"):
        assert expected in names
    for name in names:
        config = load_config(name)
        validate_config(config, check_paths=False)
    acv = load_config("acvnet_sceneflow.yaml")
    assert [s.attention_only for s in acv.stages] == [True, False, False]
    assert [s.freeze_attention for s in acv.stages] == [False, True, False]
    assert [s.loss_weights for s in acv.stages] == [[1.0], [0.5, 0.7, 1.0], [0.5, 0.5, 0.7, 1.0]]
    assert acv.batch_size == 20 and acv.stages[0].lr_milestones == [20, 32, 40, 48, 56]
    fast = load_config("fast_acvnet_sceneflow")
    assert [(s.epochs, s.attention_only) for s in fast.stages] == [(24, True), (24, False)]
    assert fast.stages[1].loss_weights == [1.0, 0.3, 0.5, 0.3]
    assert resolve_config_path("synthetic_fast_acvnet").is_file()


def test_overrides_and_round_trip(tmp_path):
    config = load_config("synthetic_fast_acvnet", ["batch_size=2", "stages.0.epochs=3", "stages.0.lr=1e-4",
                                                   "train_data.0.options.n=5", "val_data=null"])
    assert config.batch_size == 2 and config.stages[0].epochs == 3 and config.stages[0].lr == 1e-4
    assert config.train_data[0].options["n"] == 5 and config.val_data is None
    assert config_from_dict(config_to_dict(config)) == config
    raw = apply_overrides({"a": {"b": [1, 2]}}, ["a.b.1=7", "a.c=x"])
    assert raw == {"a": {"b": [1, 7], "c": "x"}}
    single = config_from_dict({"model": "tiny", "stages": [{}], "train_data": {"name": "synthetic"}})
    assert single.train_data == [DataConfig()]


@pytest.mark.parametrize("changes, message", [
    ({"batchsize": 4}, "unknown key 'batchsize', did you mean 'batch_size'"),
    ({"stages": [{"epoch": 3}]}, "unknown key 'stages.0.epoch', did you mean 'epochs'"),
    ({"batch_size": "four"}, "batch_size must be int, got str 'four'"),
    ({"stages": [{"lr": "fast"}]}, "stages.0.lr must be float"),
    ({"freeze_bn": 1}, "freeze_bn must be bool"),
    ({"model": "acvnett"}, "unknown model 'acvnett'"),
    ({"model": "acvnet", "max_disp": 96, "stages": [{"attention_only": True}]},
     "max_disp must be a positive multiple of 64"),
    ({"model": "fast_acvnet", "max_disp": 192, "stages": [{"freeze_attention": True}]}, "no frozen-attention stage"),
    ({"model": "acvnet", "max_disp": 192, "stages": [{"loss_weights": [1.0, 1.0]}]}, "2 weights but 'acvnet' returns 4"),
    ({"train_data": {"name": "kitti2015", "root": "/nonexistent/kitti"}}, "dataset root not found"),
    ({"train_data": {"name": "kitty2015", "root": "/tmp"}}, "did you mean 'kitti2015'"),
    ({"amp": "fp32"}, "amp must be one of none, auto, bf16, fp16"),
    ({"train_data": [{"name": "synthetic", "weight": 1.0}, {"name": "synthetic"}]}, "weight to every dataset or to none"),
    ({"train_data": [{"name": "synthetic", "weight": 0.0}]}, "weights must be > 0"),
    ({"train_data": {"name": "synthetic", "scale": [1.2, 0.8]}}, "scale must be \\[low, high\\]"),
    ({"train_data": {"name": "synthetic", "vflip_p": 2}}, "vflip_p must be a probability"),
    ({"val_data": [{"name": "synthetic", "label": "a"}, {"name": "synthetic", "label": "a"}, {"label": "a"}]},
     "labels must differ"),
    ({"init_checkpoint": "bundled"}, "no weights are bundled for 'tiny_test'"),
    ({"stages": []}, "at least one training stage"),
    ({"frozen_modules": ["featurs"]}, "frozen_modules: 'featurs' is not a submodule of the model, did you mean 'features'"),
    ({"frozen_modules": ["features.2"]}, "frozen_modules: 'features.2' has no parameters to freeze"),
    ({"ema_decay": 1.0}, "ema_decay must be between 0 and 1"),
    ({"stages": [{"lr_milestones": [10, 5], "loss_weights": [1.0, 0.3]}]}, "increasing positive epochs"),
    ({"stages": [{"warmup_steps": -1, "loss_weights": [1.0, 0.3]}]}, "warmup_steps must be >= 0"),
    ({"select": {"metric": "thres2"}}, "select needs val_data"),
    ({"val_data": {"label": "a"}, "select": {"metric": "bad2"}},
     "select.metric must be one of epe, d1, thres1, thres2, thres3, thres4, thres5, got 'bad2'"),
    ({"val_data": [{"label": "kitti"}, {"label": "eth3d"}], "select": {"labels": ["kiti"]}},
     "select.labels: no val_data entry has label 'kiti', did you mean 'kitti'"),
    ({"val_data": {"label": "a"}, "select": {"labels": ["a", "a"]}}, "select.labels must name different"),
])
def test_bad_configs_fail_before_training(helper, changes, message):
    raw = {**json.loads(json.dumps(TINY_CONFIG)), **changes}
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        validate_config(config_from_dict(raw))


@pytest.mark.parametrize("native_bf16", [True, False])
def test_bf16_amp_on_a_cpu_without_native_bf16_warns(helper, monkeypatch, native_bf16):
    monkeypatch.setattr("acvstereo.precision.cpu_supports_bf16", lambda: native_bf16)
    raw = {**json.loads(json.dumps(TINY_CONFIG)), "amp": "bf16", "device": "cpu"}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        validate_config(config_from_dict(raw))
    assert any("no native bf16" in str(w.message) for w in caught) is not native_bf16


def test_cli_bad_config_is_one_line_and_trains_nothing(tmp_path, capsys):
    config = tmp_path / "bad.yaml"
    config.write_text(yaml.safe_dump({"model": "fast_acvnet", "stages": [{"epochs": 1}], "lrr": 1}))
    out = tmp_path / "run"
    assert cli_main(["train", "--config", str(config), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("acvstereo train: error: unknown key 'lrr'")
    assert len(err.splitlines()) == 1 and not out.exists()
    assert cli_main(["train", "--config", "no_such_config"]) == 2
    assert "config not found" in capsys.readouterr().err
