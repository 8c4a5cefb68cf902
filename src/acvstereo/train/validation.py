"""Validation during training: eval predictions at any size, per-image metrics over the processes."""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import Dataset

from .. import metrics
from ..distributed import DistributedContext, gather_objects
from ..models._checks import padded_size
from .data import as_sample
from .observe import disparity_panels

__all__ = ["padded_prediction", "validation_metrics"]


def padded_prediction(model: nn.Module, left: torch.Tensor, right: torch.Tensor, device: torch.device,
                      autocast: Callable[[], object]) -> torch.Tensor:
    """Eval prediction ``[B, H, W]`` of ``[B, 3, H, W]`` inputs, zero-padded on the top and right to the
    model's multiple (as the KITTI scripts pad) and cropped back; ``autocast()`` is entered around it."""
    height, width = left.shape[-2:]
    padded_h, padded_w = padded_size(height, width, getattr(model, "input_multiple", 1))
    pad = (0, padded_w - width, padded_h - height, 0)
    left, right = (F.pad(t, pad).to(device) for t in (left, right))
    with autocast():
        prediction = model(left, right)[0].float()
    return prediction[:, padded_h - height:, :width]


def validation_metrics(model: nn.Module, dataset: Dataset, context: DistributedContext, *,
                       device: torch.device, autocast: Callable[[], object], max_disp: int,
                       limit: int | None = None, pictures: int = 0) -> tuple[dict[str, float], list[dict[str, np.ndarray]]]:
    """Per-image mean metrics (:func:`acvstereo.metrics.standard_tally`) of ``model`` in eval mode
    over the first ``limit`` samples of ``dataset`` (all by default), each process taking every
    ``world_size``-th one, and the main process's first ``pictures`` prediction panels."""
    model.eval()
    count = min(len(dataset), limit or len(dataset))
    tallies, panels = [], []
    with torch.no_grad():
        for index in range(context.rank, count, context.world_size):
            left, right, gt = as_sample(dataset[index])
            prediction = padded_prediction(model, left[None], right[None], device, autocast)[0].cpu()
            tallies.append(metrics.standard_tally(prediction, gt, max_disp=max_disp))
            if context.is_main and len(panels) < pictures:
                panels.append(disparity_panels(prediction, gt))
    accumulator = metrics.MetricAccumulator()
    for tally in (t for rank_tallies in gather_objects(tallies, context) for t in rank_tallies):
        accumulator.add(tally)
    return accumulator.per_image_mean(), panels
