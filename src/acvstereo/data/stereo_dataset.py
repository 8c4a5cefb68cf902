"""The dataset every reader builds on: a list of frames' files loaded as ``(left, right, disparity,
valid)`` tensors, and the checks the readers share (one-line errors that name what was expected)."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import InputError
from ..io import read_disparity, read_kitti_foreground, read_mask, to_float_rgb

PathLike = str | os.PathLike
Transform = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor, ...]]
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".tif", ".tiff", ".webp")

_EXTRA_READERS: dict[str, Callable[[Path], np.ndarray]] = {
    "foreground": read_kitti_foreground,
    "nonoccluded": read_mask,
    "disparity_noc": lambda path: read_disparity(path)[0],
}


@dataclass(frozen=True)
class StereoSample:
    """One frame's files: the two views, the left disparity (None without ground truth) and extras
    (keys of ``_EXTRA_READERS``: ``foreground``, ``nonoccluded``, ``disparity_noc``)."""

    name: str
    left: Path
    right: Path
    disparity: Path | None = None
    extras: Mapping[str, Path] = field(default_factory=dict)


class StereoDataset(Dataset):
    """A list of :class:`StereoSample` loaded as ``(left, right, disparity, valid)`` tensors."""

    def __init__(self, samples: Sequence[StereoSample], transform: Transform | None = None) -> None:
        self.samples = list(samples)
        self.transform = transform

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        sample = _load_sample(self.samples[index])
        return tuple(self.transform(*sample)) if self.transform else sample

    def sample_info(self, index: int) -> dict[str, Any]:
        """Name and paths of frame ``index`` plus its extra ground truth arrays (untransformed)."""
        sample = self.samples[index]
        info: dict[str, Any] = {"name": sample.name, "left": sample.left, "right": sample.right,
                                "disparity": sample.disparity}
        info.update({key: _EXTRA_READERS[key](path) for key, path in sample.extras.items()})
        return info

    def frames_without(self, key: str, indices: Sequence[int] | None = None) -> list[str]:
        """Names of the frames with ground truth (of ``indices``, default all) that have no ``key``
        extra file (``foreground``, ``nonoccluded``, ``disparity_noc``); nothing is read."""
        chosen = [self.samples[i] for i in (range(len(self.samples)) if indices is None else indices)]
        return [s.name for s in chosen if s.disparity is not None and key not in s.extras]


def _load_sample(sample: StereoSample) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Read one frame's files as ``(left, right, disparity, valid)`` tensors."""
    left, right = _image_tensor(sample.left), _image_tensor(sample.right)
    if left.shape != right.shape:
        raise InputError(f"{sample.name}: left {tuple(left.shape[1:])} and right {tuple(right.shape[1:])} "
                         "images differ in size")
    if sample.disparity is None:
        size = left.shape[1:]
        return left, right, torch.zeros(size, dtype=torch.float32), torch.zeros(size, dtype=torch.bool)
    disparity, valid = read_disparity(sample.disparity)
    if disparity.shape != tuple(left.shape[1:]):
        raise InputError(f"{sample.name}: disparity {disparity.shape} does not match the image size "
                         f"{tuple(left.shape[1:])}")
    return left, right, torch.from_numpy(disparity), torch.from_numpy(valid)


def _image_tensor(path: Path) -> torch.Tensor:
    return torch.from_numpy(to_float_rgb(path)).permute(2, 0, 1).contiguous()


def choice(value: str, allowed: Sequence[str], what: str) -> str:
    """``value`` if it is one of ``allowed``, else a one-line error naming the ``what`` and the choices."""
    if value not in allowed:
        raise InputError(f"unknown {what} {value!r}: expected one of {', '.join(map(repr, allowed))}")
    return value


def existing_root(root: PathLike, dataset: str) -> Path:
    """``root`` as a Path if it is a folder, else a one-line error naming the ``dataset``."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{dataset} root not found (or not a directory): {root}")
    return root


def require_samples(samples: list[StereoSample], root: Path, expected: str) -> list[StereoSample]:
    """``samples`` if any were found, else a one-line error saying what was ``expected`` under ``root``."""
    if not samples:
        raise InputError(f"found no pairs under {root}, expected {expected}")
    return samples


def child_dir(root: Path, name: str) -> Path | None:
    """``root/name`` matched case-insensitively, or None."""
    if (root / name).is_dir():
        return root / name
    matches = [child for child in root.iterdir() if child.is_dir() and child.name.lower() == name.lower()]
    return matches[0] if matches else None


def optional_file(path: Path) -> Path | None:
    """``path`` if it is a file, else None."""
    return path if path.is_file() else None


def existing_extras(**paths: Path | None) -> dict[str, Path]:
    """The extra ground-truth files (:class:`StereoSample` ``extras``) among ``paths`` that exist."""
    return {key: path for key, path in paths.items() if path is not None and path.is_file()}
