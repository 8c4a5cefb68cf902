"""Training runs: precision and layout, validation sets and checkpoint selection, DDP equivalence,
kill + resume, the weight average (the tiny stand-in model of tests/train_fixtures.py, seconds per run)."""
from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

from acvstereo.checkpoint import read_checkpoint, read_state_dict, save_checkpoint
from acvstereo.precision import describe_hardware, training_precision
from acvstereo.registry import create_model
from acvstereo.train.config import config_from_dict, load_config
from acvstereo.distributed import DistributedContext, all_reduce_sum, gather_objects, init_distributed
from acvstereo.train.distributed import unwrap_model, wrap_model
from acvstereo.train.observe import RunLog, disparity_panels, format_epoch_summary
from acvstereo.train.lineage import describe_training_data, read_run_records, run_segments
from acvstereo.train.averaging import build_weight_average
from acvstereo.train.progress import Progress, find_resume_checkpoint
from acvstereo.train.trainer import Trainer, run_training
from acvstereo.train.validation import padded_prediction, validation_metrics

from train_fixtures import (  # noqa: F401  (fixtures)
    TINY_CONFIG,
    Interrupted,
    InterruptAfter,
    helper,
    run_helper,
    subprocess_env,
    train_records,
    write_config,
)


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


def test_bf16_autocast_and_clipping_run_on_cpu(helper, tmp_path):
    config = config_from_dict({**TINY_CONFIG, "amp": "bf16", "grad_clip": 0.5, "steps_per_epoch": 2,
                               "save_every_steps": 0, "stages": [{"epochs": 1, "loss_weights": [1.0, 0.3]}]})
    trainer = Trainer(config, tmp_path / "run", DistributedContext(), train_set=helper.ShiftedPairs(8))
    assert trainer.epoch_batches() == 2
    result = trainer.fit()
    assert result["progress"]["global_step"] == 2
    assert all(math.isfinite(r["loss"]) for r in train_records(tmp_path / "run").values())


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
