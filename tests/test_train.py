"""Training: config checks, losses, schedules, resumable data order, DDP equivalence, kill + resume.

Runs use a tiny stand-in stereo model (registered as ``tiny_test`` by a helper module written into
a temporary folder, also used as the torchrun / subprocess entry point) so each run takes seconds.
"""
from __future__ import annotations

import contextlib
import importlib.util
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from acvstereo.checkpoint import read_checkpoint, read_state_dict, save_checkpoint
from acvstereo.precision import describe_hardware, training_precision
from acvstereo.cli import main as cli_main
from acvstereo.registry import create_model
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
from acvstereo.train.data import (
    MixedDataset,
    SeededSamples,
    as_sample,
    build_dataset,
    build_training_set,
    build_transform,
    isolated_rng,
)
from acvstereo.distributed import DistributedContext, all_reduce_sum, gather_objects, init_distributed
from acvstereo.train.distributed import ResumableDistributedSampler, unwrap_model, wrap_model
from acvstereo.train.losses import (
    ground_truth_like,
    masked_smooth_l1,
    multi_output_loss,
    reference_loss_weights,
    training_mode,
    valid_disparity_mask,
)
from acvstereo.train.observe import RunLog, disparity_panels, format_epoch_summary
from acvstereo.train.lineage import describe_training_data, read_run_records, run_segments
from acvstereo.train.averaging import build_weight_average
from acvstereo.train.rng import capture_rng, restore_rng
from acvstereo.train.schedule import lr_at_epoch, lr_at_step
from acvstereo.train.progress import Progress, find_resume_checkpoint
from acvstereo.train.trainer import Trainer, run_training
from acvstereo.train.validation import padded_prediction, validation_metrics

HELPER_SOURCE = '''
"""Stand-in stereo model and dataset for tests/test_train.py; ``python helper.py CFG OUT [RESUME [DELAY]]``."""
import sys
import time

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import Dataset

from acvstereo.registry import register_model
from acvstereo.train import load_config, run_training


class TinyStereo(nn.Module):
    """Soft-argmin over 8 disparity candidates at 1/4; returns [full-res, 1/4] in training."""

    def __init__(self, max_disp):
        super().__init__()
        self.features = nn.Sequential(nn.Conv2d(3, 8, 3, padding=1), nn.BatchNorm2d(8), nn.ReLU())
        self.cost = nn.Conv2d(16, 8, 3, padding=1)
        self.register_buffer("values", torch.linspace(0, max_disp - 4, 8))

    def forward(self, left, right):
        left, right = F.avg_pool2d(left, 4), F.avg_pool2d(right, 4)
        logits = self.cost(torch.cat([self.features(left), self.features(right)], 1))
        low = (logits.softmax(1) * self.values[None, :, None, None]).sum(1)
        full = F.interpolate(low[:, None], scale_factor=4, mode="bilinear", align_corners=False)[:, 0]
        return [full, low] if self.training else [full]


@register_model("tiny_test", input_multiple=4)
def tiny_test(*, max_disp=192, attention_only=False, freeze_attention=False):
    return TinyStereo(max_disp)


class ShiftedPairs(Dataset):
    """Noise pairs with one disparity each (all pixels valid); a random crop from torch's global RNG."""

    def __init__(self, count, height=32, width=64, delay=0.0, same=False):
        self.count, self.height, self.width, self.delay, self.same = count, height, width, delay, same

    def __len__(self):
        return self.count

    def __getitem__(self, index):
        time.sleep(self.delay)
        g = torch.Generator().manual_seed(0 if self.same else index)
        shift = int(torch.randint(4, 24, (1,), generator=g))
        texture = torch.randn(3, self.height + 8, self.width + 40, generator=g)
        left, right = texture[:, :, shift:], texture[:, :, :-shift]
        y, x = (0, 0) if self.same else (int(torch.randint(0, 9, (1,))), int(torch.randint(0, 9, (1,))))
        crop = (slice(None), slice(y, y + self.height), slice(x, x + self.width))
        gt = torch.full((self.height, self.width), float(shift))
        return left[crop].contiguous(), right[crop].contiguous(), gt, gt > 0


if __name__ == "__main__":
    config_path, out_dir, *rest = sys.argv[1:]
    resume = rest[0] if rest and rest[0] != "-" else None
    delay = float(rest[1]) if len(rest) > 1 else 0.0
    run_training(load_config(config_path), out_dir, resume,
                 train_set=ShiftedPairs(24, delay=delay), val_set=ShiftedPairs(2))
'''

TINY_CONFIG = {
    "model": "tiny_test",
    "max_disp": 32,
    "batch_size": 4,
    "seed": 3,
    "freeze_bn": True,
    "log_every_steps": 1,
    "save_every_steps": 2,
    "steps_per_epoch": 6,
    "stages": [{"name": "one", "epochs": 2, "lr": 0.01, "lr_milestones": [1], "loss_weights": [1.0, 0.3]}],
}


@pytest.fixture(scope="module")
def helper(tmp_path_factory) -> object:
    """The helper module, imported once (registers ``tiny_test``); ``helper.path`` is its file."""
    path = tmp_path_factory.mktemp("helper") / "train_helper.py"
    path.write_text(HELPER_SOURCE)
    if "train_helper" not in sys.modules:
        spec = importlib.util.spec_from_file_location("train_helper", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules["train_helper"] = module
    module = sys.modules["train_helper"]
    module.path = path
    return module


def write_config(folder: Path, **changes) -> Path:
    raw = json.loads(json.dumps(TINY_CONFIG))
    raw.update(changes)
    path = folder / "config.yaml"
    folder.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(raw))
    return path


def train_records(out: Path, kind: str = "train") -> dict[int, dict]:
    """Step -> record of ``metrics.jsonl``; records after a resume replace earlier ones."""
    records = {}
    for line in (out / "metrics.jsonl").read_text().splitlines():
        entry = json.loads(line)
        if entry.get("kind") == kind:
            records[entry["step"]] = entry
    return records


def subprocess_env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def run_helper(helper, *args, timeout=240) -> subprocess.CompletedProcess:
    result = subprocess.run([sys.executable, str(helper.path), *map(str, args)], capture_output=True,
                            text=True, timeout=timeout, env=subprocess_env())
    assert result.returncode == 0, result.stderr[-3000:]
    return result


# ----------------------------------------------------------------------------- losses and schedule


def test_masked_smooth_l1_counts_only_valid_pixels():
    gt = torch.tensor([[[0.0, 5.0, 250.0, 10.0]]])
    prediction = torch.tensor([[[9.0, 5.5, 0.0, 13.0]]])
    # Valid: 5.0 (|e|=0.5 -> 0.125) and 10.0 (|e|=3 -> 2.5); 0 and >= max_disp are skipped.
    assert masked_smooth_l1(prediction, gt, 192) == pytest.approx((0.125 + 2.5) / 2)
    assert valid_disparity_mask(gt, 192).tolist() == [[[False, True, False, True]]]
    empty = masked_smooth_l1(prediction.requires_grad_(), torch.zeros_like(gt), 192)
    assert empty.item() == 0.0 and empty.requires_grad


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


# ----------------------------------------------------------------------------- data order and RNG


def test_seeded_samples_depend_only_on_seed_epoch_index(helper):
    samples = SeededSamples(helper.ShiftedPairs(4), seed=1)
    torch.manual_seed(123)
    first = samples[2]
    torch.manual_seed(999)  # the global RNG does not matter ...
    assert all(torch.equal(a, b) for a, b in zip(first, samples[2]))
    samples.set_epoch(0, 1)  # ... the epoch does
    assert not torch.equal(first[0], samples[2][0])
    with isolated_rng(5):
        inside = torch.rand(1)
    with isolated_rng(5):
        assert torch.equal(inside, torch.rand(1))


def test_sampler_resumes_mid_epoch_and_splits_like_one_process():
    data = list(range(10))
    whole = ResumableDistributedSampler(data, num_replicas=1, rank=0, shuffle=True, seed=4)
    whole.set_position(2, 0)
    order = list(whole)
    whole.set_position(2, 3)
    assert list(whole) == order[3:] and len(whole) == 7
    shares = []
    for rank in range(2):
        part = ResumableDistributedSampler(data, num_replicas=2, rank=rank, shuffle=True, seed=4)
        part.set_position(2, 0)
        shares.append(list(part))
    # The first global batch of 4 is the union of the two ranks' first batches of 2.
    assert sorted(order[:4]) == sorted(shares[0][:2] + shares[1][:2])


def _draw_all() -> tuple:
    return torch.rand(3).tolist(), float(np.random.rand()), random.random()


def test_rng_state_round_trip_is_checkpoint_safe(tmp_path):
    state = capture_rng()
    expected = _draw_all()
    restore_rng(state)
    assert _draw_all() == expected
    torch.save(state, tmp_path / "rng.pt")
    restore_rng(torch.load(tmp_path / "rng.pt", weights_only=True))
    assert _draw_all() == expected


def test_dataset_from_config_normalises_and_crops():
    data = DataConfig(crop=[32, 48], photometric=True, occlusion_p=1.0, options={"n": 2, "size": [40, 64]})
    left, right, disparity = as_sample(build_dataset(data)[0])
    assert left.shape == (3, 32, 48) and disparity.shape == (32, 48)
    assert left.min() < 0  # ImageNet normalisation applied
    transform = build_transform(DataConfig())
    image = torch.full((3, 4, 4), 0.485)
    assert transform(image, image, torch.ones(4, 4), torch.ones(4, 4, dtype=torch.bool))[0][0].abs().max() < 1e-6


def test_training_sets_concatenate():
    one = DataConfig(options={"n": 2, "size": [16, 32]})
    two = DataConfig(options={"n": 3, "size": [16, 32], "seed": 9})
    assert len(build_training_set([one])) == 2 and len(build_training_set([one, two])) == 5


def test_weighted_training_sets_mix_at_their_ratio():
    small = DataConfig(weight=3.0, options={"n": 2, "size": [16, 32]})
    large = DataConfig(weight=1.0, options={"n": 400, "size": [16, 32], "seed": 9})
    mix = build_training_set([small, large], seed=5)
    assert isinstance(mix, MixedDataset) and len(mix) == 402
    sources = [mix.source(i) for i in range(len(mix))]
    share = sum(which == 0 for which, _ in sources) / len(sources)
    assert 0.68 < share < 0.82  # 3 : 1
    assert {sample for which, sample in sources if which == 0} == {0, 1}
    assert len({sample for which, sample in sources if which == 1}) > 50
    assert sources == [build_training_set([small, large], seed=5).source(i) for i in range(len(mix))]
    assert torch.equal(mix[7][0], mix.datasets[sources[7][0]][sources[7][1]][0])
    with pytest.raises(IndexError):
        mix.source(402)
    with pytest.raises(ValueError, match="one weight per dataset"):
        MixedDataset(mix.datasets, [1.0])


@pytest.mark.parametrize("amp, native, device, expected", [
    ("auto", True, "cpu", ("bf16", True)),
    ("auto", False, "cpu", ("none", True)),
    ("none", True, "cpu", ("none", True)),
    ("none", True, "cuda", ("none", False)),
    ("bf16", False, "cpu", ("bf16", True)),
    ("auto", False, "cuda", ("bf16", True)),
])
def test_training_precision_is_bf16_where_native_and_channels_last_on_cpu(monkeypatch, amp, native, device, expected):
    monkeypatch.setattr("acvstereo.precision.cpu_supports_bf16", lambda: native)
    chosen, channels_last, note = training_precision(amp, torch.device(device))
    assert (chosen, channels_last) == expected
    assert ("channels-last" in note) is channels_last and device in note
    assert ("emulated" in note) is (chosen == "bf16" and not native and device == "cpu")


def test_a_cpu_trainer_keeps_freed_memory_for_reuse(helper, tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr("acvstereo.train.trainer.retain_freed_memory", lambda: calls.append(True))
    config = config_from_dict({**TINY_CONFIG, "device": "cpu"})
    Trainer(config, tmp_path / "run", DistributedContext(), train_set=helper.ShiftedPairs(8))
    assert calls == [True]


def test_amp_auto_trains_in_the_chosen_layout_and_says_so(helper, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("acvstereo.precision.cpu_supports_bf16", lambda: True)
    config = config_from_dict({**TINY_CONFIG, "amp": "auto", "device": "cpu", "steps_per_epoch": 1,
                               "save_every_steps": 0, "stages": [{"epochs": 1, "loss_weights": [1.0, 0.3]}]})
    trainer = Trainer(config, tmp_path / "run", DistributedContext(), train_set=helper.ShiftedPairs(8))
    model, _ = trainer._build_model(0)
    assert model.features[0].weight.is_contiguous(memory_format=torch.channels_last)
    trainer.fit()
    assert "training precision: bf16 autocast (native) + channels-last on cpu" in capsys.readouterr().out


def test_several_validation_sets_are_logged_under_their_labels(helper, tmp_path):
    raw = {**TINY_CONFIG, "steps_per_epoch": 1, "save_every_steps": 0,
           "stages": [{"epochs": 1, "loss_weights": [1.0, 0.3]}],
           "val_data": [{"name": "synthetic", "options": {"n": 1, "size": [32, 64], "max_disp": 24}},
                        {"name": "synthetic", "label": "other", "options": {"n": 2, "size": [32, 64],
                                                                             "max_disp": 24, "seed": 4}}]}
    result = run_training(config_from_dict(raw), tmp_path / "run", train_set=helper.ShiftedPairs(8))
    assert math.isfinite(result["val"]["epe"]) and set(result["val_all"]) == {"val", "val_other"}
    assert result["val_all"]["val"] == result["val"]
    assert "thres2" in train_records(tmp_path / "run", "val_other")[1]
    summary = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert any("val_other EPE" in r.get("text", "") for r in summary)


SELECT_CONFIG = {**TINY_CONFIG, "steps_per_epoch": 1, "save_every_steps": 0,
                 "stages": [{"epochs": 3, "loss_weights": [1.0, 0.3]}],
                 "val_data": [{"label": "a", "options": {"n": 1, "size": [32, 64]}},
                              {"label": "b", "options": {"n": 1, "size": [32, 64]}}]}


def scripted_validations(monkeypatch, results: list[dict[str, dict[str, float]]]) -> None:
    """``Trainer.validate_all`` returns ``results`` in turn (one per validation) instead of measuring."""
    queue = iter(results)
    monkeypatch.setattr(Trainer, "validate_all", lambda self, model: next(queue))


@pytest.mark.parametrize("select, scores, best_step", [
    (None, [1.0, 2.0, 3.0], 1),  # today's rule: the first set's EPE
    ({"metric": "thres2"}, [10.0, 20.0, 5.0], 3),  # the first set's bad-2
    ({"metric": "thres2", "labels": ["a", "b"]}, [50.0, 30.0, math.nan], 2),  # the mean over a and b
])
def test_best_checkpoint_has_the_lowest_selection_score(helper, tmp_path, monkeypatch, select, scores, best_step):
    scripted_validations(monkeypatch, [
        {"val": {"epe": 1.0, "thres2": 10.0}, "val_b": {"epe": 1.0, "thres2": 90.0}},
        {"val": {"epe": 2.0, "thres2": 20.0}, "val_b": {"epe": 2.0, "thres2": 40.0}},
        {"val": {"epe": 3.0, "thres2": 5.0}, "val_b": {"epe": 3.0, "thres2": math.nan}},
    ])
    config = load_config(write_config(tmp_path, **{**SELECT_CONFIG, "select": select}))
    run_training(config, tmp_path / "run", train_set=helper.ShiftedPairs(4))
    best = read_checkpoint(tmp_path / "run" / "best.ckpt")["progress"]
    assert best["global_step"] == best_step and best["best_score"] == scores[best_step - 1]
    logged = [record["select"] for _, record in sorted(train_records(tmp_path / "run", "select").items())]
    np.testing.assert_equal(logged, scores)


def test_selected_sets_must_be_among_the_runs_validation_sets(helper, tmp_path):
    config = config_from_dict({**SELECT_CONFIG, "select": {"labels": ["a", "b"]}})
    with pytest.raises(ValueError, match=r"the validation sets \['val_b'\] are not among this run's \(val\)"):
        Trainer(config, tmp_path, DistributedContext(), train_set=helper.ShiftedPairs(4),
                val_set=helper.ShiftedPairs(2))


def test_a_checkpoint_of_the_old_progress_layout_resumes_with_its_best_epe(helper, tmp_path, monkeypatch):
    scripted_validations(monkeypatch, [{"val": {"epe": 2.0}}, {"val": {"epe": 3.0}}])
    config = config_from_dict({**SELECT_CONFIG, "stages": [{"epochs": 2, "loss_weights": [1.0, 0.3]}]})
    out = tmp_path / "run"
    with pytest.raises(Interrupted):  # epoch 1 (one batch of 4) done and saved, epoch 2 not
        run_training(config, out, train_set=InterruptAfter(helper.ShiftedPairs(4), 4))
    state = read_checkpoint(out / "last.ckpt")
    state["progress"]["best_epe"] = state["progress"].pop("best_score")
    save_checkpoint(out / "last.ckpt", state.pop("model"), **state)
    run_training(config, out, "auto", train_set=helper.ShiftedPairs(4))
    assert read_checkpoint(out / "last.ckpt")["progress"]["best_score"] == 2.0
    assert read_checkpoint(out / "best.ckpt")["progress"]["global_step"] == 1  # 3.0 did not beat 2.0
    assert Progress.from_state({"global_step": 7, "best_epe": 1.5}) == Progress(global_step=7, best_score=1.5)


def test_init_checkpoint_bundled_is_the_package_weights():
    from acvstereo.predict import bundled_checkpoint
    from acvstereo.train.config import init_checkpoint_path

    config = load_config("bundled_fast_acvnet")
    assert init_checkpoint_path(config) == bundled_checkpoint("fast_acvnet")
    assert init_checkpoint_path(config_from_dict({**TINY_CONFIG, "init_checkpoint": "x.ckpt"})) == Path("x.ckpt")


def _small_folder(root: Path, width: int = 40) -> Path:
    from acvstereo.io import write_kitti_disparity, write_png_rgb

    for side in ("left", "right"):
        (root / side).mkdir(parents=True, exist_ok=True)
        write_png_rgb(root / side / "narrow.png", np.zeros((24, width, 3), np.uint8))
    (root / "disp").mkdir(exist_ok=True)
    write_kitti_disparity(root / "disp" / "narrow.png", np.full((24, width), 3.0, np.float32))
    return root


def test_crop_larger_than_a_folder_sample_fails_when_the_config_is_checked(helper, tmp_path):
    root = _small_folder(tmp_path / "data")
    raw = {**TINY_CONFIG, "train_data": {"name": "folder", "root": str(root), "crop": [16, 48]}}
    with pytest.raises(ConfigError, match=r"train_data.0: sample 'narrow' is 24x40, smaller than the crop 16x48 "
                                          r"\(HxW\); set train_data.0.pad_if_smaller: true"):
        validate_config(config_from_dict(raw))
    scaled = {**raw, "train_data": {**raw["train_data"], "crop": [16, 36], "scale": [0.8, 1.2]}}
    with pytest.raises(ConfigError, match=r"24x40 \(19x32 at scale 0.8\)"):
        validate_config(config_from_dict(scaled))
    padded = {**raw, "train_data": {**raw["train_data"], "pad_if_smaller": True}}
    validate_config(config_from_dict(padded))
    left, _, disparity = as_sample(build_dataset(config_from_dict(padded).train_data[0])[0])
    assert left.shape == (3, 16, 48) and (disparity[:, 40:] == 0).all()


def test_describe_sample_names_the_file_through_mixes_and_concatenations(tmp_path):
    from acvstereo.data import StereoFolder
    from acvstereo.train.data import describe_sample

    folder = StereoFolder(_small_folder(tmp_path / "data"))
    mix = MixedDataset([folder, build_dataset(DataConfig(options={"n": 2, "size": [16, 32]}))], [1.0, 1.0])
    index = next(i for i in range(len(mix)) if mix.source(i)[0] == 0)
    assert describe_sample(mix, index).startswith("narrow: ") and describe_sample(mix, index).endswith("narrow.png")
    concat = torch.utils.data.ConcatDataset([mix.datasets[1], folder])
    assert describe_sample(concat, 2).startswith("narrow: ") and describe_sample(concat, 1) == "item 1 of SyntheticStereo"


class _BrokenSamples(torch.utils.data.Dataset):
    def __len__(self):
        return 8

    def __getitem__(self, index):
        from acvstereo.errors import InputError

        raise InputError("cannot crop 256x512 (HxW) from a 370x435 sample")


def test_a_data_error_in_a_worker_is_reported_with_its_own_message(helper, tmp_path):
    from acvstereo.errors import InputError

    config = config_from_dict({**TINY_CONFIG, "num_workers": 1, "steps_per_epoch": 1, "save_every_steps": 0,
                               "stages": [{"epochs": 1, "loss_weights": [1.0, 0.3]}]})
    trainer = Trainer(config, tmp_path / "run", DistributedContext(), train_set=_BrokenSamples())
    with pytest.raises(InputError) as caught:
        trainer.fit()
    message = str(caught.value)
    assert "Caught" not in message and "Traceback" not in message and len(message.splitlines()) == 1
    assert message.startswith("training sample ") and "(item " in message
    assert message.endswith("cannot crop 256x512 (HxW) from a 370x435 sample")


def test_bf16_autocast_and_clipping_run_on_cpu(helper, tmp_path):
    config = config_from_dict({**TINY_CONFIG, "amp": "bf16", "grad_clip": 0.5, "steps_per_epoch": 2,
                               "save_every_steps": 0, "stages": [{"epochs": 1, "loss_weights": [1.0, 0.3]}]})
    trainer = Trainer(config, tmp_path / "run", DistributedContext(), train_set=helper.ShiftedPairs(8))
    assert trainer.epoch_batches() == 2
    result = trainer.fit()
    assert result["progress"]["global_step"] == 2
    assert all(math.isfinite(r["loss"]) for r in train_records(tmp_path / "run").values())


def test_as_sample_zeroes_invalid_pixels():
    item = (torch.zeros(3, 2, 2), torch.zeros(3, 2, 2), torch.full((2, 2), 5.0),
            torch.tensor([[True, False], [True, True]]))
    assert as_sample(item)[2].tolist() == [[5.0, 0.0], [5.0, 5.0]]


# ----------------------------------------------------------------------------- distributed helpers


def test_single_process_helpers_are_no_ops(monkeypatch):
    for name in ("WORLD_SIZE", "RANK", "LOCAL_RANK"):
        monkeypatch.delenv(name, raising=False)
    context = init_distributed("cpu")
    assert context == DistributedContext() and context.is_main and not context.distributed
    model = torch.nn.Linear(2, 2)
    assert wrap_model(model, context) is model and unwrap_model(model) is model
    assert gather_objects([1], context) == [[1]]
    assert torch.equal(all_reduce_sum(torch.ones(2), context), torch.ones(2))


# ----------------------------------------------------------------------------- observability


def test_summary_line_and_pictures(tmp_path):
    line = format_epoch_summary("full", 3, 64, 300, {"loss": 1.5, "epe": 2.0}, {"epe": 1.25, "d1": 4.5},
                                5e-4, 12.0)
    assert line == "[full] epoch 3/64 step 300 loss 1.5000 EPE 2.000 lr 5.00e-04 | val EPE 1.250 D1 4.50% | 12.0 s"
    panels = disparity_panels(torch.full((4, 6), 3.0), torch.full((4, 6), 4.0))
    assert set(panels) == {"disparity", "ground_truth", "error"}
    assert all(p.shape == (4, 6, 3) and p.dtype.name == "uint8" for p in panels.values())
    log = RunLog(tmp_path, enabled=True)
    log.scalars("train", {"loss": 1.0}, 1)
    log.images("val0", panels, 1)
    log.close()
    assert json.loads((tmp_path / "metrics.jsonl").read_text())["loss"] == 1.0
    assert any((tmp_path / "tensorboard").iterdir())


# ----------------------------------------------------------------------------- training runs


def test_overfits_one_batch(helper, tmp_path):
    # Four copies of one sample: every epoch is the same single batch.
    config = config_from_dict({**TINY_CONFIG, "save_every_steps": 0,
                               "stages": [{"epochs": 30, "lr": 0.05, "loss_weights": [1.0, 0.3]}]})
    run_training(config, tmp_path / "run", train_set=helper.ShiftedPairs(4, same=True))
    losses = [r["loss"] for _, r in sorted(train_records(tmp_path / "run").items())]
    assert len(losses) == 30
    assert losses[-1] < 0.2 * losses[0], losses


def test_stages_chain_weights_and_checkpoints_load_in_registry(helper, tmp_path):
    stages = [{"name": "a", "epochs": 1, "lr": 0.01, "loss_weights": [1.0, 0.3]},
              {"name": "b", "epochs": 1, "lr": 1e-30, "loss_weights": [1.0, 0.0]}]
    config = config_from_dict({**TINY_CONFIG, "stages": stages, "steps_per_epoch": 2, "save_every_steps": 0})
    result = run_training(config, tmp_path / "run", train_set=helper.ShiftedPairs(8), val_set=helper.ShiftedPairs(2))
    assert result["progress"]["stage"] == 2 and result["progress"]["global_step"] == 4
    after_a = read_state_dict(tmp_path / "run" / "stage1_a_epoch0001.ckpt")
    after_b = read_state_dict(tmp_path / "run" / "last.ckpt")
    assert all(torch.allclose(after_a[k], after_b[k], atol=1e-6) for k in after_a)  # b started from a
    model = create_model("tiny_test", max_disp=32, checkpoint=str(tmp_path / "run" / "best.ckpt"))
    assert model.model_name == "tiny_test"
    assert math.isfinite(result["val"]["epe"]) and "d1" in result["val"]
    with pytest.raises(FileExistsError, match="already holds a training run"):
        run_training(config, tmp_path / "run", train_set=helper.ShiftedPairs(8))
    assert find_resume_checkpoint("auto", tmp_path / "run") == tmp_path / "run" / "last.ckpt"
    assert find_resume_checkpoint("auto", tmp_path / "empty") is None


def test_frozen_modules_keep_their_weights_and_statistics_while_the_rest_trains(helper, tmp_path):
    start = tmp_path / "start.ckpt"
    torch.manual_seed(0)
    save_checkpoint(start, create_model("tiny_test", max_disp=32).state_dict())
    config = config_from_dict({**TINY_CONFIG, "freeze_bn": False, "init_checkpoint": str(start),
                               "frozen_modules": ["features"], "save_every_steps": 0})
    run_training(config, tmp_path / "run", train_set=helper.ShiftedPairs(8))
    before, after = read_state_dict(start), read_state_dict(tmp_path / "run" / "last.ckpt")
    frozen = [k for k in before if k.startswith("features.")]
    assert "features.1.running_mean" in frozen and "features.1.num_batches_tracked" in frozen
    assert all(torch.equal(before[k], after[k]) for k in frozen)
    assert not torch.allclose(before["cost.weight"], after["cost.weight"])


def test_the_timed_training_step_freezes_what_the_config_freezes(helper):
    config = config_from_dict({**TINY_CONFIG, "freeze_bn": False, "frozen_modules": ["features.0"]})
    trainer = Trainer(config, Path("."), DistributedContext(device=torch.device("cpu")),
                      train_set=helper.ShiftedPairs(4))
    model = unwrap_model(trainer.timing_step().args[0])
    assert not any(p.requires_grad for p in model.features[0].parameters())
    assert all(p.requires_grad for p in model.cost.parameters())
    assert not model.features[0].training and model.features[1].training and model.training


def test_cli_trains_synthetic_data_by_config(helper, tmp_path):
    config = write_config(tmp_path, steps_per_epoch=1, save_every_steps=0,
                          stages=[{"epochs": 1, "lr": 0.001, "loss_weights": [1.0, 0.3]}],
                          train_data={"name": "synthetic", "crop": [32, 64], "photometric": True,
                                      "options": {"n": 4, "size": [40, 72], "max_disp": 32}},
                          val_data={"name": "synthetic", "options": {"n": 1, "size": [36, 60], "max_disp": 32}})
    code = ("import sys, train_helper; from acvstereo.cli import main; sys.exit(main(sys.argv[1:]))")
    env = {**subprocess_env(), "PYTHONPATH": str(helper.path.parent)}
    out = tmp_path / "run"
    result = subprocess.run([sys.executable, "-c", code, "train", "--config", str(config), "--out", str(out)],
                            capture_output=True, text=True, timeout=240, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "epoch 1/1 step 1" in result.stdout + result.stderr
    assert read_checkpoint(out / "last.ckpt")["progress"]["global_step"] == 1
    assert "epe" in train_records(out, "val")[1]  # 36x60 validation padded to the model's multiple


def test_ddp_two_processes_match_one_process(helper, tmp_path):
    """Same global batch (4 = 2 x 2) gives the same parameters: the DistributedSampler's two shares of a
    batch are the one-process batch, each sample's crop is seeded by its index, every pixel is valid
    (so the mean of the two per-process losses is the global mean), and ``freeze_bn`` makes
    BatchNorm use running statistics — batch statistics would differ per process (SyncBatchNorm
    would fix that too but does not run on the CPU)."""
    config = write_config(tmp_path, steps_per_epoch=3, save_every_steps=0,
                          stages=[{"epochs": 1, "lr": 0.01, "loss_weights": [1.0, 0.3]}])
    run_helper(helper, config, tmp_path / "single")
    result = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", str(helper.path),
         str(config), str(tmp_path / "ddp")], capture_output=True, text=True, timeout=300, env=subprocess_env())
    assert result.returncode == 0, result.stderr[-3000:]
    single, ddp = (read_checkpoint(tmp_path / name / "last.ckpt") for name in ("single", "ddp"))
    assert ddp["world_size"] == 2 and ddp["progress"]["global_step"] == single["progress"]["global_step"] == 3
    initial = create_model("tiny_test", max_disp=32).state_dict()
    for key, value in single["model"].items():
        assert torch.allclose(value.float(), ddp["model"][key].float(), atol=1e-5), key
    assert any(not torch.equal(initial[k], single["model"][k]) for k in initial)  # it did train


def test_sigkill_mid_epoch_then_resume_continues_the_same_curve(helper, tmp_path):
    config = write_config(tmp_path)
    run_helper(helper, config, tmp_path / "reference")
    reference = train_records(tmp_path / "reference")
    out = tmp_path / "killed"
    process = subprocess.Popen([sys.executable, str(helper.path), str(config), str(out), "-", "0.1"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=subprocess_env())
    deadline = time.time() + 180
    while time.time() < deadline and process.poll() is None:
        if (out / "metrics.jsonl").exists() and max(train_records(out), default=0) >= 3:
            break
        time.sleep(0.05)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    saved = read_checkpoint(out / "last.ckpt")  # readable: written atomically
    killed_at = max(train_records(out))
    assert saved["progress"]["stage"] == 0 and saved["progress"]["epoch"] == 0
    assert 0 < saved["progress"]["batch"] < 6 and killed_at < 12  # really mid-epoch, mid-run
    run_helper(helper, config, out, "auto")
    resumed = read_checkpoint(out / "last.ckpt")
    assert resumed["progress"]["global_step"] == 12 and resumed["progress"]["stage"] == 1
    records = train_records(out)
    for step in range(saved["progress"]["global_step"] + 1, 13):
        assert records[step]["loss"] == pytest.approx(reference[step]["loss"], rel=1e-6, abs=1e-7), step
    final = read_state_dict(tmp_path / "reference" / "last.ckpt")
    assert all(torch.allclose(final[k], resumed["model"][k], atol=1e-6) for k in final)
    starts = [r for r in read_run_records(out) if r.get("event") == "start"]
    assert [r["step"] for r in starts] == [0, saved["progress"]["global_step"]]
    assert starts[0]["hardware"] == describe_hardware("cpu") and starts[0]["world_size"] == 1
    mix = describe_training_data([asdict(entry) for entry in config_from_dict(TINY_CONFIG).train_data])
    assert starts[0]["data"] == starts[1]["data"] == mix
    (segment,) = run_segments(read_run_records(out), 12, stage="tiny", data="synthetic")
    assert segment.steps == 12 and segment.hours > 0


class Interrupted(RuntimeError):
    pass


class InterruptAfter(torch.utils.data.Dataset):
    """``dataset``, raising :class:`Interrupted` from its ``fetches + 1``-th item on (a crash)."""

    def __init__(self, dataset, fetches):
        self.dataset, self.left = dataset, fetches

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, index):
        self.left -= 1
        if self.left < 0:
            raise Interrupted("interrupted")
        return self.dataset[index]


def mean_epe(state, pairs) -> float:
    model = create_model("tiny_test", max_disp=32)
    model.load_state_dict(state)
    model.eval()
    with torch.no_grad():
        return float(np.mean([torch.mean(torch.abs(model(l[None], r[None])[0][0] - gt)).item()
                              for l, r, gt, _ in (pairs[i] for i in range(len(pairs)))]))


def test_weight_average_is_what_validation_measures_and_a_resume_continues_it(helper, tmp_path):
    config = config_from_dict({**TINY_CONFIG, "ema_decay": 0.9})
    val_set = helper.ShiftedPairs(2, same=True)  # fixed crops: the same pairs at every read
    result = run_training(config, tmp_path / "reference", train_set=helper.ShiftedPairs(24), val_set=val_set)
    reference = read_checkpoint(tmp_path / "reference" / "last.ckpt")
    averaged, raw = reference["model"], reference["train_weights"]
    assert any(not torch.allclose(averaged[k], raw[k]) for k in raw)
    assert result["val"]["epe"] == pytest.approx(mean_epe(averaged, val_set), rel=1e-5)
    assert mean_epe(raw, val_set) != pytest.approx(result["val"]["epe"], rel=1e-3)
    out = tmp_path / "interrupted"
    with pytest.raises(Interrupted):  # 5 batches of 4 trained, last.ckpt saved after step 4
        run_training(config, out, train_set=InterruptAfter(helper.ShiftedPairs(24), 20), val_set=val_set)
    assert read_checkpoint(out / "last.ckpt")["progress"]["global_step"] == 4
    run_training(config, out, "auto", train_set=helper.ShiftedPairs(24), val_set=val_set)
    resumed = read_checkpoint(out / "last.ckpt")
    for key in ("model", "train_weights"):
        assert all(torch.allclose(reference[key][k], resumed[key][k], atol=1e-6) for k in raw), key


def test_weight_average_warms_up_then_moves_by_one_minus_decay():
    model = torch.nn.Linear(2, 1)
    assert build_weight_average(model, None) is None
    average = build_weight_average(model, 0.9)
    start = model.weight.detach().clone()
    with torch.no_grad():
        model.weight.add_(1.0)
    average.update(model, step=1)  # the first step copies
    assert torch.equal(average.module.weight, start + 1.0)
    with torch.no_grad():
        model.weight.add_(1.0)
    average.update(model, step=10**6)  # warmed up: capped at 0.9
    assert torch.allclose(average.module.weight, start + 1.1)
    resumed = build_weight_average(model, 0.9, {"model": average.module.state_dict(), "train_weights": {}})
    assert torch.equal(resumed.module.weight, average.module.weight)


class FirstChannel(torch.nn.Module):
    input_multiple = 8

    def forward(self, left, right):
        assert left.shape[-2] % 8 == 0 and left.shape[-1] % 8 == 0
        return [left[:, 0] + right[:, 0]]


def test_padded_prediction_crops_the_padding_back_and_validation_averages_per_image():
    left, right = torch.rand(1, 3, 21, 30), torch.rand(1, 3, 21, 30)
    prediction = padded_prediction(FirstChannel(), left, right, torch.device("cpu"), contextlib.nullcontext)
    assert torch.equal(prediction, left[:, 0] + right[:, 0])
    pairs = [(torch.zeros(3, 8, 16), torch.full((3, 8, 16), float(d)), torch.full((8, 16), 1.0)) for d in (2, 5)]
    context = DistributedContext()
    result, panels = validation_metrics(FirstChannel(), pairs, context, device=torch.device("cpu"),
                                        autocast=contextlib.nullcontext, max_disp=32, pictures=1)
    assert result["epe"] == pytest.approx((1 + 4) / 2) and len(panels) == 1
