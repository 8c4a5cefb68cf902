"""The run's position and selection score, and what a stage keeps frozen."""
from __future__ import annotations

import contextlib
import math

import pytest
import torch
from torch import nn

from acvstereo.distributed import DistributedContext
from acvstereo.train.config import config_from_dict
from acvstereo.train.freezing import freeze_batchnorm, freeze_parameters, set_training_modes
from acvstereo.train.observe import RunLog
from acvstereo.train.progress import selection_score
from acvstereo.train.validation import RunValidation

STAGES = {"stages": [{"name": "full"}]}


def test_selection_score_is_the_mean_of_the_metric_over_the_labels_and_nan_if_one_is_missing():
    validation = {"middlebury": {"thres2": 12.0}, "eth3d": {"thres2": 6.0}, "kitti": {"thres2": 9.0}}
    assert selection_score(validation, ["middlebury", "eth3d", "kitti"], "thres2") == 9.0
    assert selection_score(validation, ["eth3d"], "thres2") == 6.0
    assert math.isnan(selection_score(validation, ["middlebury", "motorcycle"], "thres2"))
    assert math.isnan(selection_score({"kitti": {"thres2": math.nan}}, ["kitti"], "thres2"))


def _run_validation(tmp_path, val_set, **config) -> tuple[RunValidation, RunLog]:
    validation = RunValidation(config_from_dict({"model": "fast_acvnet", **STAGES, **config}), DistributedContext(device=torch.device("cpu")),
                               contextlib.nullcontext, val_set)
    return validation, RunLog(tmp_path, enabled=False)


def test_run_validation_is_due_every_n_epochs_and_after_the_last(tmp_path):
    validation, _ = _run_validation(tmp_path, [("left", "right", "disparity")], val_every_epochs=3)
    assert [label for label, _ in validation.sets] == ["val"]
    assert [epoch for epoch in range(7) if validation.due(epoch, 7)] == [2, 5, 6]
    without_sets, _ = _run_validation(tmp_path, None)
    assert not any(without_sets.due(epoch, 7) for epoch in range(7))


def test_run_validation_scores_the_selected_sets(tmp_path):
    validation, log = _run_validation(tmp_path, [()], select={"metric": "thres2"})
    assert validation.score({"val": {"thres2": 4.5, "epe": 1.0}}, log, step=10) == 4.5
    assert math.isnan(validation.score({}, log, step=10))
    # A dataset given in place of val_data leaves the sets that select names out.
    val_data = [{"name": "folder", "label": label, "root": str(tmp_path)} for label in ("middlebury", "kitti")]
    with pytest.raises(ValueError, match=r"select: the validation sets \['val_kitti'\] are not among this run's \(val\)"):
        _run_validation(tmp_path, [()], val_data=val_data, select={"labels": ["middlebury", "kitti"]})


def _net() -> nn.Module:
    return nn.Sequential(nn.Conv2d(1, 2, 3), nn.BatchNorm2d(2), nn.Sequential(nn.Conv2d(2, 2, 1), nn.BatchNorm2d(2)))


def test_freezing_batchnorm_and_parameters():
    net = _net().train()
    freeze_batchnorm(net)
    assert not net[1].training and not net[2][1].training and net[0].training
    freeze_parameters(net, ["2"])
    assert [p.requires_grad for p in net.parameters()] == [True, True, True, True, False, False, False, False]


def test_training_modes_follow_the_config():
    config = config_from_dict({"model": "fast_acvnet", "freeze_bn": False, "frozen_modules": ["2"], **STAGES})
    net = _net().eval()
    set_training_modes(net, config)
    assert net[0].training and net[1].training and not net[2].training and not net[2][0].training
    set_training_modes(net, config_from_dict({"model": "fast_acvnet", "freeze_bn": True, **STAGES}))
    assert net[0].training and not net[1].training and not net[2][1].training and net[2][0].training
