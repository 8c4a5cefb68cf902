"""Datasets for training: built from a :class:`DataConfig`, with reproducible per-sample randomness.

Datasets yield ``(left, right, disparity, valid)`` (``acvstereo.data``); the trainer uses
``(left, right, disparity)`` with ImageNet-normalised ``[3,H,W]`` images and an ``[H,W]`` disparity
that is 0 where unknown (the loss and metrics count ``0 < gt < max_disp``).
"""
from __future__ import annotations

import contextlib
import random
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import torch
from torch.utils.data import ConcatDataset, Dataset

from ..errors import InputError
from .config import SYNTHETIC, DataConfig

__all__ = ["build_transform", "build_dataset", "build_training_set", "MixedDataset", "as_sample", "SeededSamples",
           "isolated_rng", "describe_sample", "worker_error_message"]


def build_transform(data: DataConfig) -> Callable:
    """Crop, augmentation and ImageNet normalisation of a :class:`DataConfig`, in the released order.

    Random steps draw from torch's global generator, which :class:`SeededSamples` seeds per sample.
    """
    from ..data import transforms

    steps: list[Callable] = []
    if data.scale is not None:
        fit = tuple(data.crop) if data.scale_fits_crop else None
        steps.append(transforms.RandomScale(tuple(data.scale), min_size=fit))
    if data.crop is not None:
        height, width = data.crop
        if data.crop_mode == "random":
            steps.append(transforms.RandomCrop(height, width, kitti_rule=data.kitti_crop_rule,
                                               pad_if_smaller=data.pad_if_smaller))
        else:
            crop = transforms.CenterCrop if data.crop_mode == "center" else transforms.BottomRightCrop
            steps.append(crop(height, width, pad_if_smaller=data.pad_if_smaller))
    if data.vflip_p > 0:
        steps.append(transforms.RandomVerticalFlip(p=data.vflip_p))
    if data.camera_jitter > 0:
        steps.append(transforms.CameraJitter(strength=data.camera_jitter))
    if data.photometric:
        steps.append(transforms.AsymmetricPhotometric())
    if data.occlusion_p > 0:
        steps.append(transforms.RightOcclusion(p=data.occlusion_p))
    steps.append(transforms.Normalize())
    return transforms.Compose(steps)


def build_dataset(data: DataConfig) -> Dataset:
    """The dataset a :class:`DataConfig` describes (the synthetic generator or ``create_dataset``),
    with :func:`build_transform` applied to every sample."""
    options = {**data.options, "transform": build_transform(data)}
    if data.name == SYNTHETIC:
        from ..data.synthetic import SyntheticStereo

        return SyntheticStereo(**options)
    from ..data.datasets import create_dataset

    return create_dataset(data.name, data.root, data.split, **options)


def build_training_set(datasets: Sequence[DataConfig], seed: int = 0) -> Dataset:
    """The configured training datasets: mixed by their ``weight`` where given (see
    :class:`MixedDataset`), else concatenated (e.g. KITTI 2012 + 2015 for fine-tuning)."""
    built = [build_dataset(data) for data in datasets]
    if datasets[0].weight is not None:
        return MixedDataset(built, [data.weight for data in datasets], seed=seed)
    return built[0] if len(built) == 1 else ConcatDataset(built)


class MixedDataset(Dataset):
    """Datasets mixed at chosen ratios: item ``i`` is a sample of dataset ``k`` drawn with probability
    ``weights[k] / sum(weights)``, and a uniformly drawn sample of it, both fixed functions of
    ``(seed, i)``. Its length is the datasets' total, so a small real set mixed with a large synthetic
    one is revisited often (each visit with its own augmentation) and the large one is not exhausted.
    """

    def __init__(self, datasets: Sequence[Dataset], weights: Sequence[float], seed: int = 0) -> None:
        if len(datasets) != len(weights) or not datasets:
            raise ValueError(f"MixedDataset needs one weight per dataset, got {len(datasets)} datasets "
                             f"and {len(weights)} weights")
        if any(len(d) == 0 for d in datasets) or any(w <= 0 for w in weights):
            raise ValueError("MixedDataset needs non-empty datasets and positive weights")
        self.datasets = list(datasets)
        total = float(sum(weights))
        self.probabilities = np.array([w / total for w in weights])
        self.seed = seed

    def __len__(self) -> int:
        return sum(len(d) for d in self.datasets)

    def source(self, index: int) -> tuple[int, int]:
        """``(dataset, sample)`` that item ``index`` is."""
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for a mix of {len(self)} items")
        rng = np.random.default_rng([self.seed, int(index)])
        which = int(rng.choice(len(self.datasets), p=self.probabilities))
        return which, int(rng.integers(len(self.datasets[which])))

    def __getitem__(self, index: int) -> Any:
        which, sample = self.source(index)
        return self.datasets[which][sample]


def as_sample(item: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(left, right, disparity)`` float tensors from a dataset item ``(left, right, disparity[,
    valid])``; pixels marked invalid get disparity 0, which every loss and metric skips."""
    left, right, disparity = (torch.as_tensor(x, dtype=torch.float32) for x in item[:3])
    disparity = disparity.reshape(disparity.shape[-2:])
    if len(item) > 3:
        disparity = torch.where(torch.as_tensor(item[3], dtype=torch.bool).reshape(disparity.shape),
                                disparity, torch.zeros_like(disparity))
    return left, right, disparity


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
            try:
                return as_sample(self.dataset[index])
            except InputError as exc:
                raise InputError(f"training sample {index} ({describe_sample(self.dataset, index)}): {exc}") from None


def describe_sample(dataset: Dataset, index: int) -> str:
    """Which file item ``index`` of a (mixed, concatenated) dataset is, for error messages."""
    if isinstance(dataset, MixedDataset):
        which, sample = dataset.source(index)
        return describe_sample(dataset.datasets[which], sample)
    if isinstance(dataset, ConcatDataset):
        part = int(np.searchsorted(dataset.cumulative_sizes, index, side="right"))
        start = dataset.cumulative_sizes[part - 1] if part else 0
        return describe_sample(dataset.datasets[part], index - start)
    samples = getattr(dataset, "samples", None)
    if samples is not None:
        return f"{samples[index].name}: {samples[index].left}"
    return f"item {index} of {type(dataset).__name__}"


def worker_error_message(exc: BaseException) -> str:
    """The original message of an error re-raised from a DataLoader worker, whose text is
    "Caught X in DataLoader worker process N. Original Traceback ...", the message on its last line."""
    text = str(exc)
    if not text.startswith("Caught ") or "Original Traceback" not in text:
        return text
    last = text.rstrip().splitlines()[-1]
    return last.split(": ", 1)[1] if ": " in last else last
