"""Stereo datasets in their standard download layouts, plus folders and list files of users' own data.

Every dataset yields ``(left, right, disparity, valid)``: float32 ``[3,H,W]`` images in [0, 1]
(ImageNet normalisation is a transform), float32 ``[H,W]`` disparity and bool ``[H,W]`` valid mask.
Frames without ground truth (test splits) give zero disparity and an all-False mask.
``sample_info(index)`` gives a frame's name and paths, and the extra ground truth that benchmark
metrics need, at the file's own size: ``foreground`` (KITTI 2015 ``obj_map > 0``, for D1-fg/bg),
``nonoccluded`` (Middlebury / ETH3D ``mask0nocc == 255``) and ``disparity_noc`` (KITTI ``disp_noc``).
"""
from __future__ import annotations

import inspect
from typing import Any

from ..errors import InputError
from .benchmarks import ETH3D, KITTI2012, KITTI2012_VAL_FRAMES, KITTI2015, KITTI2015_VAL_FRAMES, Middlebury2014, SceneFlow
from .stereo_dataset import PathLike, StereoDataset, StereoSample
from .user_data import StereoFolder, StereoList

__all__ = [
    "StereoSample",
    "StereoDataset",
    "SceneFlow",
    "KITTI2012",
    "KITTI2015",
    "Middlebury2014",
    "ETH3D",
    "StereoFolder",
    "StereoList",
    "create_dataset",
    "list_datasets",
    "KITTI2012_VAL_FRAMES",
    "KITTI2015_VAL_FRAMES",
]

_DATASETS: dict[str, type[StereoDataset]] = {
    "sceneflow": SceneFlow,
    "kitti2012": KITTI2012,
    "kitti2015": KITTI2015,
    "middlebury2014": Middlebury2014,
    "eth3d": ETH3D,
    "folder": StereoFolder,
    "list": StereoList,
}


def list_datasets() -> list[str]:
    """Names accepted by :func:`create_dataset`."""
    return sorted(_DATASETS)


def create_dataset(name: str, root: PathLike, split: str | None = None, **kwargs: Any) -> StereoDataset:
    """Build a dataset by name (see :func:`list_datasets`); ``root`` is the list file for ``list``.

    ``split`` (None: the dataset's default) and ``kwargs`` (e.g. ``transform``, ``pass_``,
    ``resolution``) are passed to the dataset class; unknown names are a one-line InputError.
    """
    cls = _DATASETS.get(name.lower())
    if cls is None:
        raise InputError(f"unknown dataset {name!r}: expected one of {', '.join(list_datasets())}")
    if split is not None:
        kwargs["split"] = split
    accepted = set(inspect.signature(cls.__init__).parameters) - {"self"}
    unknown = sorted(set(kwargs) - accepted)
    if unknown:
        raise InputError(f"dataset {name!r} does not take {', '.join(unknown)}; it takes "
                         f"{', '.join(sorted(accepted - {'root', 'list_file'}))}")
    return cls(root, **kwargs)
