"""The first generator's textures (``generator="v1"``), kept draw for draw so its scenes reproduce.

Half photo crops, half procedural patterns (fractal noise, stripes, checkers and the low-texture
gradient and flat patterns), each a blend of two random colours.
"""
from __future__ import annotations

import cv2
import numpy as np

from .texture import TEXTURE_SIZE, _photo

# Photographs shipped inside scikit-image (no download). ``stereo_motorcycle`` is deliberately
# absent: that real pair is the held-out test of models trained on these scenes.
COLOR_PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "immunohistochemistry", "hubble_deep_field")
GRAY_PHOTOS = ("camera", "coins", "moon", "page", "text", "brick", "grass", "gravel", "clock", "cell")


def noise_octaves(rng: np.random.Generator, size: int) -> np.ndarray:
    """Fractal value noise: random grids of growing resolution, smoothly up-sampled and summed."""
    total = np.zeros((size, size), np.float32)
    for octave in range(int(rng.integers(2, 7))):
        cells = 2 ** (octave + 2)
        grid = rng.random((cells, cells), dtype=np.float32)
        total += cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC) * 0.6**octave
    return total


def directional_coordinate(rng: np.random.Generator, size: int) -> np.ndarray:
    """Pixel coordinate along a random direction (for stripes and gradients)."""
    angle = rng.uniform(0, np.pi)
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float32)
    return xs * np.cos(angle) + ys * np.sin(angle)


def _stripes(rng: np.random.Generator, size: int) -> np.ndarray:
    wave = np.sin(directional_coordinate(rng, size) * (2 * np.pi / rng.uniform(3, 40)))
    return (wave > 0).astype(np.float32) if rng.random() < 0.5 else wave


def _checker(rng: np.random.Generator, size: int) -> np.ndarray:
    ys, xs = np.mgrid[0:size, 0:size]
    cell = int(rng.integers(3, 33))
    return ((xs // cell + ys // cell) % 2).astype(np.float32)


def gradient(rng: np.random.Generator, size: int) -> np.ndarray:
    """A smooth ramp: a low-texture region, the hard case for matching."""
    return directional_coordinate(rng, size) + rng.normal(0, 0.3, (size, size)).astype(np.float32)


def flat(rng: np.random.Generator, size: int) -> np.ndarray:
    """Almost textureless: faint sensor-like noise only."""
    return rng.normal(0, 1, (size, size)).astype(np.float32)


# Pattern makers with the range of colour contrast each is drawn with (low for low-texture ones).
TEXTURED = (
    (noise_octaves, (0.2, 0.9)),
    (_stripes, (0.2, 0.9)),
    (_checker, (0.2, 0.9)),
)
LOW_TEXTURE = (
    (gradient, (0.05, 0.5)),
    (flat, (0.01, 0.05)),
)
PROCEDURAL = TEXTURED + LOW_TEXTURE


def colorize(rng: np.random.Generator, pattern: np.ndarray, contrast: float) -> np.ndarray:
    """Map a pattern to a blend of two random colours (float32); ``contrast`` bounds their distance."""
    span = np.ptp(pattern)
    unit = (pattern - pattern.min()) / span if span > 0 else np.zeros_like(pattern)
    base = rng.uniform(0.05, 0.95, 3).astype(np.float32)
    other = np.clip(base + rng.uniform(-contrast, contrast, 3), 0, 1).astype(np.float32)
    return (base + unit[..., None] * (other - base)).astype(np.float32, copy=False)


def low_texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """A random low-texture pattern (gradient or flat), coloured with its low contrast."""
    make_pattern, contrast = LOW_TEXTURE[int(rng.integers(len(LOW_TEXTURE)))]
    return colorize(rng, make_pattern(rng, size), rng.uniform(*contrast))


def _photo_crop(rng: np.random.Generator, size: int) -> np.ndarray:
    """A random square crop of a scikit-image photograph, resized, sometimes tinted."""
    names = COLOR_PHOTOS + GRAY_PHOTOS
    photo = _photo(names[int(rng.integers(len(names)))])
    side = int(rng.integers(min(photo.shape[:2]) // 4, min(photo.shape[:2]) + 1))
    top = int(rng.integers(0, photo.shape[0] - side + 1))
    left = int(rng.integers(0, photo.shape[1] - side + 1))
    crop = cv2.resize(photo[top:top + side, left:left + side], (size, size), interpolation=cv2.INTER_AREA)
    if rng.random() < 0.5:
        crop = crop * rng.uniform(0.6, 1.4, 3).astype(np.float32)
    return np.clip(crop, 0, 1)


def make_texture_v1(
    rng: np.random.Generator, size: int = TEXTURE_SIZE, low_texture_p: float | None = None
) -> np.ndarray:
    """A random ``size``×``size``×3 float32 texture in [0, 1]: a photo crop or a procedural pattern.

    By default half are photo crops and half procedural patterns drawn uniformly (2 of the 5 are low
    texture). ``low_texture_p`` instead sets the probability of a low-texture pattern outright; the
    rest are photo crops or textured patterns.
    """
    if low_texture_p is None:
        if rng.random() < 0.5:
            return _photo_crop(rng, size)
        choices = PROCEDURAL
    elif rng.random() < low_texture_p:
        choices = LOW_TEXTURE
    elif rng.random() < 0.5:
        return _photo_crop(rng, size)
    else:
        choices = TEXTURED
    make_pattern, contrast = choices[int(rng.integers(len(choices)))]
    return colorize(rng, make_pattern(rng, size), rng.uniform(*contrast))
