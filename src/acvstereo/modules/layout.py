"""Memory-layout tests shared by the fast-path routes: a model prepared for a fast precision
(``acvstereo.precision.prepare_model``) hands its convolutions channels-last tensors, so a
channels-last feature map or volume is how the volume builders and ``Conv3d`` know they are on it."""
from __future__ import annotations

import torch

__all__ = ["channels_last_format", "is_channels_last"]

_CHANNELS_LAST = {4: torch.channels_last, 5: torch.channels_last_3d}


def channels_last_format(dims: int) -> torch.memory_format | None:
    """``torch.channels_last`` for a 4D tensor, ``torch.channels_last_3d`` for a 5D one, else None."""
    return _CHANNELS_LAST.get(dims)


def is_channels_last(x: torch.Tensor) -> bool:
    """Whether a 4D / 5D tensor is in ``channels_last`` / ``channels_last_3d`` layout and not also
    plain contiguous (a tensor with one channel or one pixel is both, and counts as plain)."""
    layout = channels_last_format(x.dim())
    return layout is not None and x.is_contiguous(memory_format=layout) and not x.is_contiguous()
