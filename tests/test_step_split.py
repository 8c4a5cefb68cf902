"""Where a training step's time goes (train.step_split, train.observe.DataWait, StageClock ranges)."""
from __future__ import annotations

import time

import pytest
import torch
from torch import nn
from torch.profiler import ProfilerActivity, profile

from acvstereo.modules import stages
from acvstereo.train.observe import DataWait, format_epoch_summary
from acvstereo.train.step_split import split_step


class _TwoStages(nn.Module):
    """A light ``features`` stage, a heavy ``aggregation`` stage, and a part outside every stage."""

    def __init__(self) -> None:
        super().__init__()
        self.features = nn.Conv2d(3, 4, 1)
        self.aggregation = nn.Sequential(*(nn.Conv2d(64, 64, 3, padding=1) for _ in range(4)))
        self.widen = nn.Conv2d(4, 64, 1)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        with stages.stage("features"):
            features = self.features(image)
        widened = self.widen(features)  # unmarked
        with stages.stage("aggregation"):
            return self.aggregation(widened)


def _training_step(model: nn.Module, image: torch.Tensor):
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        model(image).square().mean().backward()
        optimizer.step()
    return step


def test_split_charges_each_backward_to_the_stage_that_made_it():
    torch.manual_seed(0)
    step = _training_step(_TwoStages(), torch.randn(2, 3, 48, 48))
    step()
    split = split_step(step, step_s=2.0)
    assert set(split["forward_ms"]) == set(stages.STAGES)
    assert set(split["backward_ms"]) == {*stages.STAGES, stages.OTHER}
    backward = split["backward_ms"]
    assert backward["aggregation"] > 5 * backward["features"] > 0
    assert backward["other"] > 0  # the unmarked widening conv and the gradient accumulation
    assert split["forward_ms"]["aggregation"] > split["forward_ms"]["features"] > 0
    assert split["optimizer_ms"] > 0 and split["rest_ms"] >= 0
    parts = (sum(split["forward_ms"].values()) + sum(backward.values()) + split["optimizer_ms"]
             + split["rest_ms"])
    assert parts == pytest.approx(2000.0, rel=0.05)  # scaled to the step time given
    assert split["profiled_step_s"] > 0


def test_stage_clock_profiler_ranges_name_the_open_stage():
    with profile(activities=[ProfilerActivity.CPU]) as profiler:
        with stages.StageClock(profiler_ranges=True):
            with stages.stage("volumes"):
                torch.ones(8).sum()
    names = [event.name for event in profiler.events()]
    assert stages.RANGE_PREFIX + "volumes" in names
    with profile(activities=[ProfilerActivity.CPU]) as profiler:
        with stages.StageClock(), stages.stage("volumes"):
            torch.ones(8).sum()
    assert not any(event.name.startswith(stages.RANGE_PREFIX) for event in profiler.events())


def _slow(items: int, seconds: float):
    for item in range(items):
        time.sleep(seconds)
        yield item


def test_data_wait_is_the_share_of_time_spent_in_next():
    wait = DataWait()
    assert wait.fraction() == 0.0
    seen = []
    for item in wait.timed(_slow(4, 0.03)):
        time.sleep(0.03)  # the step
        seen.append(item)
    assert seen == [0, 1, 2, 3]
    assert 0.3 < wait.fraction() < 0.7
    assert wait.waited_s == pytest.approx(0.12, abs=0.05)


def test_the_epoch_summary_shows_the_data_wait():
    line = format_epoch_summary("full", 1, 2, 10, {"loss": 1.0, "epe": 2.0, "data_wait": 0.034}, None, 1e-3, 5.0)
    assert line == "[full] epoch 1/2 step 10 loss 1.0000 EPE 2.000 lr 1.00e-03 data wait 3.4% | 5.0 s"
