"""Readers of users' own data: a folder of ``left/``, ``right/`` and ``disp/`` images matched by
name, or a list file of ``left right [disparity]`` lines."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

from ..errors import InputError
from ..io import DISPARITY_EXTENSIONS
from .stereo_dataset import IMAGE_EXTENSIONS, PathLike, StereoDataset, StereoSample, Transform, existing_root, require_samples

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
        root = existing_root(root, "stereo folder")
        lefts = _select_names(_files_by_stem(root / left, IMAGE_EXTENSIONS), names, exclude, root / left)
        rights = _files_by_stem(root / right, IMAGE_EXTENSIONS)
        disparities = _files_by_stem(root / disparity, DISPARITY_EXTENSIONS) if (root / disparity).is_dir() else None
        _require_matches(lefts, rights, root / right, "right image")
        if disparities is not None:
            _require_matches(lefts, disparities, root / disparity, "disparity")
        samples = [StereoSample(stem, path, rights[stem], disparities[stem] if disparities is not None else None)
                   for stem, path in sorted(lefts.items())]
        expected = f"images in {left}/ and {right}/ matched by name (optional {disparity}/)"
        super().__init__(require_samples(samples, root, expected), transform)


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
        super().__init__(require_samples(samples, list_file, "lines 'left right [disparity]'"), transform)


def _list_sample(line: str, number: int, list_file: Path, base: Path) -> StereoSample:
    fields = line.split("#", 1)[0].split()
    if len(fields) not in (2, 3):
        raise InputError(f"{list_file} line {number}: expected 'left right [disparity]', got {len(fields)} fields")
    paths = [base / f for f in fields]
    for path in paths:
        if not path.is_file():
            raise InputError(f"{list_file} line {number}: file not found: {path}")
    return StereoSample(paths[0].stem, paths[0], paths[1], paths[2] if len(paths) == 3 else None)
