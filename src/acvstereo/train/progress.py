"""Where a run is, which checkpoint continues it, and the score that picks its best one."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..checkpoint import CheckpointError

__all__ = ["LAST", "BEST", "Progress", "selection_score", "find_resume_checkpoint"]

LAST = "last.ckpt"
BEST = "best.ckpt"


@dataclass
class Progress:
    """Where a run is: ``batch`` batches of epoch ``epoch`` of stage ``stage`` are done;
    ``best_score``: the stage's best selection score so far (what ``best.ckpt`` holds)."""

    stage: int = 0
    epoch: int = 0
    batch: int = 0
    global_step: int = 0
    best_score: float = math.inf
    weights_stage: int = -1  # the stage whose training produced the weights (-1: none yet)

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> Progress:
        """The progress a checkpoint saved; older checkpoints name the best score ``best_epe``."""
        state = dict(state)
        if "best_epe" in state:
            state["best_score"] = state.pop("best_epe")
        return cls(**state)


def selection_score(validation: Mapping[str, Mapping[str, float]], labels: Sequence[str], metric: str) -> float:
    """The mean of ``metric`` over the validation sets ``labels`` (lower is better); NaN if any is
    NaN or missing, so that such a validation never selects."""
    values = [validation.get(label, {}).get(metric, math.nan) for label in labels]
    return sum(values) / len(values)


def find_resume_checkpoint(resume: str | None, out_dir: Path) -> Path | None:
    """The checkpoint ``--resume`` names: a path, ``auto`` (``OUT/last.ckpt`` if present) or None."""
    if resume is None:
        return None
    if resume == "auto":
        last = out_dir / LAST
        return last if last.is_file() else None
    path = Path(resume)
    if not path.is_file():
        raise CheckpointError(f"--resume: checkpoint not found: {path}")
    return path
