"""Where one training step's time goes: the forward and the backward of each model stage (the
stages the models mark, :mod:`acvstereo.modules.stages`), the optimiser, and the rest (the loss,
clipping, unmarked parts), from one step run under ``torch.profiler``.

A backward operation belongs to the stage whose forward operation made its autograd node (matched
by the autograd sequence number the profiler records for both). The profiler slows the step a
little; :func:`split_step` scales every part to the unprofiled step time it is given.
"""
from __future__ import annotations

import time
from typing import Any, Callable

import torch
from torch.profiler import ProfilerActivity, profile

from ..modules.stages import OTHER, RANGE_PREFIX, STAGES, StageClock

__all__ = ["BACKWARD_EVENT", "split_step"]

BACKWARD_EVENT = "autograd::engine::evaluate_function: "
_OPTIMIZER_EVENT = "Optimizer.step#"


def _stage_of(event: Any) -> str | None:
    """The innermost stage range around a forward ``event``; None inside a backward."""
    parent = event.cpu_parent
    while parent is not None:
        if parent.name.startswith(RANGE_PREFIX):
            return parent.name[len(RANGE_PREFIX):]
        if parent.name.startswith(BACKWARD_EVENT):
            return None
        parent = parent.cpu_parent
    return None


def _forward_stages(events: list[Any]) -> dict[int, str]:
    """Autograd sequence number -> the stage of the forward operation that made the node."""
    stages: dict[int, str] = {}
    for event in events:
        if event.sequence_nr >= 0 and event.sequence_nr not in stages:
            found = _stage_of(event)
            if found is not None:
                stages[event.sequence_nr] = found
    return stages


def split_step(step: Callable[[], Any], step_s: float, device: torch.device | str = "cpu") -> dict[str, Any]:
    """Run ``step`` (one full training step) once under the profiler and split its time.

    Returns milliseconds scaled to ``step_s`` (the unprofiled step time): ``forward_ms`` and
    ``backward_ms`` per stage (:data:`~acvstereo.modules.stages.STAGES`; backward also ``other``:
    nodes made outside every stage, gradient accumulation), ``optimizer_ms``, ``rest_ms``
    (everything else: unmarked forward parts, the loss, clipping) and ``profiled_step_s``.
    """
    with profile(activities=[ProfilerActivity.CPU]) as profiler:
        with StageClock(device, profiler_ranges=True) as clock:
            started = time.perf_counter()
            step()
            profiled_s = time.perf_counter() - started
    events = list(profiler.events())
    stage_of = _forward_stages(events)
    backward = dict.fromkeys((*STAGES, OTHER), 0.0)
    optimizer = 0.0
    for event in events:
        if event.name.startswith(BACKWARD_EVENT):
            backward[stage_of.get(event.sequence_nr, OTHER)] += event.cpu_time_total / 1e3
        elif event.name.startswith(_OPTIMIZER_EVENT):
            optimizer += event.cpu_time_total / 1e3
    forward = {name: clock.ms[name] for name in STAGES}
    scale = step_s / profiled_s
    rest = profiled_s * 1e3 - sum(forward.values()) - sum(backward.values()) - optimizer
    return {
        "forward_ms": {name: ms * scale for name, ms in forward.items()},
        "backward_ms": {name: ms * scale for name, ms in backward.items()},
        "optimizer_ms": optimizer * scale,
        "rest_ms": max(rest, 0.0) * scale,
        "profiled_step_s": profiled_s,
    }
