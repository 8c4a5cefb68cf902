"""Textures glued on surfaces, and the photographs they may come from.

A :class:`Texture` is an image plus an affine map from left-frame surface coordinates ``(x, y)`` to
texture pixels. Both views sample it at the same surface points, which is what makes the rendered
pair exactly consistent.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import torch
import torch.nn.functional as F

TEXTURE_SIZE = 256


@lru_cache(maxsize=None)
def _photo(name: str) -> np.ndarray:
    """A scikit-image photograph as float32 H×W×3 in [0, 1] (gray ones replicated)."""
    import skimage.data

    image = np.asarray(getattr(skimage.data, name)(), dtype=np.float32) / 255.0
    return np.repeat(image[..., None], 3, axis=2) if image.ndim == 2 else image[..., :3]


@lru_cache(maxsize=None)
def photo_pyramid(name: str) -> tuple[np.ndarray, ...]:
    """:func:`_photo` and its successive halvings, down to about 64 px (cheap crops at any size)."""
    levels = [_photo(name)]
    while min(levels[-1].shape[:2]) >= 128:
        levels.append(cv2.pyrDown(levels[-1]))
    return tuple(levels)


@dataclass(frozen=True)
class Texture:
    """An image glued on a surface: ``(u, v) = matrix @ (x, y, 1)`` in texture pixels, mirrored
    beyond its edges. ``image`` is float32 ``[H, W, 3]``."""

    image: np.ndarray
    matrix: np.ndarray

    def __post_init__(self) -> None:
        planes = torch.from_numpy(np.ascontiguousarray(self.image.transpose(2, 0, 1), np.float32))[None]
        object.__setattr__(self, "_planes", planes)

    def sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear colours ``[N, 3]`` at surface points ``(x, y)`` (left-frame coordinates)."""
        return self.sample_planes(x, y).T

    def sample_planes(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`sample` as colour planes ``[3, N]``."""
        height, width = self.image.shape[:2]
        u = self.matrix[0, 0] * x + self.matrix[0, 1] * y + self.matrix[0, 2]
        v = self.matrix[1, 0] * x + self.matrix[1, 1] * y + self.matrix[1, 2]
        # grid_sample (align_corners) addresses pixel centres as [-1, 1]; reflection mirrors at them.
        grid = np.empty((np.size(x), 2), np.float32)
        grid[:, 0], grid[:, 1] = u / ((width - 1) / 2) - 1, v / ((height - 1) / 2) - 1
        colors = F.grid_sample(self._planes, torch.from_numpy(grid).view(1, 1, -1, 2), mode="bilinear",
                               padding_mode="reflection", align_corners=True)
        return colors[0, :, 0].numpy()


def glue(rng: np.random.Generator, texture: np.ndarray, angle: float, scale: float) -> Texture:
    """Glue ``texture`` rotated by ``angle``, at ``scale`` texture px per image px, at a random offset
    within the texture."""
    cos, sin = scale * np.cos(angle), scale * np.sin(angle)
    size = texture.shape[0]
    matrix = np.array([[cos, -sin, rng.uniform(0, size)], [sin, cos, rng.uniform(0, size)]])
    return Texture(texture, matrix)


def log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    """A draw uniform in log between ``low`` and ``high``."""
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def random_texture_map(rng: np.random.Generator, texture: np.ndarray,
                       scale_range: tuple[float, float] = (0.3, 1.5)) -> Texture:
    """Glue ``texture`` with a random rotation and a log-uniform scale in ``scale_range``."""
    angle = rng.uniform(0, 2 * np.pi)
    return glue(rng, texture, angle, log_uniform(rng, *scale_range))
