"""Datasets for training: built from a :class:`DataConfig`, with reproducible per-sample randomness.

A sample is ``(left, right, disparity)``: ImageNet-normalised ``[3,H,W]`` images and an ``[H,W]``
disparity (0 where unknown). Datasets may return more (a ``valid`` mask, a dict with more keys);
the loss only needs the disparity, whose ``0 < gt < max_disp`` pixels are the valid ones.
"""
from __future__ import annotations

import contextlib
import random
from typing import Any, Iterator, Mapping

import numpy as np
import torch
from torch.utils.data import Dataset

from .config import SYNTHETIC, DataConfig

__all__ = ["build_dataset", "as_sample", "SeededSamples", "isolated_rng"]


def build_dataset(data: DataConfig) -> Dataset:
    """The dataset a :class:`DataConfig` describes (the synthetic generator or ``create_dataset``)."""
    if data.name == SYNTHETIC:
        from ..data.synthetic import SyntheticStereo

        return SyntheticStereo(**data.options)
    from ..data.datasets import create_dataset

    return create_dataset(data.name, data.root, data.split, **data.options)


def as_sample(item: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(left, right, disparity)`` tensors from a dataset item (a tuple or a mapping)."""
    if isinstance(item, Mapping):
        left, right = item["left"], item["right"]
        disparity = item["disparity"] if "disparity" in item else item["disp"]
    else:
        left, right, disparity = item[:3]
    left, right, disparity = (torch.as_tensor(x, dtype=torch.float32) for x in (left, right, disparity))
    return left, right, disparity.reshape(disparity.shape[-2:])


@contextlib.contextmanager
def isolated_rng(seed: int) -> Iterator[None]:
    """Seed torch, numpy and ``random`` with ``seed`` inside the block; restore their states after."""
    states = torch.get_rng_state(), np.random.get_state(), random.getstate()
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)
    try:
        yield
    finally:
        torch.set_rng_state(states[0])
        np.random.set_state(states[1])
        random.setstate(states[2])


class SeededSamples(Dataset):
    """Wraps a dataset so that each sample's random augmentation depends only on
    ``(seed, stage, epoch, index)`` — not on which worker loads it or how many samples came before —
    which makes a resumed run draw exactly the crops and colour jitter of an uninterrupted one.
    """

    def __init__(self, dataset: Dataset, seed: int) -> None:
        self.dataset = dataset
        self.seed = seed
        self.stage = 0
        self.epoch = 0

    def set_epoch(self, stage: int, epoch: int) -> None:
        """Select the randomness of this stage and epoch (call before creating the loader iterator)."""
        self.stage, self.epoch = stage, epoch

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        entropy = [self.seed, self.stage, self.epoch, int(index)]
        sample_seed = int(np.random.SeedSequence(entropy).generate_state(1, dtype=np.uint64)[0])
        with isolated_rng(sample_seed):
            return as_sample(self.dataset[index])
