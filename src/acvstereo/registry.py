"""Model registry, timm-style: ``create_model(name, ...)`` and ``list_models()``."""
from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from typing import Callable

from torch import nn

__all__ = ["register_model", "create_model", "list_models", "model_entry", "ModelEntry"]


@dataclass(frozen=True)
class ModelEntry:
    """What the registry knows about one architecture."""

    name: str
    builder: Callable[..., nn.Module]
    input_multiple: int
    description: str


_REGISTRY: dict[str, ModelEntry] = {}


def register_model(name: str, *, input_multiple: int, description: str = "") -> Callable:
    """Decorator: register ``builder(**kwargs) -> nn.Module`` under ``name``.

    ``input_multiple`` is the factor that H and W of the input must be divisible by.
    """

    def decorate(builder: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _REGISTRY:
            raise ValueError(f"model {name!r} is registered twice")
        summary = description or next(iter((builder.__doc__ or "").strip().splitlines()), "")
        _REGISTRY[name] = ModelEntry(name, builder, input_multiple, summary)
        return builder

    return decorate


def _ensure_models_imported() -> None:
    from . import models  # noqa: F401  (registers every architecture on import)


def list_models(pattern: str | None = None) -> list[str]:
    """Sorted names of the registered models, optionally filtered by a glob ``pattern``."""
    _ensure_models_imported()
    names = sorted(_REGISTRY)
    return [n for n in names if pattern is None or fnmatch.fnmatch(n, pattern)]


def model_entry(name: str) -> ModelEntry:
    """The registry entry for ``name``; a clear ``ValueError`` for an unknown name."""
    _ensure_models_imported()
    if name not in _REGISTRY:
        close = fnmatch.filter(_REGISTRY, f"*{name.split('_')[0]}*") if name else []
        hint = f" (did you mean {', '.join(sorted(close))}?)" if close else ""
        raise ValueError(
            f"unknown model {name!r}{hint}; registered models: {', '.join(sorted(_REGISTRY))}"
        )
    return _REGISTRY[name]


def create_model(
    name: str,
    *,
    max_disp: int = 192,
    attention_only: bool = False,
    freeze_attention: bool = False,
    checkpoint: str | None = None,
    **kwargs,
) -> nn.Module:
    """Build a registered model; with ``checkpoint`` load its weights (released format or ours).

    The model takes ImageNet-normalised ``[B,3,H,W]`` left/right tensors and returns a list of
    disparity maps in the reference output order (see ``docs/models.md``).
    """
    entry = model_entry(name)
    model = entry.builder(
        max_disp=max_disp, attention_only=attention_only, freeze_attention=freeze_attention, **kwargs
    )
    model.model_name = name
    model.input_multiple = entry.input_multiple
    if checkpoint is not None:
        from .checkpoint import load_checkpoint

        load_checkpoint(model, checkpoint)
    return model
