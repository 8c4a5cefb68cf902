"""Model registry, timm-style: ``create_model(name, ...)`` and ``list_models()``.

Layers, top-down: this module (models with their weights) → ``checkpoint`` (files) →
``models.registration`` (the table, filled by the architectures in ``acvstereo.models``).
"""
from __future__ import annotations

from torch import nn

from .checkpoint import load_checkpoint
from .models.registration import ModelEntry, build_model, list_models, model_entry, register_model

__all__ = ["register_model", "create_model", "list_models", "model_entry", "ModelEntry"]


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
    model = build_model(
        name, max_disp=max_disp, attention_only=attention_only, freeze_attention=freeze_attention, **kwargs
    )
    if checkpoint is not None:
        load_checkpoint(model, checkpoint)
    return model
