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
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import InputError
from ..io import DISPARITY_EXTENSIONS, read_disparity, read_kitti_foreground, read_mask, to_float_rgb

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

PathLike = str | os.PathLike
Transform = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor, ...]]
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".tif", ".tiff", ".webp")

# Validation frames of the released training scripts (reference README); ``train`` is the rest.
KITTI2015_VAL_FRAMES = (1, 6, 26, 38, 43, 49, 67, 81, 89, 109, 122, 129, 132, 141, 152, 159, 171, 179, 184, 187)
KITTI2012_VAL_FRAMES = tuple(range(180, 194))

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


# ----------------------------------------------------------------------------- helpers

def _choice(value: str, allowed: Sequence[str], what: str) -> str:
    if value not in allowed:
        raise InputError(f"unknown {what} {value!r}: expected one of {', '.join(map(repr, allowed))}")
    return value


def _existing_root(root: PathLike, dataset: str) -> Path:
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{dataset} root not found (or not a directory): {root}")
    return root


def _require_samples(samples: list[StereoSample], root: Path, expected: str) -> list[StereoSample]:
    if not samples:
        raise InputError(f"found no pairs under {root}, expected {expected}")
    return samples


def _child_dir(root: Path, name: str) -> Path | None:
    """``root/name`` matched case-insensitively, or None."""
    if (root / name).is_dir():
        return root / name
    matches = [child for child in root.iterdir() if child.is_dir() and child.name.lower() == name.lower()]
    return matches[0] if matches else None


def _optional(path: Path) -> Path | None:
    return path if path.is_file() else None


def _extras(**paths: Path | None) -> dict[str, Path]:
    return {key: path for key, path in paths.items() if path is not None and path.is_file()}


# ----------------------------------------------------------------------------- Scene Flow

# subset -> (folder name in the download layout, pattern of left images under frames_<pass>/).
# In a merged root (all three subsets under one frames_<pass>/) the patterns do not overlap.
_SCENEFLOW_SUBSETS = {
    "flyingthings3d": ("FlyingThings3D", "{split}/*/*/left/*.png"),
    "driving": ("Driving", "*_focallength/*/*/left/*.png"),
    "monkaa": ("Monkaa", "*/left/*.png"),
}
_SCENEFLOW_DEFAULT_SUBSETS = {"train": ("flyingthings3d", "driving", "monkaa"), "test": ("flyingthings3d",)}


class SceneFlow(StereoDataset):
    """Scene Flow: train = FlyingThings3D TRAIN + Driving + Monkaa, test = FlyingThings3D TEST.

    ``root`` holds ``FlyingThings3D/``, ``Driving/`` and ``Monkaa/`` (each with ``frames_<pass>/``
    and ``disparity/``), or all three merged into one ``frames_<pass>/`` + ``disparity/``.
    """

    def __init__(self, root: PathLike, split: str = "train", pass_: str = "finalpass",
                 subsets: Sequence[str] | None = None, transform: Transform | None = None) -> None:
        root = _existing_root(root, "Scene Flow")
        _choice(split, ("train", "test"), "Scene Flow split")
        _choice(pass_, ("finalpass", "cleanpass"), "Scene Flow pass")
        subsets = tuple(subsets or _SCENEFLOW_DEFAULT_SUBSETS[split])
        for subset in subsets:
            _choice(subset, tuple(_SCENEFLOW_SUBSETS), "Scene Flow subset")
            if split == "test" and subset != "flyingthings3d":
                raise InputError(f"Scene Flow subset {subset!r} has no test split (only flyingthings3d)")
        samples = [s for subset in subsets for s in _sceneflow_samples(root, subset, split, pass_)]
        expected = (f"frames_{pass_}/ and disparity/ folders (under FlyingThings3D/, Driving/, Monkaa/ "
                    f"or merged) for subsets {', '.join(subsets)}")
        super().__init__(_require_samples(samples, root, expected), transform)


def _sceneflow_samples(root: Path, subset: str, split: str, pass_: str) -> list[StereoSample]:
    folder, pattern = _SCENEFLOW_SUBSETS[subset]
    base = _child_dir(root, folder) or root
    frames = base / f"frames_{pass_}"
    samples = []
    for left in sorted(frames.glob(pattern.format(split=split.upper()))):
        relative = left.relative_to(frames)
        right = left.parent.parent / "right" / left.name
        disparity = (base / "disparity" / relative).with_suffix(".pfm")
        if right.is_file() and disparity.is_file():
            samples.append(StereoSample(f"{subset}/{relative.with_suffix('').as_posix()}", left, right, disparity))
    return samples


# ----------------------------------------------------------------------------- KITTI

@dataclass(frozen=True)
class _KittiLayout:
    name: str
    left: str
    right: str
    disparity_occ: str
    disparity_noc: str
    val_frames: tuple[int, ...]
    object_map: str | None = None


_KITTI2015 = _KittiLayout("KITTI 2015", "image_2", "image_3", "disp_occ_0", "disp_noc_0", KITTI2015_VAL_FRAMES,
                          "obj_map")
_KITTI2012 = _KittiLayout("KITTI 2012", "colored_0", "colored_1", "disp_occ", "disp_noc", KITTI2012_VAL_FRAMES)
_KITTI_SPLITS = ("train", "val", "all", "test")


class _KITTI(StereoDataset):
    layout: _KittiLayout

    def __init__(self, root: PathLike, split: str = "train", disparity: str = "occ",
                 transform: Transform | None = None) -> None:
        """``split``: train (all training frames but the validation ones), val, all (training/) or
        test (testing/, no ground truth); ``disparity``: ``occ`` (all pixels) or ``noc`` ground truth."""
        layout = self.layout
        root = _existing_root(root, layout.name)
        _choice(split, _KITTI_SPLITS, f"{layout.name} split")
        _choice(disparity, ("occ", "noc"), f"{layout.name} disparity")
        folder = root / ("testing" if split == "test" else "training")
        samples = []
        for left in sorted((folder / layout.left).glob("*_10.png")):
            frame = _kitti_frame(left)
            if frame is None or (split in ("train", "val") and (frame in layout.val_frames) != (split == "val")):
                continue
            samples.append(_kitti_sample(folder, left, layout, split != "test", disparity))
        samples = [s for s in samples if s.right.is_file() and (split == "test" or s.disparity is not None)]
        expected = f"{folder.name}/{layout.left}/NNNNNN_10.png with {layout.right}/" + (
            "" if split == "test" else f" and {layout.disparity_occ if disparity == 'occ' else layout.disparity_noc}/")
        super().__init__(_require_samples(samples, root, expected), transform)


def _kitti_frame(path: Path) -> int | None:
    """Frame number of a ``NNNNNN_10.png`` file (the first image of a KITTI pair), else None."""
    number = path.name.removesuffix("_10.png")
    return int(number) if number.isdigit() else None


def _kitti_sample(folder: Path, left: Path, layout: _KittiLayout, has_gt: bool, disparity: str) -> StereoSample:
    right = folder / layout.right / left.name
    if not has_gt:
        return StereoSample(left.stem, left, right)
    noc = folder / layout.disparity_noc / left.name
    occ = folder / layout.disparity_occ / left.name
    object_map = folder / layout.object_map / left.name if layout.object_map else None
    return StereoSample(left.stem, left, right, _optional(occ if disparity == "occ" else noc),
                        _extras(disparity_noc=noc, foreground=object_map))


class KITTI2015(_KITTI):
    """KITTI 2015: ``training|testing/image_2, image_3, disp_occ_0, disp_noc_0, obj_map`` (``_10`` frames)."""

    layout = _KITTI2015


class KITTI2012(_KITTI):
    """KITTI 2012: ``training|testing/colored_0, colored_1, disp_occ, disp_noc`` (``_10`` frames)."""

    layout = _KITTI2012


# ----------------------------------------------------------------------------- Middlebury, ETH3D

def _scene_samples(scenes_dir: Path, gt_dir: Path | None, gt_names: Sequence[str]) -> list[StereoSample]:
    """Scenes ``<scene>/im0.png, im1.png`` with ground truth ``<gt_dir>/<scene>/<gt name>``
    and ``mask0nocc.png`` (``gt_dir`` None: no ground truth)."""
    samples = []
    for scene in sorted(p for p in scenes_dir.glob("*") if (p / "im0.png").is_file() and (p / "im1.png").is_file()):
        gt_scene = gt_dir / scene.name if gt_dir else None
        disparity = next((gt_scene / n for n in gt_names if (gt_scene / n).is_file()), None) if gt_scene else None
        if gt_scene and disparity is None:
            continue
        extras = _extras(nonoccluded=gt_scene / "mask0nocc.png") if gt_scene else {}
        samples.append(StereoSample(scene.name, scene / "im0.png", scene / "im1.png", disparity, extras))
    return samples


MIDDLEBURY_RESOLUTIONS = ("F", "H", "Q")


class Middlebury2014(StereoDataset):
    """Middlebury 2014 in the MiddEval3 layout: ``<split><resolution>/<scene>/im0.png, im1.png,
    disp0GT.pfm, mask0nocc.png, calib.txt`` (resolution F full, H half, Q quarter).

    Splits: ``training`` (15 scenes with ground truth), ``additional`` (the extra 2014 scenes, ground
    truth ``disp0GT.pfm`` or ``disp0.pfm``; with resolution F also ``additional/``) and ``test``.
    Defaults to half resolution, the one the reference evaluation uses; when its folder holds no
    scenes, the error names the resolutions that are there.
    """

    def __init__(self, root: PathLike, resolution: str = "H", split: str = "training",
                 transform: Transform | None = None) -> None:
        root = _existing_root(root, "Middlebury 2014")
        root = _child_dir(root, "MiddEval3") or root
        _choice(resolution, MIDDLEBURY_RESOLUTIONS, "Middlebury resolution")
        _choice(split, ("training", "additional", "test"), "Middlebury split")
        self.resolution = resolution
        names = [f"{split}{resolution}"] + (["additional"] if split == "additional" and resolution == "F" else [])
        scenes_dir = next((root / n for n in names if (root / n).is_dir()), root / names[0])
        samples = _scene_samples(scenes_dir, None if split == "test" else scenes_dir, ("disp0GT.pfm", "disp0.pfm"))
        expected = (f"{names[0]}/<scene>/im0.png, im1.png" + ("" if split == "test" else " and disp0GT.pfm")
                    + _other_resolutions(root, split, resolution))
        super().__init__(_require_samples(samples, root, expected), transform)


def _other_resolutions(root: Path, split: str, resolution: str) -> str:
    """The error's hint when ``<split><resolution>/`` has no scenes: the other resolutions present."""
    found = [r for r in MIDDLEBURY_RESOLUTIONS if r != resolution and (root / f"{split}{r}").is_dir()]
    if not found:
        return ""
    folders = ", ".join(f"{split}{r}/" for r in found)
    choices = " or ".join(found)
    return f"; found {folders} — pass --resolution {choices} (Python: resolution={found[0]!r})"


class ETH3D(StereoDataset):
    """ETH3D two-view: ``two_view_training/<scene>/im0.png, im1.png`` with ground truth in
    ``two_view_training_gt/<scene>/disp0GT.pfm, mask0nocc.png`` (or beside the images); test split
    ``two_view_test/`` (no ground truth)."""

    def __init__(self, root: PathLike, split: str = "train", transform: Transform | None = None) -> None:
        root = _existing_root(root, "ETH3D")
        _choice(split, ("train", "test"), "ETH3D split")
        if split == "test":
            samples = _scene_samples(root / "two_view_test", None, ())
            expected = "two_view_test/<scene>/im0.png, im1.png"
        else:
            gt_dir = root / "two_view_training_gt"
            images = root / "two_view_training"
            samples = _scene_samples(images, gt_dir if gt_dir.is_dir() else images, ("disp0GT.pfm",))
            expected = "two_view_training/<scene>/im0.png, im1.png and two_view_training_gt/<scene>/disp0GT.pfm"
        super().__init__(_require_samples(samples, root, expected), transform)


# ----------------------------------------------------------------------------- users' own data

class StereoFolder(StereoDataset):
    """Users' data as ``<root>/left/``, ``<root>/right/`` and optional ``<root>/disp/`` folders,
    matched by file name without extension (disparity as .pfm, KITTI .png or .npy).

    ``names`` keeps only those frames (e.g. a validation list), ``exclude`` drops them (the training
    rest); a name that is not in the folder is an error, so a typo cannot leak a scene into training.
    """

    def __init__(self, root: PathLike, left: str = "left", right: str = "right", disparity: str = "disp",
                 names: Sequence[str] | None = None, exclude: Sequence[str] = (),
                 transform: Transform | None = None) -> None:
        root = _existing_root(root, "stereo folder")
        lefts = _select_names(_files_by_stem(root / left, IMAGE_EXTENSIONS), names, exclude, root / left)
        rights = _files_by_stem(root / right, IMAGE_EXTENSIONS)
        disparities = _files_by_stem(root / disparity, DISPARITY_EXTENSIONS) if (root / disparity).is_dir() else None
        _require_matches(lefts, rights, root / right, "right image")
        if disparities is not None:
            _require_matches(lefts, disparities, root / disparity, "disparity")
        samples = [StereoSample(stem, path, rights[stem], disparities[stem] if disparities is not None else None)
                   for stem, path in sorted(lefts.items())]
        expected = f"images in {left}/ and {right}/ matched by name (optional {disparity}/)"
        super().__init__(_require_samples(samples, root, expected), transform)


def _select_names(files: dict[str, Path], names: Sequence[str] | None, exclude: Sequence[str],
                  folder: Path) -> dict[str, Path]:
    unknown = sorted((set(names or ()) | set(exclude)) - set(files))
    if unknown:
        raise InputError(f"{len(unknown)} frame name(s) not found in {folder}: {', '.join(unknown[:5])}")
    keep = set(files) if names is None else set(names)
    return {stem: path for stem, path in files.items() if stem in keep and stem not in set(exclude)}


def _files_by_stem(folder: Path, extensions: Sequence[str]) -> dict[str, Path]:
    if not folder.is_dir():
        return {}
    return {p.stem: p for p in sorted(folder.iterdir()) if p.is_file() and p.suffix.lower() in extensions}


def _require_matches(lefts: dict[str, Path], others: dict[str, Path], folder: Path, what: str) -> None:
    missing = sorted(set(lefts) - set(others))
    if missing:
        raise InputError(f"{len(missing)} left image(s) have no {what} of the same name in {folder}, "
                         f"e.g. {lefts[missing[0]].name}")


class StereoList(StereoDataset):
    """Users' data listed one frame a line as ``left right [disparity]`` (``#`` starts a comment).

    Relative paths are taken from ``root`` (default: the list file's folder); paths cannot hold spaces.
    """

    def __init__(self, list_file: PathLike, root: PathLike | None = None, transform: Transform | None = None) -> None:
        list_file = Path(list_file)
        if not list_file.is_file():
            raise InputError(f"stereo list file not found: {list_file}")
        base = Path(root) if root is not None else list_file.parent
        samples = [_list_sample(line, number, list_file, base)
                   for number, line in enumerate(list_file.read_text().splitlines(), 1)
                   if line.split("#", 1)[0].strip()]
        super().__init__(_require_samples(samples, list_file, "lines 'left right [disparity]'"), transform)


def _list_sample(line: str, number: int, list_file: Path, base: Path) -> StereoSample:
    fields = line.split("#", 1)[0].split()
    if len(fields) not in (2, 3):
        raise InputError(f"{list_file} line {number}: expected 'left right [disparity]', got {len(fields)} fields")
    paths = [base / f for f in fields]
    for path in paths:
        if not path.is_file():
            raise InputError(f"{list_file} line {number}: file not found: {path}")
    return StereoSample(paths[0].stem, paths[0], paths[1], paths[2] if len(paths) == 3 else None)


# ----------------------------------------------------------------------------- factory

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
