"""Resolving batch inputs into named stereo pairs.

Sources: two files, two folders matched by file name, two globs, a list file, a side-by-side image,
and stereo video (two files, or one side-by-side file) read with OpenCV. Each pair gets a ``name``
(the left file's stem, or ``<video>_<frame>``) from which output file names are made.
"""
from __future__ import annotations

import glob
import os
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence, Union

import numpy as np

from .errors import InputError

__all__ = [
    "IMAGE_EXTENSIONS",
    "StereoPair",
    "VideoPairs",
    "pairs_from_paths",
    "pairs_from_folders",
    "pairs_from_globs",
    "pairs_from_list",
    "pairs_from_side_by_side",
    "split_side_by_side",
]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")

ImageSource = Union[str, os.PathLike, np.ndarray]


@dataclass(frozen=True)
class StereoPair:
    """A left/right pair (file paths or decoded H×W×C arrays) and the name its outputs get."""

    name: str
    left: ImageSource
    right: ImageSource


def _require_unique(pairs: list[StereoPair], origin: str) -> list[StereoPair]:
    if not pairs:
        raise InputError(f"{origin}: no stereo pairs found")
    seen: dict[str, StereoPair] = {}
    for pair in pairs:
        if pair.name in seen:
            raise InputError(
                f"{origin}: {seen[pair.name].left} and {pair.left} would both write outputs named "
                f"{pair.name!r}; rename one of them"
            )
        seen[pair.name] = pair
    return pairs


def _stem(path: ImageSource) -> str:
    return Path(path).stem


def _images_in(folder: Path) -> dict[str, Path]:
    if not folder.is_dir():
        raise InputError(f"not a folder: {folder}")
    return {p.stem: p for p in sorted(folder.iterdir()) if p.suffix.lower() in IMAGE_EXTENSIONS}


def pairs_from_folders(left_dir: str | os.PathLike, right_dir: str | os.PathLike) -> list[StereoPair]:
    """Pair the images of two folders by file stem (``image_2/000000_10.png`` ↔ ``image_3/000000_10.png``)."""
    left_images, right_images = _images_in(Path(left_dir)), _images_in(Path(right_dir))
    if not left_images:
        raise InputError(f"no images ({', '.join(IMAGE_EXTENSIONS)}) in folder {left_dir}")
    unmatched = sorted(set(left_images) ^ set(right_images))
    if unmatched:
        shown = ", ".join(unmatched[:5]) + (" …" if len(unmatched) > 5 else "")
        raise InputError(
            f"{len(unmatched)} image name(s) are in only one of {left_dir} and {right_dir}: {shown}"
        )
    pairs = [StereoPair(name, left_images[name], right_images[name]) for name in sorted(left_images)]
    return _require_unique(pairs, f"folders {left_dir}, {right_dir}")


def pairs_from_paths(left: str | os.PathLike, right: str | os.PathLike) -> list[StereoPair]:
    """One pair from two image files, or all pairs of two folders (see :func:`pairs_from_folders`)."""
    left, right = Path(left), Path(right)
    for path in (left, right):
        if not path.exists():
            raise InputError(f"no such file or folder: {path}")
    if left.is_dir() and right.is_dir():
        return pairs_from_folders(left, right)
    if left.is_dir() or right.is_dir():
        raise InputError(f"give two image files or two folders, not one of each: {left}, {right}")
    return [StereoPair(left.stem, left, right)]


def pairs_from_globs(left_glob: str, right_glob: str) -> list[StereoPair]:
    """Pair the sorted matches of two glob patterns one to one (quote them for the shell)."""
    lefts, rights = sorted(glob.glob(left_glob)), sorted(glob.glob(right_glob))
    if not lefts or not rights:
        empty = left_glob if not lefts else right_glob
        raise InputError(f"the pattern {empty!r} matches no files")
    if len(lefts) != len(rights):
        raise InputError(
            f"{left_glob!r} matches {len(lefts)} files but {right_glob!r} matches {len(rights)}"
        )
    pairs = [StereoPair(_stem(l), Path(l), Path(r)) for l, r in zip(lefts, rights)]
    return _require_unique(pairs, "globs")


def pairs_from_list(list_file: str | os.PathLike) -> list[StereoPair]:
    """Pairs from a text file of ``LEFT RIGHT [ignored columns]`` lines.

    Relative paths are relative to the list file's folder; blank lines and ``#`` comments are skipped;
    quote paths with spaces. Extra columns (e.g. a ground-truth disparity) are ignored.
    """
    list_file = Path(list_file)
    if not list_file.is_file():
        raise InputError(f"list file not found: {list_file}")
    pairs = []
    for number, line in enumerate(list_file.read_text().splitlines(), 1):
        try:
            fields = shlex.split(line, comments=True)
        except ValueError as exc:
            raise InputError(f"{list_file}:{number}: cannot parse the line ({exc})") from None
        if not fields:
            continue
        if len(fields) < 2:
            raise InputError(f"{list_file}:{number}: expected 'LEFT RIGHT', got {line.strip()!r}")
        left, right = (list_file.parent / field for field in fields[:2])
        pairs.append(StereoPair(left.stem, left, right))
    return _require_unique(pairs, f"list file {list_file}")


def split_side_by_side(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split an H×W(×C) side-by-side image (left view on the left) into its two halves."""
    image = np.asarray(image)
    if image.ndim < 2 or image.shape[1] < 2:
        raise InputError(f"a side-by-side image needs at least 2 columns, got shape {image.shape}")
    if image.shape[1] % 2:
        raise InputError(f"a side-by-side image must have an even width, got {image.shape[1]} px")
    half = image.shape[1] // 2
    return image[:, :half], image[:, half:]


def pairs_from_side_by_side(path: str | os.PathLike) -> list[StereoPair]:
    """The pair stored in one side-by-side image file."""
    from .io import read_image

    left, right = split_side_by_side(read_image(path))
    return [StereoPair(Path(path).stem, left, right)]


def _open_video(path: str | os.PathLike):
    import cv2

    if not Path(path).is_file():
        raise InputError(f"video not found: {path}")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise InputError(f"cannot read video {path} (not a video, or a codec OpenCV lacks)")
    return capture


def _frame_count(capture, path) -> int:
    import cv2

    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    if count <= 0:
        raise InputError(f"video {path} has no frames that OpenCV can read")
    return count


class VideoPairs:
    """Stereo pairs from video frames: two videos (left, right), or one side-by-side video.

    ``len()`` is the frame count the container reports; frames are decoded lazily while iterating.
    """

    def __init__(self, videos: Sequence[str | os.PathLike]):
        if len(videos) not in (1, 2):
            raise InputError(f"give one side-by-side video or two videos, got {len(videos)}")
        self.videos = [Path(v) for v in videos]
        counts = []
        for video in self.videos:
            capture = _open_video(video)
            counts.append(_frame_count(capture, video))
            capture.release()
        if len(set(counts)) > 1:
            raise InputError(f"the videos have different frame counts: {counts[0]} vs {counts[1]}")
        self.count = counts[0]

    def __len__(self) -> int:
        return self.count

    def names(self) -> list[str]:
        """The output names of all frames, ``<left video stem>_<frame index, 6 digits>``."""
        return [f"{self.videos[0].stem}_{index:06d}" for index in range(self.count)]

    def __iter__(self) -> Iterator[StereoPair]:
        import cv2

        captures = [_open_video(video) for video in self.videos]
        try:
            for index, name in enumerate(self.names()):
                decoded = [capture.read() for capture in captures]
                if not all(ok for ok, _ in decoded):
                    if index == 0:
                        raise InputError(f"cannot decode the first frame of {self.videos[0]}")
                    return  # the container over-reported its frame count
                frames = [cv2.cvtColor(frame, cv2.COLOR_BGR2RGB) for _, frame in decoded]
                left, right = frames if len(frames) == 2 else split_side_by_side(frames[0])
                yield StereoPair(name, left, right)
        finally:
            for capture in captures:
                capture.release()
