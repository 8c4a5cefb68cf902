"""Training configuration: typed dataclasses read from YAML and ``--set key=value`` overrides (the
checks of the values are in :mod:`acvstereo.train.checks`).
"""
from __future__ import annotations

import dataclasses
import difflib
import os
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from ..errors import AcvStereoError

__all__ = [
    "ConfigError",
    "DataConfig",
    "SelectConfig",
    "StageConfig",
    "TrainConfig",
    "shipped_configs",
    "resolve_config_path",
    "apply_overrides",
    "config_from_dict",
    "load_config",
    "config_to_dict",
    "val_label",
    "selected_val_labels",
    "init_checkpoint_path",
]

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
SYNTHETIC = "synthetic"
BUNDLED = "bundled"

class ConfigError(AcvStereoError, ValueError):
    """A training configuration that cannot be used (the message names the key)."""


@dataclass
class DataConfig:
    """A dataset: ``synthetic`` (the built-in generator) or a name known to ``acvstereo.data``,
    with its sample transforms (crop, augmentation; ImageNet normalisation is always last).

    ``options`` go to the dataset's constructor (e.g. ``n``/``size`` for ``synthetic``, ``names`` /
    ``exclude`` for ``folder``). Augmentation, in the order applied: ``scale`` (log-uniform resize
    range, disparities scaled with it; ``scale_fits_crop`` scales a sample up where the drawn factor
    would leave it smaller than the crop), the crop (``pad_if_smaller`` pads samples smaller than it),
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
    scale_fits_crop: bool = False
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
class SelectConfig:
    """What selects ``best.ckpt``: the mean of ``metric`` (a :func:`acvstereo.metrics.standard_tally`
    key; lower is better) over the validation sets whose ``label`` is in ``labels`` (None: the first
    validation set only)."""

    metric: str = "epe"
    labels: list[str] | None = None


@dataclass
class TrainConfig:
    """Everything a training run needs. ``batch_size`` is the global batch (split over processes);
    ``train_data`` lists datasets that are concatenated or, with weights, mixed (a single mapping is
    a list of one); ``val_data`` lists validation sets; ``select`` chooses what keeps ``best.ckpt``
    (None: the first validation set's EPE)."""

    model: str
    stages: list[StageConfig]
    train_data: list[DataConfig] = field(default_factory=lambda: [DataConfig()])
    max_disp: int = 192
    model_options: dict[str, Any] = field(default_factory=dict)
    val_data: list[DataConfig] | None = None
    select: SelectConfig | None = None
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
    # Dotted names of submodules (e.g. feature.block0) that do not train: their parameters get no
    # gradients and they run in eval mode (BatchNorm on its running statistics).
    frozen_modules: list[str] = field(default_factory=list)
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
    hint = suggest(path.stem, names)
    raise ConfigError(f"config not found: {source} (neither a file nor a shipped config{hint}; "
                      f"shipped: {', '.join(names)})")


def suggest(word: str, choices: Iterable[str]) -> str:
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
            raise ConfigError(f"unknown key {_join(where, key)!r}{suggest(str(key), names)}")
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


# ----------------------------------------------------------------------------- derived values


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


def selected_val_labels(config: TrainConfig) -> list[str]:
    """The log labels (:func:`val_label`) of the validation sets that ``select`` averages."""
    if config.select is None or config.select.labels is None:
        return ["val"]
    logged = {data.label: val_label(data, i) for i, data in enumerate(config.val_data or ())}
    return [logged[label] for label in config.select.labels]
