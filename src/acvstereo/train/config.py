"""Training configuration: typed dataclasses read from YAML, ``--set key=value`` overrides, and the
checks that run before any training step (so a typo fails in a second, not after an epoch).
"""
from __future__ import annotations

import dataclasses
import difflib
import os
import types
import typing
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from ..errors import AcvStereoError
from .losses import default_loss_weights

if typing.TYPE_CHECKING:
    from torch import nn

__all__ = [
    "ConfigError",
    "DataConfig",
    "StageConfig",
    "TrainConfig",
    "shipped_configs",
    "resolve_config_path",
    "apply_overrides",
    "config_from_dict",
    "load_config",
    "validate_config",
    "config_to_dict",
    "val_label",
    "init_checkpoint_path",
]

CROP_MODES = ("random", "center", "bottom_right")
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
AMP_MODES = ("none", "auto", "bf16", "fp16")
DEVICES = ("auto", "cpu", "cuda")
SYNTHETIC = "synthetic"
BUNDLED = "bundled"
# Datasets of users' own files, whose image sizes are only known by reading them.
SIZED_DATASETS = ("folder", "list")

class ConfigError(AcvStereoError, ValueError):
    """A training configuration that cannot be used (the message names the key)."""


@dataclass
class DataConfig:
    """A dataset: ``synthetic`` (the built-in generator) or a name known to ``acvstereo.data``,
    with its sample transforms (crop, augmentation; ImageNet normalisation is always last).

    ``options`` go to the dataset's constructor (e.g. ``n``/``size`` for ``synthetic``, ``names`` /
    ``exclude`` for ``folder``). Augmentation, in the order applied: ``scale`` (log-uniform resize
    range, disparities scaled with it), the crop (``pad_if_smaller`` pads samples smaller than it),
    ``vflip_p`` (both views upside down), ``camera_jitter`` (strength of mild shared colour changes),
    ``photometric`` (the released strong asymmetric jitter), ``occlusion_p``.
    ``weight`` (training data): the share of training samples drawn from this dataset; give it to
    every training dataset or to none (none: concatenated). ``label`` names a validation set in logs.
    """

    name: str = SYNTHETIC
    root: str | None = None
    split: str | None = None
    crop: list[int] | None = None
    crop_mode: str = "random"
    kitti_crop_rule: bool = False
    pad_if_smaller: bool = False
    scale: list[float] | None = None
    vflip_p: float = 0.0
    camera_jitter: float = 0.0
    photometric: bool = False
    occlusion_p: float = 0.0
    weight: float | None = None
    label: str | None = None
    options: dict[str, Any] = field(default_factory=dict)


@dataclass
class StageConfig:
    """One training stage; stages run in order, each starting from the previous stage's weights."""

    name: str = "full"
    epochs: int = 1
    lr: float = 1e-3
    lr_milestones: list[int] = field(default_factory=list)
    lr_gamma: float = 0.5
    warmup_steps: int = 0
    attention_only: bool = False
    freeze_attention: bool = False
    loss_weights: list[float] | None = None


@dataclass
class TrainConfig:
    """Everything a training run needs. ``batch_size`` is the global batch (split over processes);
    ``train_data`` lists datasets that are concatenated or, with weights, mixed (a single mapping is
    a list of one); ``val_data`` lists validation sets (the first one selects ``best.ckpt``)."""

    model: str
    stages: list[StageConfig]
    train_data: list[DataConfig] = field(default_factory=lambda: [DataConfig()])
    max_disp: int = 192
    model_options: dict[str, Any] = field(default_factory=dict)
    val_data: list[DataConfig] | None = None
    batch_size: int = 4
    num_workers: int = 0
    steps_per_epoch: int | None = None
    val_max_samples: int | None = None
    seed: int = 0
    device: str = "auto"
    amp: str = "none"  # "auto": bf16 where native (CUDA, AMX / AVX-512-BF16), else fp32
    grad_clip: float | None = None
    ema_decay: float | None = None  # validate and keep a moving average of the weights (train/averaging.py)
    sync_bn: bool = False
    freeze_bn: bool = False
    init_checkpoint: str | None = None
    val_every_epochs: int = 1
    save_every_steps: int = 0
    keep_every_epochs: int = 0
    log_every_steps: int = 10
    log_images: int = 1
    out_dir: str = "runs/train"


# ----------------------------------------------------------------------------- loading


def shipped_configs() -> list[str]:
    """Names of the configs shipped in ``acvstereo/configs`` (usable as ``--config NAME``)."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def resolve_config_path(source: str | os.PathLike) -> Path:
    """A config file path, or the shipped config called ``source`` (with or without ``.yaml``)."""
    path = Path(source)
    if path.is_file():
        return path
    shipped = CONFIG_DIR / f"{path.name.removesuffix('.yaml')}.yaml"
    if path.parent == Path(".") and shipped.is_file():
        return shipped
    names = shipped_configs()
    hint = _suggest(path.stem, names)
    raise ConfigError(f"config not found: {source} (neither a file nor a shipped config{hint}; "
                      f"shipped: {', '.join(names)})")


def _suggest(word: str, choices: Iterable[str]) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.5)
    return f", did you mean {close[0]!r}?" if close else ""


def _parse_value(text: str) -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def apply_overrides(raw: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Apply ``key.sub.0=value`` overrides (values parsed as YAML) to a raw config dict, in place."""
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set expects key=value, got {item!r}")
        parts = key.strip().split(".")
        node: Any = raw
        for depth, part in enumerate(parts[:-1]):
            node = _child(node, part, ".".join(parts[: depth + 1]))
        _assign(node, parts[-1], _parse_value(text), key.strip())
    return raw


def _child(node: Any, part: str, where: str) -> Any:
    if isinstance(node, list):
        return node[_list_index(node, part, where)]
    if not isinstance(node, dict):
        raise ConfigError(f"--set {where}: {where.rpartition('.')[0]} is not a mapping")
    if node.get(part) is None:
        node[part] = {}
    return node[part]


def _assign(node: Any, part: str, value: Any, where: str) -> None:
    if isinstance(node, list):
        node[_list_index(node, part, where)] = value
    elif isinstance(node, dict):
        node[part] = value
    else:
        raise ConfigError(f"--set {where}: {where.rpartition('.')[0]} is not a mapping")


def _list_index(node: list, part: str, where: str) -> int:
    if not part.isdigit() or int(part) >= len(node):
        raise ConfigError(f"--set {where}: {where.rpartition('.')[0] or where} is a list of {len(node)} "
                          f"items; address one by index (0..{len(node) - 1}), e.g. ....0.{part}")
    return int(part)


def load_config(source: str | os.PathLike, overrides: Iterable[str] = ()) -> TrainConfig:
    """Read a YAML config (a path or a shipped name), apply overrides and return the typed config.

    Types and key names are checked here; :func:`validate_config` checks the values.
    """
    path = resolve_config_path(source)
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path} is not valid YAML: {' '.join(str(exc).split())}") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path} must hold a mapping of config keys, not {type(raw).__name__}")
    return config_from_dict(apply_overrides(raw, overrides))


# ----------------------------------------------------------------------------- typing


def config_from_dict(raw: Mapping[str, Any]) -> TrainConfig:
    """Build a :class:`TrainConfig` from plain data, with a clear error for any wrong key or type."""
    return _build(TrainConfig, raw, "config")


def _build(cls: type, raw: Any, where: str) -> Any:
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where} must be a mapping, got {_describe(raw)}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in raw:
        if key not in names:
            raise ConfigError(f"unknown key {_join(where, key)!r}{_suggest(str(key), names)}")
    missing = [f.name for f in dataclasses.fields(cls) if f.name not in raw and _required(f)]
    if missing:
        raise ConfigError(f"missing key {_join(where, missing[0])!r}")
    values = {key: _coerce(value, hints[key], _join(where, key)) for key, value in raw.items()}
    return cls(**values)


def _join(where: str, key: str) -> str:
    return key if where == "config" else f"{where}.{key}"


def _required(f: dataclasses.Field) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def _describe(value: Any) -> str:
    return f"{type(value).__name__} {value!r}"


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _coerce(value, inner, where)
    if dataclasses.is_dataclass(annotation):
        return _build(annotation, value, where)
    if origin is list:
        if isinstance(value, Mapping) and dataclasses.is_dataclass(args[0]):
            value = [value]
        if not isinstance(value, list):
            raise ConfigError(f"{where} must be a list, got {_describe(value)}")
        return [_coerce(item, args[0], f"{where}.{i}") for i, item in enumerate(value)]
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where} must be a mapping, got {_describe(value)}")
        return dict(value)
    return _scalar(value, annotation, where)


def _scalar(value: Any, annotation: Any, where: str) -> Any:
    if annotation is bool:
        if isinstance(value, bool):
            return value
    elif annotation is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif annotation is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        # YAML 1.1 reads ``1e-3`` (no dot) as a string; accept any number written as text.
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
    elif annotation is str:
        if isinstance(value, str):
            return value
    elif annotation is Any:
        return value
    raise ConfigError(f"{where} must be {getattr(annotation, '__name__', annotation)}, "
                      f"got {_describe(value)}")


def config_to_dict(config: TrainConfig) -> dict[str, Any]:
    """Plain-data form of a config (what checkpoints and ``config.yaml`` in the run folder hold)."""
    return dataclasses.asdict(config)


# ----------------------------------------------------------------------------- values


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
    if check_paths and config.init_checkpoint:
        init = init_checkpoint_path(config)
        if not init.is_file():
            raise ConfigError(f"init_checkpoint not found: {init}"
                              + (f" (no weights are bundled for {config.model!r})"
                                 if config.init_checkpoint == BUNDLED else ""))
    return config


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
                              f"{_suggest(value, choices)}")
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


def init_checkpoint_path(config: TrainConfig) -> Path | None:
    """The start weights ``init_checkpoint`` names: a path, or ``bundled`` for the package's own
    weights of ``config.model`` (a warm start from what was last committed)."""
    if not config.init_checkpoint:
        return None
    if config.init_checkpoint == BUNDLED:
        from ..predict import bundled_checkpoint

        return bundled_checkpoint(config.model)
    return Path(config.init_checkpoint)


def val_label(data: DataConfig, index: int) -> str:
    """The log prefix of validation set ``index``: ``val`` for the first, ``val_<label>`` for others."""
    if index == 0:
        return "val"
    return f"val_{data.label or index}"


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
    if not 0 <= data.vflip_p <= 1:
        raise ConfigError(f"{where}.vflip_p must be a probability in [0, 1], got {data.vflip_p}")
    if data.camera_jitter < 0:
        raise ConfigError(f"{where}.camera_jitter must be >= 0 (0: off), got {data.camera_jitter}")
    if data.crop_mode not in CROP_MODES:
        raise ConfigError(f"{where}.crop_mode must be one of {', '.join(CROP_MODES)}, got "
                          f"{data.crop_mode!r}{_suggest(data.crop_mode, CROP_MODES)}")
    if not 0 <= data.occlusion_p <= 1:
        raise ConfigError(f"{where}.occlusion_p must be a probability in [0, 1], got {data.occlusion_p}")
    if data.name == SYNTHETIC:
        return
    from ..data import datasets

    known = datasets.list_datasets()
    if data.name not in known:
        raise ConfigError(f"{where}.name: unknown dataset {data.name!r}{_suggest(data.name, known)}; "
                          f"known: {', '.join([SYNTHETIC, *known])}")
    if data.root is None:
        raise ConfigError(f"{where}.root must be set for dataset {data.name!r}")
    if check_paths and not Path(data.root).is_dir():
        raise ConfigError(f"{where}.root: dataset root not found: {data.root}")
    if check_paths and data.name in SIZED_DATASETS and data.crop is not None and not data.pad_if_smaller:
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
