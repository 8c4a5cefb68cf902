"""Training-step benchmark: median seconds of one full trainer step (``acvstereo benchmark --train``).

The step is the trainer's own (:meth:`Trainer.timing_step`): forward in the run's precision and layout,
the multi-output loss, backward, gradient clipping and the Adam step, on one batch already in memory,
so data loading is not counted. Timings are medians after a warm-up, measured in this process. One
more step runs under the profiler for the split of the step into the forward and the backward of
each model stage, the optimiser and the rest (:func:`~acvstereo.train.step_split.split_step`).

With ``data`` (a training config, e.g. the bundled recipe ``bundled_fast_acvnet``) the same model
also trains on that config's data mix through its loader (its crops and workers, this batch size):
the report adds that step's median and the fraction of its wall time spent waiting for data.
"""
from __future__ import annotations

import dataclasses
import math
import statistics
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import torch
from torch.utils.data import Dataset

try:
    import resource
except ImportError:  # Windows
    resource = None

from ..distributed import DistributedContext
from ..precision import describe_hardware
from .checks import validate_config
from .config import TrainConfig, apply_overrides, config_from_dict, load_config
from .step_split import split_step
from .trainer import Trainer

__all__ = ["TRAIN_PRECISIONS", "benchmark_train_step"]

# precision name -> the config's ``amp``
TRAIN_PRECISIONS = {"fp32": "none", "auto": "auto", "bf16": "bf16", "fp16": "fp16"}


class _RandomPairs(Dataset):
    """``count`` random normalised image pairs with a smooth valid disparity in ``[1, max_disp / 2]``."""

    def __init__(self, count: int, height: int, width: int, max_disp: int) -> None:
        generator = torch.Generator().manual_seed(0)
        self.images = torch.randn(count, 2, 3, height, width, generator=generator)
        ramp = torch.linspace(1, max_disp / 2, width).expand(height, width)
        self.disparity = ramp.clone()

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.images[index, 0], self.images[index, 1], self.disparity


def benchmark_train_step(model: str, batch: int, height: int, width: int, threads: int, *,
                         precision: str = "auto", repeats: int = 4, warmup: int = 1,
                         max_disp: int = 192, device: str = "cpu", data: str | None = None,
                         overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Time ``repeats`` training steps of ``model`` (complete stage, its default loss weights) at
    ``batch × 3 × height × width`` with ``threads`` CPU threads, the training config changed by
    ``overrides`` (``key=value`` as ``acvstereo train --set``, e.g. ``freeze_bn=true``); returns the
    report, whose
    ``train_step_s`` is the median, ``precision`` the precision actually run and ``split`` the
    per-stage split; with ``data`` also ``loaded_step_s``, ``data_wait_fraction`` and
    ``loaded_wall_s_per_step`` (steps and waits together: what a run gets)."""
    if precision not in TRAIN_PRECISIONS:
        raise ValueError(f"training precision must be one of {', '.join(TRAIN_PRECISIONS)}, got {precision!r}")
    if min(batch, threads, repeats) < 1 or warmup < 0:
        raise ValueError(f"batch, threads and repeats must be >= 1 and warmup >= 0, got "
                         f"{batch}, {threads}, {repeats}, {warmup}")
    config = validate_config(config_from_dict(apply_overrides({
        "model": model, "max_disp": max_disp, "batch_size": batch, "device": device,
        "amp": TRAIN_PRECISIONS[precision], "grad_clip": 10.0, "stages": [{"name": "full"}],
    }, overrides)), check_paths=False)
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        context = DistributedContext(device=torch.device(device))
        trainer = Trainer(config, Path("."), context, train_set=_RandomPairs(batch, height, width, max_disp))
        step, samples = trainer.timing_step(), next(iter(trainer.loader))
        times, kernel = _timed_calls(lambda: step(*samples), repeats, warmup)
        median = statistics.median(times)
        split = split_step(lambda: step(*samples), median, device)  # the same warm model
        loaded = _loaded_steps(config, data, context, repeats, warmup) if data else {}
    finally:
        torch.set_num_threads(previous_threads)
    return {
        "model": model, "batch": batch, "size": [height, width], "threads": threads, "device": device,
        "overrides": list(overrides),
        "hardware": describe_hardware(device),
        "precision_asked": precision, "precision": "fp32" if trainer.amp == "none" else trainer.amp,
        "channels_last": trainer.channels_last, "precision_note": trainer.precision_note,
        "train_step_s": median, "times_s": times, "warmup": warmup, **kernel,
        "steps_per_s": 1 / median, "samples_per_s": batch / median, "split": split, **loaded,
    }


def _timed_calls(call: Callable[[], Any], repeats: int, warmup: int) -> tuple[list[float], dict[str, float]]:
    """Seconds of each of ``repeats`` calls of ``call`` after ``warmup`` untimed ones, and what the
    kernel did for this process per call meanwhile: ``page_faults_per_step`` (minor faults: memory
    mapped in afresh) and ``kernel_s_per_step`` (CPU seconds in the kernel)."""
    for _ in range(warmup):
        call()
    times = []
    before = _kernel_usage()
    for _ in range(repeats):
        started = time.perf_counter()
        call()
        times.append(time.perf_counter() - started)
    after = _kernel_usage()
    return times, {"page_faults_per_step": (after[0] - before[0]) / repeats,
                   "kernel_s_per_step": (after[1] - before[1]) / repeats}


def _kernel_usage() -> tuple[float, float]:
    """This process's minor page faults and kernel CPU seconds so far (NaN where unknown)."""
    if resource is None:
        return math.nan, math.nan
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return float(usage.ru_minflt), usage.ru_stime


def _loaded_steps(config: TrainConfig, data: str, context: DistributedContext, repeats: int,
                  warmup: int) -> dict[str, Any]:
    """Steps of the same model on the data mix of the training config ``data`` through its loader."""
    recipe = load_config(data)
    loaded = validate_config(dataclasses.replace(
        config, train_data=recipe.train_data, num_workers=recipe.num_workers, seed=recipe.seed),
        check_paths=True)
    times, wait, wall = Trainer(loaded, Path("."), context).time_loaded_steps(repeats, warmup)
    return {"data": data, "num_workers": recipe.num_workers, "loaded_step_s": statistics.median(times),
            "loaded_times_s": times, "data_wait_fraction": wait, "loaded_wall_s_per_step": wall}
