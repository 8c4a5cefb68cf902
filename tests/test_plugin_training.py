"""Every registered model trains with the trainer unchanged: one real step through ``acvstereo.train``
on the synthetic dataset, with no loss weights in the config (the model's defaults are used)."""
from __future__ import annotations

import json
import math

import pytest
import torch
from torch import nn

from acvstereo.registry import create_model, list_models
from acvstereo.train import run_training
from acvstereo.train.config import config_from_dict
from acvstereo.train.losses import default_loss_weights, reference_loss_weights

from predict_fixtures import one_thread  # noqa: F401  (autouse fixture: one torch thread)

MAX_DISP_CANDIDATES = (64, 96, 128, 192)
CROP = (64, 128)
REFERENCE_MODELS = ("acvnet", "acvnet_small", "fast_acvnet", "fast_acvnet_plus")


def _smallest_max_disp(name: str) -> int:
    """The smallest candidate ``max_disp`` the model's own checks accept (built on the meta device)."""
    for max_disp in MAX_DISP_CANDIDATES:
        try:
            with torch.device("meta"):
                create_model(name, max_disp=max_disp)
        except ValueError:
            continue
        return max_disp
    pytest.fail(f"{name} builds with none of max_disp {MAX_DISP_CANDIDATES}")


def _train_records(run_dir) -> list[dict]:
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    return [record for record in map(json.loads, lines) if record.get("kind") == "train"]


@pytest.mark.parametrize("name", list_models())
def test_one_trainer_step_with_the_models_default_loss_weights(name, tmp_path):
    max_disp = _smallest_max_disp(name)
    config = config_from_dict({
        "model": name, "max_disp": max_disp, "batch_size": 2, "steps_per_epoch": 1, "device": "cpu",
        "stages": [{"epochs": 1}], "val_data": None, "log_every_steps": 1, "log_images": 0,
        "train_data": [{"name": "synthetic", "crop": list(CROP),
                        "options": {"n": 2, "size": list(CROP), "max_disp": max_disp * 0.75}}],
    })
    result = run_training(config, tmp_path / "run")
    assert result["progress"]["global_step"] == 1 and (tmp_path / "run" / "last.ckpt").is_file()

    weights = default_loss_weights(name, create_model(name, max_disp=max_disp))
    (record,) = _train_records(tmp_path / "run")
    terms = [record[f"loss_out{i}"] for i in range(len(weights))]
    assert f"loss_out{len(weights)}" not in record, "the model returned more outputs than weights"
    assert all(math.isfinite(term) and term > 0 for term in terms), terms
    assert record["loss"] == pytest.approx(sum(w * t for w, t in zip(weights, terms)), rel=1e-5)


@pytest.mark.parametrize("name", REFERENCE_MODELS)
@pytest.mark.parametrize("mode", [{}, {"attention_only": True}, {"freeze_attention": True}],
                         ids=["full", "attention_only", "freeze_attention"])
def test_reference_models_keep_the_released_weights(name, mode):
    try:
        with torch.device("meta"):
            model = create_model(name, **mode)
    except ValueError:
        assert name.startswith("fast") and mode.get("freeze_attention"), (name, mode)
        return
    released = reference_loss_weights(name, **mode)
    assert released is not None and default_loss_weights(name, model, **mode) == released
    if hasattr(model, "loss_weights"):  # the Fast models own theirs too: they must agree
        assert tuple(model.loss_weights) == released


def test_other_models_use_their_own_weights():
    with torch.device("meta"):
        cascade = create_model("fast_cascade_hg2")
        frozen = create_model("gwcnet_acv", freeze_attention=True)
    assert default_loss_weights("fast_cascade_hg2", cascade) == (1.0, 0.3, 0.5, 0.3, 0.7, 0.21)
    assert default_loss_weights("gwcnet_acv", frozen, freeze_attention=True) == frozen.loss_weights
    assert default_loss_weights("tiny", nn.Linear(2, 2)) is None


def test_configured_weights_must_match_the_models_outputs():
    from acvstereo.train.checks import validate_config
    from acvstereo.train.config import ConfigError

    config = config_from_dict({"model": "fast_cascade_hg1", "max_disp": 96,
                               "stages": [{"loss_weights": [1.0, 0.3]}]})
    with pytest.raises(ConfigError, match=r"2 weights but 'fast_cascade_hg1' returns 4 outputs .*"
                                          r"default weights: \[1.0, 0.3, 0.5, 0.3\]"):
        validate_config(config, check_paths=False)
