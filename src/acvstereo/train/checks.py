"""The checks of a training config that run before any training step, so that a typo or an impossible
value fails in a second with one clear line, not in a DataLoader worker after an epoch."""
from __future__ import annotations

import typing
import warnings
from pathlib import Path
from typing import Iterable

from ..metrics import STANDARD_THRESHOLDS
from .config import (
    BUNDLED,
    SYNTHETIC,
    ConfigError,
    DataConfig,
    StageConfig,
    TrainConfig,
    init_checkpoint_path,
    suggest,
    val_label,
)
from .losses import default_loss_weights

if typing.TYPE_CHECKING:
    from torch import nn

__all__ = ["validate_config"]

CROP_MODES = ("random", "center", "bottom_right")
AMP_MODES = ("none", "auto", "bf16", "fp16")
DEVICES = ("auto", "cpu", "cuda")
# Datasets of users' own files, whose image sizes are only known by reading them.
SIZED_DATASETS = ("folder", "list")
# The keys of acvstereo.metrics.standard_tally, what every validation returns.
SELECT_METRICS = ("epe", "d1", *(f"thres{t}" for t in STANDARD_THRESHOLDS))


def validate_config(config: TrainConfig, *, check_paths: bool = True) -> TrainConfig:
    """Raise :class:`ConfigError` for the first value that would make training fail; return ``config``.

    With ``check_paths`` dataset roots and ``init_checkpoint`` must exist.
    """
    _check_model(config)
    _check_positive(config, ("batch_size", "val_every_epochs", "log_every_steps"))
    _check_non_negative(config, ("num_workers", "save_every_steps", "keep_every_epochs", "log_images"))
    for key in ("steps_per_epoch", "val_max_samples"):
        if getattr(config, key) is not None and getattr(config, key) < 1:
            raise ConfigError(f"{key} must be >= 1 (or null for no limit), got {getattr(config, key)}")
    if config.grad_clip is not None and config.grad_clip <= 0:
        raise ConfigError(f"grad_clip must be > 0 (or null for none), got {config.grad_clip}")
    if config.ema_decay is not None and not 0 < config.ema_decay < 1:
        raise ConfigError(f"ema_decay must be between 0 and 1 (or null for none), got {config.ema_decay}")
    _check_runtime(config)
    if not config.stages:
        raise ConfigError("stages must list at least one training stage")
    for index, stage in enumerate(config.stages):
        _check_stage(config, stage, f"stages.{index}")
    for index, data in enumerate(config.train_data):
        _check_data(data, f"train_data.{index}", check_paths)
    _check_weights(config.train_data)
    for index, data in enumerate(config.val_data or ()):
        _check_data(data, f"val_data.{index}", check_paths)
    labels = [val_label(data, i) for i, data in enumerate(config.val_data or ())]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"val_data labels must differ, got {labels}")
    _check_select(config)
    if check_paths and config.init_checkpoint:
        init = init_checkpoint_path(config)
        if not init.is_file():
            raise ConfigError(f"init_checkpoint not found: {init}"
                              + (f" (no weights are bundled for {config.model!r})"
                                 if config.init_checkpoint == BUNDLED else ""))
    return config


def _check_select(config: TrainConfig) -> None:
    select = config.select
    if select is None:
        return
    if not config.val_data:
        raise ConfigError("select needs val_data: it chooses best.ckpt among validation results")
    if select.metric not in SELECT_METRICS:
        raise ConfigError(f"select.metric must be one of {', '.join(SELECT_METRICS)}, got "
                          f"{select.metric!r}{suggest(select.metric, SELECT_METRICS)}")
    if select.labels is None:
        return
    if not select.labels or len(set(select.labels)) != len(select.labels):
        raise ConfigError(f"select.labels must name different validation sets (or be null for the "
                          f"first one), got {select.labels}")
    known = [data.label for data in config.val_data if data.label is not None]
    for label in select.labels:
        if label not in known:
            raise ConfigError(f"select.labels: no val_data entry has label {label!r}{suggest(label, known)}; "
                              f"labels: {', '.join(known) or 'none'}")


def _check_model(config: TrainConfig) -> None:
    from ..registry import model_entry

    try:
        model_entry(config.model)
    except ValueError as exc:
        raise ConfigError(f"model: {exc}") from None


def _check_buildable(config: TrainConfig, stage: StageConfig, where: str) -> nn.Module:
    """Build the stage's model on the meta device (no memory, no compute): the model's own checks
    of ``max_disp``, the stage mode and ``model_options`` then fail here, before training."""
    import torch

    from ..registry import create_model

    try:
        with torch.device("meta"):
            return create_model(config.model, max_disp=config.max_disp, attention_only=stage.attention_only,
                         freeze_attention=stage.freeze_attention, **config.model_options)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: cannot build {config.model!r}: {' '.join(str(exc).split())}") from None


def _check_frozen_modules(names: list[str], model: nn.Module) -> None:
    """Every ``frozen_modules`` entry names a submodule with parameters of the model."""
    modules = dict(model.named_modules())
    for name in names:
        if not name or name not in modules:
            raise ConfigError(f"frozen_modules: {name!r} is not a submodule of the model"
                              f"{suggest(name, [m for m in modules if m])}")
        if next(modules[name].parameters(), None) is None:
            raise ConfigError(f"frozen_modules: {name!r} has no parameters to freeze")


def _check_positive(config: TrainConfig, keys: Iterable[str]) -> None:
    for key in keys:
        if getattr(config, key) < 1:
            raise ConfigError(f"{key} must be >= 1, got {getattr(config, key)}")


def _check_non_negative(config: TrainConfig, keys: Iterable[str]) -> None:
    for key in keys:
        if getattr(config, key) < 0:
            raise ConfigError(f"{key} must be >= 0, got {getattr(config, key)}")


def _check_runtime(config: TrainConfig) -> None:
    import torch

    from ..precision import cpu_supports_bf16

    for key, value, choices in (("device", config.device, DEVICES), ("amp", config.amp, AMP_MODES)):
        if value not in choices:
            raise ConfigError(f"{key} must be one of {', '.join(choices)}, got {value!r}"
                              f"{suggest(value, choices)}")
    on_cuda = config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available())
    if config.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device is 'cuda' but no CUDA device is available (use device: cpu)")
    if config.amp == "fp16" and not on_cuda:
        raise ConfigError("amp 'fp16' needs a CUDA device; use amp: bf16 on the CPU")
    if config.amp == "bf16" and not on_cuda and not cpu_supports_bf16():
        # Still runs (autocast emulates bf16), but slower than fp32: 5.5 vs 4.0 s/step measured for
        # the bundled Fast-ACVNet recipe on an AVX-512 CPU without AMX.
        warnings.warn("amp bf16: this CPU has no native bf16 (AMX / AVX-512-BF16), so bf16 autocast is "
                      "emulated and usually slower than fp32; consider amp: none", RuntimeWarning,
                      stacklevel=2)
    if config.sync_bn and not on_cuda:
        raise ConfigError("sync_bn needs CUDA (SyncBatchNorm does not run on the CPU); "
                          "use freeze_bn or plain BatchNorm")


def _check_stage(config: TrainConfig, stage: StageConfig, where: str) -> None:
    if stage.epochs < 1:
        raise ConfigError(f"{where}.epochs must be >= 1, got {stage.epochs}")
    if stage.lr <= 0:
        raise ConfigError(f"{where}.lr must be > 0, got {stage.lr}")
    if not 0 < stage.lr_gamma <= 1:
        raise ConfigError(f"{where}.lr_gamma must be in (0, 1] (0.5 halves, 0.1 divides by 10), "
                          f"got {stage.lr_gamma}")
    if stage.lr_milestones != sorted(set(stage.lr_milestones)) or any(m < 1 for m in stage.lr_milestones):
        raise ConfigError(f"{where}.lr_milestones must be increasing positive epochs, "
                          f"got {stage.lr_milestones}")
    if stage.warmup_steps < 0:
        raise ConfigError(f"{where}.warmup_steps must be >= 0 (0: no warm-up), got {stage.warmup_steps}")
    if stage.attention_only and stage.freeze_attention:
        raise ConfigError(f"{where}: attention_only and freeze_attention exclude each other")
    model = _check_buildable(config, stage, where)
    _check_frozen_modules(config.frozen_modules, model)
    default = default_loss_weights(config.model, model, stage.attention_only, stage.freeze_attention)
    if stage.loss_weights is None:
        if default is None:
            raise ConfigError(f"{where}.loss_weights must be given for model {config.model!r} "
                              f"(it has no loss_weights of its own)")
    elif default is not None and len(stage.loss_weights) != len(default):
        raise ConfigError(
            f"{where}.loss_weights has {len(stage.loss_weights)} weights but {config.model!r} returns "
            f"{len(default)} outputs in this stage (default weights: {list(default)})"
        )


def _check_weights(datasets: list[DataConfig]) -> None:
    weights = [data.weight for data in datasets]
    if all(w is None for w in weights):
        return
    if any(w is None for w in weights):
        raise ConfigError("train_data: give a weight to every dataset or to none "
                          f"(got {['-' if w is None else w for w in weights]})")
    if any(w <= 0 for w in weights):
        raise ConfigError(f"train_data weights must be > 0, got {weights}")


def _check_data(data: DataConfig, where: str, check_paths: bool) -> None:
    if data.crop is not None and (len(data.crop) != 2 or min(data.crop) < 1):
        raise ConfigError(f"{where}.crop must be [height, width] (positive), got {data.crop}")
    if data.scale is not None and (len(data.scale) != 2 or not 0 < data.scale[0] <= data.scale[1]):
        raise ConfigError(f"{where}.scale must be [low, high] with 0 < low <= high, got {data.scale}")
    if data.scale_fits_crop and (data.scale is None or data.crop is None):
        raise ConfigError(f"{where}.scale_fits_crop needs both scale and crop (it raises the scale to fill the crop)")
    if not 0 <= data.vflip_p <= 1:
        raise ConfigError(f"{where}.vflip_p must be a probability in [0, 1], got {data.vflip_p}")
    if data.camera_jitter < 0:
        raise ConfigError(f"{where}.camera_jitter must be >= 0 (0: off), got {data.camera_jitter}")
    if data.crop_mode not in CROP_MODES:
        raise ConfigError(f"{where}.crop_mode must be one of {', '.join(CROP_MODES)}, got "
                          f"{data.crop_mode!r}{suggest(data.crop_mode, CROP_MODES)}")
    if not 0 <= data.occlusion_p <= 1:
        raise ConfigError(f"{where}.occlusion_p must be a probability in [0, 1], got {data.occlusion_p}")
    if data.name == SYNTHETIC:
        return
    from ..data import datasets

    known = datasets.list_datasets()
    if data.name not in known:
        raise ConfigError(f"{where}.name: unknown dataset {data.name!r}{suggest(data.name, known)}; "
                          f"known: {', '.join([SYNTHETIC, *known])}")
    if data.root is None:
        raise ConfigError(f"{where}.root must be set for dataset {data.name!r}")
    if check_paths and not Path(data.root).is_dir():
        raise ConfigError(f"{where}.root: dataset root not found: {data.root}")
    if (check_paths and data.name in SIZED_DATASETS and data.crop is not None and not data.pad_if_smaller
            and not data.scale_fits_crop):
        _check_crop_fits(data, where)


def _check_crop_fits(data: DataConfig, where: str) -> None:
    """Users' folders and lists mix image sizes: find a sample smaller than the crop (after the
    smallest scale) now, not in a DataLoader worker an epoch later."""
    from PIL import Image

    from ..data import datasets
    from ..errors import InputError

    try:
        found = datasets.create_dataset(data.name, data.root, data.split, **data.options)
    except InputError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    shrink = data.scale[0] if data.scale else 1.0
    for sample in found.samples:
        with Image.open(sample.left) as image:
            width, height = image.size
        if round(height * shrink) < data.crop[0] or round(width * shrink) < data.crop[1]:
            scaled = f" ({round(height * shrink)}x{round(width * shrink)} at scale {shrink:g})" if shrink != 1 else ""
            raise ConfigError(f"{where}: sample {sample.name!r} is {height}x{width}{scaled}, smaller than the "
                              f"crop {data.crop[0]}x{data.crop[1]} (HxW); set {where}.pad_if_smaller: true "
                              f"or a smaller crop")
