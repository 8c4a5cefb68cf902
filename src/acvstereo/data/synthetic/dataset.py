"""A map-style dataset of synthetic pairs, deterministic per ``(seed, index)``."""
from __future__ import annotations

from typing import Any, Callable

import numpy as np
import torch
from torch.utils.data import Dataset

from .pairs import generate_pair


class SyntheticStereo(Dataset):
    """``n`` random pairs, item ``i`` determined by ``(seed, i)`` alone (any worker, any order).

    Items are ``(left, right, disparity, valid)`` like the other datasets: images float32
    ``[3, H, W]`` in [0, 1], disparity float32 ``[H, W]``, valid = finite and ``0 < d < max_disp``;
    ``transform`` (if given) maps that 4-tuple. :meth:`pair` gives the full dict with ``occlusion``.
    ``generator_kwargs`` go to :func:`~.pairs.generate_pair` (``generator="v1"`` for the original
    scenes, ``photometric``, ``n_objects``, ...).
    """

    def __init__(
        self,
        n: int,
        size: tuple[int, int] = (256, 512),
        seed: int = 0,
        max_disp: float = 192,
        transform: Callable | None = None,
        **generator_kwargs: Any,
    ) -> None:
        if n < 1:
            raise ValueError(f"a synthetic dataset needs n >= 1 pairs, got {n}")
        if min(size) < 8:
            raise ValueError(f"synthetic image size must be at least 8×8, got {size}")
        self.n, self.size, self.seed, self.max_disp = n, tuple(size), seed, max_disp
        self.transform = transform
        self.generator_kwargs = generator_kwargs

    def __len__(self) -> int:
        return self.n

    def pair(self, index: int) -> dict[str, Any]:
        """The generated dict of item ``index`` (see :func:`~.pairs.generate_pair`)."""
        if not 0 <= index < self.n:
            raise IndexError(f"index {index} out of range for {self.n} synthetic pairs")
        rng = np.random.default_rng((self.seed, index))
        return generate_pair(rng, self.size, self.max_disp, **self.generator_kwargs)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, ...]:
        pair = self.pair(index)
        disparity = torch.from_numpy(pair["disparity"])
        valid = torch.isfinite(disparity) & (disparity > 0) & (disparity < self.max_disp)
        sample = (
            torch.from_numpy(pair["left"]).permute(2, 0, 1).contiguous(),
            torch.from_numpy(pair["right"]).permute(2, 0, 1).contiguous(),
            disparity,
            valid,
        )
        return self.transform(*sample) if self.transform else sample
