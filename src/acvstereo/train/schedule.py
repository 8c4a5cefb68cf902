"""Learning-rate schedules: the released epoch milestones, with an optional linear warm-up."""
from __future__ import annotations

from .config import StageConfig

__all__ = ["lr_at_epoch", "lr_at_step"]


def lr_at_epoch(stage: StageConfig, epoch: int) -> float:
    """The learning rate of 0-based ``epoch``: ``lr * lr_gamma ** (milestones <= epoch)``.

    The released ``adjust_learning_rate`` rule; being a function of the epoch, it needs no state.
    """
    return stage.lr * stage.lr_gamma ** sum(epoch >= milestone for milestone in stage.lr_milestones)


def lr_at_step(stage: StageConfig, epoch: int, stage_step: int) -> float:
    """:func:`lr_at_epoch`, ramped linearly over the stage's first ``warmup_steps`` optimiser steps
    (``stage_step`` is 0-based within the stage): a fresh Adam started from trained weights (a warm
    start) otherwise takes full-size first steps (measured: the bundled recipe's real-scene
    validation EPE went 1.23 → 1.54 px over the first 250 steps of a warm start at lr 5e-4)."""
    ramp = min(1.0, (stage_step + 1) / stage.warmup_steps) if stage.warmup_steps else 1.0
    return lr_at_epoch(stage, epoch) * ramp
