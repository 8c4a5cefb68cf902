"""The run's position and selection score, and what a stage keeps frozen."""
from __future__ import annotations

import math

from torch import nn

from acvstereo.train.config import config_from_dict
from acvstereo.train.freezing import freeze_batchnorm, freeze_parameters, set_training_modes
from acvstereo.train.progress import selection_score

STAGES = {"stages": [{"name": "full"}]}


def test_selection_score_is_the_mean_of_the_metric_over_the_labels_and_nan_if_one_is_missing():
    validation = {"middlebury": {"thres2": 12.0}, "eth3d": {"thres2": 6.0}, "kitti": {"thres2": 9.0}}
    assert selection_score(validation, ["middlebury", "eth3d", "kitti"], "thres2") == 9.0
    assert selection_score(validation, ["eth3d"], "thres2") == 6.0
    assert math.isnan(selection_score(validation, ["middlebury", "motorcycle"], "thres2"))
    assert math.isnan(selection_score({"kitti": {"thres2": math.nan}}, ["kitti"], "thres2"))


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
