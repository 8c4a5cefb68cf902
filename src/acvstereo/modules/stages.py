"""The stages of a stereo network's forward pass, timed while a :class:`StageClock` runs.

Models mark their parts with ``with stage("volumes"): ...`` or ``@in_stage("features")``; outside a
clock a mark costs one global read. Time is charged to the innermost open stage (a cost volume built
inside the attention branch counts as ``volumes``); time outside every stage is ``other``.
"""
from __future__ import annotations

import functools
import time
from typing import Callable, TypeVar

import torch

__all__ = ["STAGES", "OTHER", "RANGE_PREFIX", "stage", "in_stage", "StageClock"]

STAGES = ("features", "volumes", "attention", "aggregation", "regression", "upsampling")
OTHER = "other"
RANGE_PREFIX = "acvstereo.stage::"

_clock: StageClock | None = None
F = TypeVar("F", bound=Callable)


class stage:  # noqa: N801  (used like a function: ``with stage("volumes"):``)
    """Marks the code inside as stage ``name`` (one of :data:`STAGES`)."""

    __slots__ = ("name", "clock")

    def __init__(self, name: str) -> None:
        self.name = name
        self.clock = _clock

    def __enter__(self) -> None:
        if self.clock is not None:
            self.clock.open(self.name)

    def __exit__(self, *_) -> None:
        if self.clock is not None:
            self.clock.close()


def in_stage(name: str) -> Callable[[F], F]:
    """Decorator: the whole method is stage ``name``."""
    def decorate(function: F) -> F:
        @functools.wraps(function)
        def marked(*args, **kwargs):
            with stage(name):
                return function(*args, **kwargs)
        return marked  # type: ignore[return-value]
    return decorate


class StageClock:
    """Milliseconds per stage of the forward passes run inside ``with StageClock(device) as clock:``
    (``clock.ms``: every stage of :data:`STAGES` and ``other``). CUDA is synchronised at each stage
    change, so a stage's kernels count in that stage."""

    def __init__(self, device: torch.device | str = "cpu", *, profiler_ranges: bool = False) -> None:
        """``profiler_ranges``: also mark each open stage as a ``torch.profiler`` range named
        ``RANGE_PREFIX + stage``, so that a profile can tell which stage ran each operation."""
        self.device = torch.device(device)
        self.ms = dict.fromkeys((*STAGES, OTHER), 0.0)
        self.profiler_ranges = profiler_ranges
        self._open: list[str] = []
        self._ranges: list[torch.profiler.record_function] = []
        self._since = 0.0

    def __enter__(self) -> StageClock:
        global _clock
        if _clock is not None:
            raise RuntimeError("a StageClock is already running")
        self._since = self._now()
        _clock = self
        return self

    def __exit__(self, *_) -> None:
        global _clock
        self._charge()
        _clock = None

    def open(self, name: str) -> None:
        if name not in STAGES:
            raise ValueError(f"unknown stage {name!r}; stages: {', '.join(STAGES)}")
        self._charge()
        self._open.append(name)
        if self.profiler_ranges:
            self._ranges.append(torch.profiler.record_function(RANGE_PREFIX + name).__enter__())

    def close(self) -> None:
        self._charge()
        self._open.pop()
        if self.profiler_ranges:
            self._ranges.pop().__exit__(None, None, None)

    def _now(self) -> float:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        return time.perf_counter()

    def _charge(self) -> None:
        now = self._now()
        self.ms[self._open[-1] if self._open else OTHER] += (now - self._since) * 1e3
        self._since = now
