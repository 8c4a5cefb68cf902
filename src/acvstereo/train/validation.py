"""Validation during training: eval predictions at any size, per-image metrics over the processes,
a run's validation sets and its checkpoint-selection score."""
from __future__ import annotations

import math
from typing import Callable, Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import Dataset

from .. import metrics
from ..distributed import DistributedContext, gather_objects
from ..models._checks import padded_size
from .config import SelectConfig, TrainConfig, selected_val_labels, val_label
from .data import as_sample, build_dataset
from .observe import RunLog, disparity_panels
from .progress import selection_score

__all__ = ["padded_prediction", "validation_metrics", "RunValidation"]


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


class RunValidation:
    """A run's validation sets (``val_data``, or ``val_set`` alone as ``val``), when they are due,
    and the score that picks ``best.ckpt`` (``select``)."""

    def __init__(self, config: TrainConfig, context: DistributedContext, autocast: Callable[[], object],
                 val_set: Dataset | None = None) -> None:
        self.config, self.context, self.autocast = config, context, autocast
        if val_set is not None:
            self.sets = [("val", val_set)]
        else:
            self.sets = [(val_label(data, i), build_dataset(data)) for i, data in enumerate(config.val_data or ())]
        self.select = config.select or SelectConfig()
        self.select_labels = selected_val_labels(config)
        missing = sorted(set(self.select_labels) - {label for label, _ in self.sets})
        if self.sets and missing:
            raise ValueError(f"select: the validation sets {missing} are not among this run's "
                             f"({', '.join(label for label, _ in self.sets)})")

    def due(self, epoch: int, epochs: int) -> bool:
        """Whether validation follows epoch ``epoch`` (0-based) of a stage of ``epochs``."""
        every = (epoch + 1) % self.config.val_every_epochs == 0
        return bool(self.sets) and (every or epoch + 1 == epochs)

    def measure(self, model: nn.Module, dataset: Dataset, label: str, log: RunLog, step: int) -> dict[str, float]:
        """Per-image mean EPE/D1/thresN of ``model`` over ``dataset``, shared across processes and
        logged (with the first ``log_images`` prediction panels) under ``label`` at ``step``."""
        config = self.config
        result, pictures = validation_metrics(
            model, dataset, self.context, device=self.context.device, autocast=self.autocast,
            max_disp=config.max_disp, limit=config.val_max_samples, pictures=config.log_images)
        log.scalars(label, result, step)
        for i, panels in enumerate(pictures):
            log.images(f"{label}{i}", panels, step)
        return result

    def score(self, validation: Mapping[str, Mapping[str, float]], log: RunLog, step: int) -> float:
        """The selection score of one validation of every set, logged as ``select``; NaN when
        nothing was validated."""
        if not validation:
            return math.nan
        score = selection_score(validation, self.select_labels, self.select.metric)
        log.scalars("select", {"select": score}, step)
        return score
