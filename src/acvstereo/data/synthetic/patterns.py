"""The v2 texture bank: every surface gets real detail at the scale it is seen.

Photo crops (scikit-image's bundled photographs, random crop, scale and colour) and procedural
patterns (fractal / ridged / marbled noise, Voronoi cells, stripes and plaids, tiles and checkers,
text and scribbles, spots, gradients mixed with noise), mapped through random multi-colour palettes.
All get a fine band-limited grain, so no region is flat unless a low-texture pattern is drawn
(probability ``low_texture_p``).
"""
from __future__ import annotations

import string

import cv2
import numpy as np

from .patterns_v1 import directional_coordinate, low_texture
from .texture import photo_pyramid

# No ``stereo_motorcycle`` (the held-out real test pair) and none of the mostly black photographs.
COLOR_PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "immunohistochemistry")
GRAY_PHOTOS = ("camera", "coins", "page", "text", "brick", "grass", "gravel", "clock", "moon")
PHOTOS = COLOR_PHOTOS + GRAY_PHOTOS
PHOTO_P = 0.4
LOW_TEXTURE_P = 0.05
FONTS = (cv2.FONT_HERSHEY_SIMPLEX, cv2.FONT_HERSHEY_DUPLEX, cv2.FONT_HERSHEY_COMPLEX,
         cv2.FONT_HERSHEY_TRIPLEX, cv2.FONT_HERSHEY_SCRIPT_SIMPLEX, cv2.FONT_HERSHEY_PLAIN)
GLYPHS = string.ascii_letters + string.digits + "    .-/#&@"


def _unit(pattern: np.ndarray) -> np.ndarray:
    """``pattern`` stretched to [0, 1] (float32)."""
    return cv2.normalize(np.asarray(pattern, np.float32), None, 0, 1, cv2.NORM_MINMAX)


def fractal_noise(rng: np.random.Generator, size: int, finest: int = 2) -> np.ndarray:
    """Value noise summed over octaves from a few cells across down to ``finest`` texels per cell,
    built coarse to fine (each octave doubles the running sum's resolution, then adds its grid)."""
    persistence, weight = rng.uniform(0.45, 0.8), 1.0
    cells = 2 ** int(rng.integers(1, 4))
    total = np.zeros((cells, cells), np.float32)
    while True:
        total += rng.random((cells, cells), dtype=np.float32) * np.float32(weight)
        if cells * 2 > size // finest:
            return cv2.resize(total, (size, size), interpolation=cv2.INTER_CUBIC)
        cells, weight = cells * 2, weight * persistence
        total = cv2.resize(total, (cells, cells), interpolation=cv2.INTER_CUBIC)


def _noise(rng: np.random.Generator, size: int) -> np.ndarray:
    """Fractal noise, plain, ridged (creases) or marbled (noise-warped bands)."""
    noise = _unit(fractal_noise(rng, size))
    style = rng.integers(3)
    if style == 1:
        return 1 - np.abs(2 * noise - 1)
    if style == 2:
        bands = directional_coordinate(rng, size) * np.float32(2 * np.pi / rng.uniform(8, 64))
        return np.sin(bands + np.float32(rng.uniform(2, 8)) * noise)
    return noise


def _voronoi(rng: np.random.Generator, size: int) -> np.ndarray:
    """Cells of random value around random sites, shaded by the distance to the site, with dark
    borders half of the time."""
    count = max(4, int(rng.uniform(0.2, 3) * (size / 16) ** 2))
    sites = np.ones((size, size), np.uint8)
    sites[rng.integers(0, size, count), rng.integers(0, size, count)] = 0
    distance, labels = cv2.distanceTransformWithLabels(sites, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    values = rng.random(int(labels.max()) + 1, dtype=np.float32)
    cells = values[labels] + np.float32(rng.uniform(0, 0.6)) * distance / max(float(distance.max()), 1.0)
    if rng.random() < 0.5:
        border = np.zeros(labels.shape, bool)
        border[:, 1:] |= labels[:, 1:] != labels[:, :-1]
        border[1:] |= labels[1:] != labels[:-1]
        cells[cv2.dilate(border.astype(np.uint8), np.ones((2, 2), np.uint8)) > 0] = -0.3
    return cells


def _wave(rng: np.random.Generator, phase: np.ndarray) -> np.ndarray:
    """A periodic profile of ``phase`` (radians): sine, soft square or saw-tooth."""
    kind = rng.integers(3)
    if kind == 0:
        return np.sin(phase)
    if kind == 1:
        return np.tanh(np.float32(rng.uniform(2, 6)) * np.sin(phase))
    return (phase / np.float32(2 * np.pi)) % 1


def _stripes(rng: np.random.Generator, size: int) -> np.ndarray:
    """Stripes of random period and profile, sometimes wavy, sometimes crossed into a plaid."""
    total = np.zeros((size, size), np.float32)
    for _ in range(1 + int(rng.random() < 0.3)):
        phase = directional_coordinate(rng, size) * np.float32(2 * np.pi / rng.uniform(3, 32))
        if rng.random() < 0.4:
            phase += np.float32(rng.uniform(1, 6)) * _unit(fractal_noise(rng, size, finest=16))
        total += _wave(rng, phase)
    return total


def _tiles(rng: np.random.Generator, size: int) -> np.ndarray:
    """Tiles, bricks or a checker board: random-valued cells, rows sometimes staggered, with grout."""
    cell_w, cell_h = rng.integers(4, 49, 2)
    ys, xs = np.mgrid[0:size, 0:size]
    row = ys // cell_h
    shifted = xs + (row % 2) * (cell_w // 2) * (rng.random() < 0.5)
    col = shifted // cell_w
    if rng.random() < 0.3:
        cells = ((row + col) % 2).astype(np.float32)
    else:
        cells = rng.random((size // cell_h + 1, size // cell_w + 2), dtype=np.float32)[row, col]
    grout = int(rng.integers(0, 3))
    if grout:
        cells[(ys % cell_h < grout) | (shifted % cell_w < grout)] = np.float32(rng.uniform(-0.5, 1.5))
    return cells


def _strokes(rng: np.random.Generator, size: int) -> np.ndarray:
    """Text-like strokes: lines of random glyphs in random fonts, plus scribbled lines and arcs."""
    canvas = np.full((size, size), int(rng.integers(0, 256)), np.uint8)
    for _ in range(int(rng.integers(2, 9))):
        text = "".join(GLYPHS[i] for i in rng.integers(0, len(GLYPHS), int(rng.integers(4, 20))))
        origin = (int(rng.integers(-size // 4, size)), int(rng.integers(0, size + 8)))
        scale = float(rng.uniform(0.15, 1.2) * size / 128)
        cv2.putText(canvas, text, origin, FONTS[int(rng.integers(len(FONTS)))], scale,
                    int(rng.integers(0, 256)), int(rng.integers(1, 4)), cv2.LINE_AA)
    for _ in range(int(rng.integers(0, 12))):
        center = tuple(int(v) for v in rng.integers(0, size, 2))
        axes = tuple(int(v) for v in rng.integers(2, size // 2, 2))
        cv2.ellipse(canvas, center, axes, float(rng.uniform(0, 360)), 0, float(rng.uniform(30, 360)),
                    int(rng.integers(0, 256)), int(rng.integers(1, 4)), cv2.LINE_AA)
    return canvas.astype(np.float32)


def _spots(rng: np.random.Generator, size: int) -> np.ndarray:
    """Overlapping discs of random size and value (gravel, foliage, polka dots), 40–200 of them."""
    canvas = np.full((size, size), int(rng.integers(0, 256)), np.uint8)
    count = int(rng.integers(40, 201))
    largest = max(2, int(size * rng.uniform(0.7, 1.5) / np.sqrt(count)))
    for x, y, radius, value in zip(*rng.integers(0, size, (2, count)), rng.integers(1, largest + 1, count),
                                   rng.integers(0, 256, count)):
        cv2.circle(canvas, (int(x), int(y)), int(radius), int(value), -1, cv2.LINE_AA)
    return canvas.astype(np.float32)


def _noisy_gradient(rng: np.random.Generator, size: int) -> np.ndarray:
    """A ramp across the texture mixed with fractal noise."""
    ramp = _unit(directional_coordinate(rng, size))
    return ramp + np.float32(rng.uniform(0.3, 1)) * _unit(fractal_noise(rng, size))


PATTERNS = (_noise, _voronoi, _stripes, _tiles, _strokes, _spots, _noisy_gradient)


def palette_map(rng: np.random.Generator, pattern: np.ndarray, contrast: float) -> np.ndarray:
    """Colour a pattern through a random palette of 2–4 colours within ``contrast`` of a base."""
    count = int(rng.integers(2, 5))
    base = rng.uniform(0.05, 0.95, 3)
    stops = np.clip(base + rng.uniform(-contrast, contrast, (count, 3)), 0, 1)
    stops[0] = base
    positions = np.concatenate([[0.0], np.sort(rng.uniform(0, 1, count - 2)), [1.0]])
    levels = np.linspace(0, 1, 256)
    table = np.stack([np.interp(levels, positions, stops[:, c]) for c in range(3)], axis=1).astype(np.float32)
    index = (_unit(pattern) * 255 + 0.5).astype(np.uint8)
    return cv2.LUT(cv2.merge([index] * 3), table.reshape(256, 1, 3))


def _recolor(rng: np.random.Generator, image: np.ndarray, gray: bool) -> np.ndarray:
    """Random colour changes of a photo: false colour (half of the gray ones), a colour mixing matrix
    near the identity, channel gains, sometimes a negative."""
    if gray and rng.random() < 0.5:
        return palette_map(rng, image[..., 0], rng.uniform(0.4, 0.9))
    mix = (np.eye(3) + rng.normal(0, 0.15, (3, 3))) * rng.uniform(0.7, 1.3, 3)
    image = _unit(cv2.transform(image, mix.astype(np.float32)))
    return 1 - image if rng.random() < 0.15 else image


def _square_crop(rng: np.random.Generator, name: str, size: int) -> np.ndarray:
    """A random square crop of photo ``name``, 15–100 % of its shorter side, taken from the pyramid
    level that leaves at least ``size`` pixels across."""
    pyramid = photo_pyramid(name)
    short = min(pyramid[0].shape[:2])
    side = int(rng.integers(int(0.15 * short), short + 1))
    level = int(np.clip(np.floor(np.log2(side / size)), 0, len(pyramid) - 1))
    image, side = pyramid[level], max(1, side >> level)
    top = int(rng.integers(0, image.shape[0] - side + 1))
    left = int(rng.integers(0, image.shape[1] - side + 1))
    return image[top:top + side, left:left + side]


def photo_crop(rng: np.random.Generator, size: int) -> np.ndarray:
    """A random square crop of a bundled photograph at ``size``×``size``, recoloured; crops that
    are nearly uniform (sky, a black background) are redrawn (up to three times)."""
    for _ in range(3):
        name = PHOTOS[int(rng.integers(len(PHOTOS)))]
        crop = _square_crop(rng, name, size)
        if crop[::4, ::4].std() > 0.06:
            break
    interpolation = cv2.INTER_AREA if crop.shape[0] > size else cv2.INTER_LINEAR
    return _recolor(rng, cv2.resize(crop, (size, size), interpolation=interpolation), name in GRAY_PHOTOS)


def add_grain(rng: np.random.Generator, image: np.ndarray) -> np.ndarray:
    """Add fine band-limited luminance grain (blurred white noise, 1–3 texel blobs)."""
    size = image.shape[0]
    white = rng.random((size, size), dtype=np.float32) - np.float32(0.5)
    sigma = float(rng.uniform(0.6, 1.2))
    # Unit-variance uniform noise blurred by a Gaussian of sigma s has std ≈ 1 / (2·√π·s).
    amplitude = rng.uniform(0.03, 0.08) * 2 * np.sqrt(np.pi) * sigma * np.sqrt(12)
    grain = cv2.GaussianBlur(white, (0, 0), sigma) * np.float32(amplitude)
    grained = image + grain[..., None]
    return np.clip(grained, 0, 1, out=grained)


def make_texture_v2(rng: np.random.Generator, size: int, low_texture_p: float | None = None) -> np.ndarray:
    """A random ``size``×``size``×3 float32 texture in [0, 1]: a low-texture pattern with probability
    ``low_texture_p`` (default :data:`LOW_TEXTURE_P`), else a photo crop (:data:`PHOTO_P`) or a
    procedural pattern, with grain."""
    if rng.random() < (LOW_TEXTURE_P if low_texture_p is None else low_texture_p):
        return low_texture(rng, size)
    if rng.random() < PHOTO_P:
        return add_grain(rng, photo_crop(rng, size))
    pattern = PATTERNS[int(rng.integers(len(PATTERNS)))](rng, size)
    return add_grain(rng, palette_map(rng, pattern, rng.uniform(0.3, 0.9)))
