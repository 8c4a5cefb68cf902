"""Readers of the benchmark datasets in their standard download layouts: Scene Flow, KITTI 2012 /
2015, Middlebury 2014 (MiddEval3) and ETH3D two-view."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ..errors import InputError
from .stereo_dataset import (PathLike, StereoDataset, StereoSample, Transform, child_dir, choice, existing_extras,
                             existing_root, optional_file, require_samples)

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
        root = existing_root(root, "Scene Flow")
        choice(split, ("train", "test"), "Scene Flow split")
        choice(pass_, ("finalpass", "cleanpass"), "Scene Flow pass")
        subsets = tuple(subsets or _SCENEFLOW_DEFAULT_SUBSETS[split])
        for subset in subsets:
            choice(subset, tuple(_SCENEFLOW_SUBSETS), "Scene Flow subset")
            if split == "test" and subset != "flyingthings3d":
                raise InputError(f"Scene Flow subset {subset!r} has no test split (only flyingthings3d)")
        samples = [s for subset in subsets for s in _sceneflow_samples(root, subset, split, pass_)]
        expected = (f"frames_{pass_}/ and disparity/ folders (under FlyingThings3D/, Driving/, Monkaa/ "
                    f"or merged) for subsets {', '.join(subsets)}")
        super().__init__(require_samples(samples, root, expected), transform)


def _sceneflow_samples(root: Path, subset: str, split: str, pass_: str) -> list[StereoSample]:
    folder, pattern = _SCENEFLOW_SUBSETS[subset]
    base = child_dir(root, folder) or root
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

# Validation frames of the released training scripts (reference README); ``train`` is the rest.
KITTI2015_VAL_FRAMES = (1, 6, 26, 38, 43, 49, 67, 81, 89, 109, 122, 129, 132, 141, 152, 159, 171, 179, 184, 187)
KITTI2012_VAL_FRAMES = tuple(range(180, 194))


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
        root = existing_root(root, layout.name)
        choice(split, _KITTI_SPLITS, f"{layout.name} split")
        choice(disparity, ("occ", "noc"), f"{layout.name} disparity")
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
        super().__init__(require_samples(samples, root, expected), transform)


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
    return StereoSample(left.stem, left, right, optional_file(occ if disparity == "occ" else noc),
                        existing_extras(disparity_noc=noc, foreground=object_map))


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
        extras = existing_extras(nonoccluded=gt_scene / "mask0nocc.png") if gt_scene else {}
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
        root = existing_root(root, "Middlebury 2014")
        root = child_dir(root, "MiddEval3") or root
        choice(resolution, MIDDLEBURY_RESOLUTIONS, "Middlebury resolution")
        choice(split, ("training", "additional", "test"), "Middlebury split")
        self.resolution = resolution
        names = [f"{split}{resolution}"] + (["additional"] if split == "additional" and resolution == "F" else [])
        scenes_dir = next((root / n for n in names if (root / n).is_dir()), root / names[0])
        samples = _scene_samples(scenes_dir, None if split == "test" else scenes_dir, ("disp0GT.pfm", "disp0.pfm"))
        expected = (f"{names[0]}/<scene>/im0.png, im1.png" + ("" if split == "test" else " and disp0GT.pfm")
                    + _other_resolutions(root, split, resolution))
        super().__init__(require_samples(samples, root, expected), transform)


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
        root = existing_root(root, "ETH3D")
        choice(split, ("train", "test"), "ETH3D split")
        if split == "test":
            samples = _scene_samples(root / "two_view_test", None, ())
            expected = "two_view_test/<scene>/im0.png, im1.png"
        else:
            gt_dir = root / "two_view_training_gt"
            images = root / "two_view_training"
            samples = _scene_samples(images, gt_dir if gt_dir.is_dir() else images, ("disp0GT.pfm",))
            expected = "two_view_training/<scene>/im0.png, im1.png and two_view_training_gt/<scene>/disp0GT.pfm"
        super().__init__(require_samples(samples, root, expected), transform)
