"""A moving average of the weights while training (``ema_decay``): timm's ``ModelEmaV3``.

Small-batch runs (the bundled recipe trains batch 4 on a CPU) swing from one validation to the next;
the average of the recent weights, and of the BatchNorm statistics, is what validation measures,
what ``best.ckpt`` keeps and what the next stage starts from. The decay warms up with the stage's
step ``t`` as ``1 - (1 + t) ** -0.75`` (timm's warm-up; 0.98 after 250 steps, 0.994 after 1,000),
capped at ``ema_decay``, so the average never leans on the stage's starting weights for long.
"""
from __future__ import annotations

from typing import Any, Mapping

from timm.utils import ModelEmaV3
from torch import nn

__all__ = ["TRAIN_WEIGHTS", "WeightAverage", "build_weight_average"]

WeightAverage = ModelEmaV3
# The checkpoint entry of the raw (trained) weights when ``model`` holds their average.
TRAIN_WEIGHTS = "train_weights"


def build_weight_average(model: nn.Module, decay: float | None,
                         resume_state: Mapping[str, Any] | None = None) -> WeightAverage | None:
    """The average of ``model``'s weights (None without ``decay``), starting from ``model``, or from
    the averaged weights of ``resume_state``, a checkpoint of the same stage saved with one."""
    if decay is None:
        return None
    average = ModelEmaV3(model, decay=decay, use_warmup=True, warmup_power=0.75)
    if resume_state is not None and TRAIN_WEIGHTS in resume_state:
        average.module.load_state_dict(resume_state["model"])
    return average
