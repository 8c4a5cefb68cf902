"""Photographs laid over the surfaces of a scene (``photo_p``): the detail of real images — shadows,
foliage, clutter, edges that are not depth edges — which painted textures lack.

Each chosen layer's texture is multiplied by a patch of a photograph, taken in the texture's own
pixels and divided by its mean colour: the painted structure (dark glass, lane lines, tail lights)
and colours stay, the photo adds its relative detail. Both views still sample the same surface
points, so the pair stays exactly consistent and the ground truth is unchanged.
"""
from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from .patterns import PHOTOS
from .scene import Layer
from .texture import Texture, log_uniform, photo_pyramid

PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".bmp", ".tif", ".tiff")
MAX_SIDE = 1280  # px: the longer side of a photo in the bank (memory: the bank lives in every loader worker)
PHOTO_SCALE = (0.5, 2.0)  # photo px per texture px, log-uniform
CONTRAST = (0.5, 1.0)  # the exponent of the photo's relative detail


def photo_bank(directory: str | None = None, exclude: Sequence[str] = ()) -> tuple[np.ndarray, ...]:
    """uint8 RGB photographs ``[H, W, 3]``: every image in ``directory`` (sorted by name) whose file
    stem is not in ``exclude``, the longer side reduced to at most :data:`MAX_SIDE` px; None: the
    bundled scikit-image photographs of the v2 texture bank (:data:`~.patterns.PHOTOS`). Read once
    per process for each folder and exclusion."""
    return _cached_bank(None if directory is None else str(directory), frozenset(exclude))


@lru_cache(maxsize=4)
def _cached_bank(directory: str | None, exclude: frozenset[str]) -> tuple[np.ndarray, ...]:
    if directory is None:
        return tuple((photo_pyramid(name)[0] * 255).round().astype(np.uint8) for name in PHOTOS)
    folder = Path(directory)
    if not folder.is_dir():
        raise ValueError(f"photo_dir is not a folder: {directory}")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in PHOTO_SUFFIXES and p.stem not in exclude)
    if not files:
        raise ValueError(f"photo_dir has no images ({', '.join(PHOTO_SUFFIXES)}) outside photo_exclude: {directory}")
    return tuple(_read_photo(path) for path in files)


def _read_photo(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"photo_dir: cannot read image {path}")
    factor = MAX_SIDE / max(image.shape[:2])
    if factor < 1:
        image = cv2.resize(image, None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(image[..., ::-1])


def photo_patch(rng: np.random.Generator, bank: tuple[np.ndarray, ...], height: int, width: int) -> np.ndarray:
    """A float32 ``[height, width, 3]`` patch in [0, 1] of a random photo of ``bank`` at a random
    position and scale (:data:`PHOTO_SCALE`, reduced so that the patch fits in the photo where the
    smallest does), mirrored where even that is larger than the photo."""
    photo = bank[int(rng.integers(len(bank)))]
    fitting = min(photo.shape[0] / height, photo.shape[1] / width)
    scale = min(log_uniform(rng, *PHOTO_SCALE), max(fitting, PHOTO_SCALE[0]))
    rows, cols = int(np.ceil(height * scale)), int(np.ceil(width * scale))
    pad_rows, pad_cols = max(0, rows - photo.shape[0]), max(0, cols - photo.shape[1])
    if pad_rows or pad_cols:
        photo = np.pad(photo, ((0, pad_rows), (0, pad_cols), (0, 0)), mode="symmetric")
    top = int(rng.integers(0, photo.shape[0] - rows + 1))
    left = int(rng.integers(0, photo.shape[1] - cols + 1))
    crop = photo[top:top + rows, left:left + cols]
    interpolation = cv2.INTER_AREA if scale > 1 else cv2.INTER_LINEAR
    patch = cv2.resize(crop, (width, height), interpolation=interpolation)
    return patch.reshape(height, width, 3).astype(np.float32) / np.float32(255)


def relative_detail(patch: np.ndarray, contrast: float) -> np.ndarray:
    """``(patch / its mean colour) ** contrast``: the photo's detail around 1, its colour cast removed."""
    mean = patch.reshape(-1, 3).mean(axis=0)
    return np.power(patch / np.maximum(mean, 1e-3) + 1e-3, np.float32(contrast), dtype=np.float32)


def with_photo(rng: np.random.Generator, layer: Layer, bank: tuple[np.ndarray, ...]) -> Layer:
    """``layer`` with its texture multiplied by the relative detail of a :func:`photo_patch`
    (contrast :data:`CONTRAST`); its outline, disparity, opacity and reflection unchanged."""
    image = np.asarray(layer.texture.image, np.float32)
    detail = relative_detail(photo_patch(rng, bank, *image.shape[:2]), float(rng.uniform(*CONTRAST)))
    textured = np.clip(image * detail, 0, 1)
    return replace(layer, texture=Texture(textured, layer.texture.matrix))


def with_photo_textures(rng: np.random.Generator, layers: list[Layer], bank: tuple[np.ndarray, ...],
                        photo_p: float) -> list[Layer]:
    """``layers`` with each one photo-textured (:func:`with_photo`) with probability ``photo_p``."""
    return [with_photo(rng, layer, bank) if rng.random() < photo_p else layer for layer in layers]
