"""What a training stage keeps from learning: BatchNorm statistics, whole submodules, parameters."""
from __future__ import annotations

from typing import Sequence

from torch import nn

from .config import TrainConfig
from .distributed import unwrap_model

__all__ = ["freeze_batchnorm", "freeze_parameters", "set_training_modes"]


def freeze_batchnorm(model: nn.Module) -> None:
    """BatchNorm in eval mode: running statistics instead of batch statistics (weights still learn)."""
    for module in model.modules():
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.eval()


def freeze_parameters(model: nn.Module, names: Sequence[str]) -> None:
    """No gradients for the parameters of the submodules ``names`` of ``model``: autograd then skips
    their backward wherever nothing before them trains (the backbone's first blocks)."""
    for name in names:
        for parameter in model.get_submodule(name).parameters():
            parameter.requires_grad_(False)


def set_training_modes(train_model: nn.Module, config: TrainConfig) -> None:
    """Train mode, then eval mode for what ``config`` keeps frozen: every BatchNorm with
    ``freeze_bn``, the ``frozen_modules`` whole."""
    train_model.train()
    if config.freeze_bn:
        freeze_batchnorm(train_model)
    for name in config.frozen_modules:
        unwrap_model(train_model).get_submodule(name).eval()
