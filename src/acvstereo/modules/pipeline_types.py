"""What the four stages of a cost-volume stereo network hand to each other (``models.cost_volume_net``)."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .f2i import Hypotheses

__all__ = ["StereoFeatures", "Attention"]


@dataclass
class StereoFeatures:
    """One view's features: ``matching`` (correlation/attention, ``[B,320,H/4,W/4]``), ``concat``
    (the concatenation volume's unary features, ``[B,C,H/4,W/4]``) and the input ``image``."""

    matching: torch.Tensor
    concat: torch.Tensor
    image: torch.Tensor


@dataclass
class Attention:
    """Attention over disparities: ``logits`` ``[B,1,D,H/4,W/4]`` (D/4 levels of the full range) and,
    for Fast-ACV, the F2I ``hypotheses`` the compact volume is built on."""

    logits: torch.Tensor
    hypotheses: Hypotheses | None = None
