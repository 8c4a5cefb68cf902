"""The table of architectures: ``register_model`` fills it, ``list_models`` / ``model_entry`` /
``build_model`` read it.

This is the bottom layer of the model registry: it imports nothing of acvstereo, and the architecture
modules beside it register themselves here. Importing it from outside imports ``acvstereo.models``
first, which imports every architecture, so a reader always sees the complete table.
"""
from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from typing import Callable

from torch import nn

__all__ = ["ModelEntry", "register_model", "list_models", "model_entry", "build_model"]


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


def list_models(pattern: str | None = None) -> list[str]:
    """Sorted names of the registered models, optionally filtered by a glob ``pattern``."""
    names = sorted(_REGISTRY)
    return [n for n in names if pattern is None or fnmatch.fnmatch(n, pattern)]


def model_entry(name: str) -> ModelEntry:
    """The registry entry for ``name``; a clear ``ValueError`` for an unknown name."""
    if name not in _REGISTRY:
        close = fnmatch.filter(_REGISTRY, f"*{name.split('_')[0]}*") if name else []
        hint = f" (did you mean {', '.join(sorted(close))}?)" if close else ""
        raise ValueError(
            f"unknown model {name!r}{hint}; registered models: {', '.join(sorted(_REGISTRY))}"
        )
    return _REGISTRY[name]


def build_model(
    name: str, *, max_disp: int = 192, attention_only: bool = False, freeze_attention: bool = False, **kwargs
) -> nn.Module:
    """A registered model with fresh weights, tagged with ``model_name`` and ``input_multiple``."""
    entry = model_entry(name)
    model = entry.builder(
        max_disp=max_disp, attention_only=attention_only, freeze_attention=freeze_attention, **kwargs
    )
    model.model_name = name
    model.input_multiple = entry.input_multiple
    return model
