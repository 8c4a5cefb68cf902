"""Synthetic stereo pairs with exact disparity: textured planar layers rendered with occlusion.

A scene is a slanted background plane plus foreground objects (polygons, ellipses, thin poles and
wires). Every layer has its own affine disparity plane ``d = a·x + b·y + c`` in left-image
coordinates and a texture defined on its surface (left-frame coordinates): crops of the photographs
that scikit-image ships, or procedural noise, stripes, checkers, gradients and flat regions.

Both views are rendered by inverse mapping: a right-view pixel ``(x_r, y)`` sees, on layer ``i``,
the surface point ``x = (x_r + b·y + c) / (1 − a)`` (the solution of ``x_r = x − d(x, y)``); the
nearest layer (largest disparity) wins. Both views therefore sample the very same surface function,
so the right image sampled at ``x − d`` reproduces the left image wherever the point is visible.
A left pixel is occluded when ``x − d`` leaves the right frame or another layer is in front there.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Callable, Protocol

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Dataset

__all__ = [
    "Texture",
    "Everywhere",
    "Polygon",
    "Ellipse",
    "Segment",
    "Layer",
    "StereoScene",
    "make_texture",
    "random_scene",
    "generate_pair",
    "SyntheticStereo",
]

# Photographs shipped inside scikit-image (no download). ``stereo_motorcycle`` is deliberately
# absent: that real pair is the held-out test of models trained on these scenes.
COLOR_PHOTOS = ("astronaut", "coffee", "chelsea", "rocket", "immunohistochemistry", "hubble_deep_field")
GRAY_PHOTOS = ("camera", "coins", "moon", "page", "text", "brick", "grass", "gravel", "clock", "cell")
TEXTURE_SIZE = 256
VIEWS = ("left", "right")


@lru_cache(maxsize=None)
def _photo(name: str) -> np.ndarray:
    """A scikit-image photograph as float32 H×W×3 in [0, 1] (gray ones replicated)."""
    import skimage.data

    image = np.asarray(getattr(skimage.data, name)(), dtype=np.float32) / 255.0
    return np.repeat(image[..., None], 3, axis=2) if image.ndim == 2 else image[..., :3]


# ----------------------------------------------------------------------------- textures


def _noise_octaves(rng: np.random.Generator, size: int) -> np.ndarray:
    """Fractal value noise: random grids of growing resolution, smoothly up-sampled and summed."""
    total = np.zeros((size, size), np.float32)
    for octave in range(int(rng.integers(2, 7))):
        cells = 2 ** (octave + 2)
        grid = rng.random((cells, cells), dtype=np.float32)
        total += cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC) * 0.6**octave
    return total


def _directional_coordinate(rng: np.random.Generator, size: int) -> np.ndarray:
    """Pixel coordinate along a random direction (for stripes and gradients)."""
    angle = rng.uniform(0, np.pi)
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float32)
    return xs * np.cos(angle) + ys * np.sin(angle)


def _stripes(rng: np.random.Generator, size: int) -> np.ndarray:
    wave = np.sin(_directional_coordinate(rng, size) * (2 * np.pi / rng.uniform(3, 40)))
    return (wave > 0).astype(np.float32) if rng.random() < 0.5 else wave


def _checker(rng: np.random.Generator, size: int) -> np.ndarray:
    ys, xs = np.mgrid[0:size, 0:size]
    cell = int(rng.integers(3, 33))
    return ((xs // cell + ys // cell) % 2).astype(np.float32)


def _gradient(rng: np.random.Generator, size: int) -> np.ndarray:
    """A smooth ramp: a low-texture region, the hard case for matching."""
    return _directional_coordinate(rng, size) + rng.normal(0, 0.3, (size, size)).astype(np.float32)


def _flat(rng: np.random.Generator, size: int) -> np.ndarray:
    """Almost textureless: faint sensor-like noise only."""
    return rng.normal(0, 1, (size, size)).astype(np.float32)


# Pattern makers with the range of colour contrast each is drawn with (low for low-texture ones).
TEXTURED = (
    (_noise_octaves, (0.2, 0.9)),
    (_stripes, (0.2, 0.9)),
    (_checker, (0.2, 0.9)),
)
LOW_TEXTURE = (
    (_gradient, (0.05, 0.5)),
    (_flat, (0.01, 0.05)),
)
PROCEDURAL = TEXTURED + LOW_TEXTURE


def _colorize(rng: np.random.Generator, pattern: np.ndarray, contrast: float) -> np.ndarray:
    """Map a pattern to a blend of two random colours; ``contrast`` bounds their distance."""
    span = np.ptp(pattern)
    unit = (pattern - pattern.min()) / span if span > 0 else np.zeros_like(pattern)
    base = rng.uniform(0.05, 0.95, 3).astype(np.float32)
    other = np.clip(base + rng.uniform(-contrast, contrast, 3), 0, 1).astype(np.float32)
    return base + unit[..., None] * (other - base)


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


def make_texture(
    rng: np.random.Generator, size: int = TEXTURE_SIZE, low_texture_p: float | None = None
) -> np.ndarray:
    """A random ``size``×``size``×3 float32 texture in [0, 1]: a photo crop or a procedural pattern.

    By default half are photo crops and half procedural patterns drawn uniformly (2 of the 5 are low
    texture). ``low_texture_p`` instead sets the probability of a low-texture pattern outright; the
    rest are photo crops or textured patterns (a training set that must learn matching quickly wants
    it low, as FlyingThings3D is mostly richly textured).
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
    return _colorize(rng, make_pattern(rng, size), rng.uniform(*contrast))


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
        height, width = self.image.shape[:2]
        u = self.matrix[0, 0] * x + self.matrix[0, 1] * y + self.matrix[0, 2]
        v = self.matrix[1, 0] * x + self.matrix[1, 1] * y + self.matrix[1, 2]
        # grid_sample (align_corners) addresses pixel centres as [-1, 1]; reflection mirrors at them.
        grid = np.stack([u / ((width - 1) / 2) - 1, v / ((height - 1) / 2) - 1], axis=-1)
        grid = torch.from_numpy(grid.astype(np.float32)).view(1, 1, -1, 2)
        colors = F.grid_sample(self._planes, grid, mode="bilinear", padding_mode="reflection",
                               align_corners=True)
        return colors[0, :, 0].T.numpy()


def _random_texture_map(rng: np.random.Generator, texture: np.ndarray) -> Texture:
    """Glue ``texture`` with a random rotation, scale (texture px per image px) and offset."""
    angle, scale = rng.uniform(0, 2 * np.pi), np.exp(rng.uniform(np.log(0.3), np.log(1.5)))
    cos, sin = scale * np.cos(angle), scale * np.sin(angle)
    matrix = np.array([[cos, -sin, rng.uniform(0, TEXTURE_SIZE)], [sin, cos, rng.uniform(0, TEXTURE_SIZE)]])
    return Texture(texture, matrix)


# ----------------------------------------------------------------------------- shapes


class Shape(Protocol):
    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray: ...

    def bbox(self) -> tuple[float, float, float, float] | None: ...


class Everywhere:
    """The background's shape: covers the whole plane."""

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """All true."""
        return np.ones(np.shape(x), bool)

    def bbox(self) -> None:
        """No bound."""
        return None


@dataclass(frozen=True)
class Polygon:
    """A simple polygon, vertices ``[K, 2]`` as (x, y)."""

    vertices: np.ndarray

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Even-odd rule, all edges at once (points of any shape)."""
        shape, x, y = np.shape(x), np.ravel(x), np.ravel(y)
        xi, yi = self.vertices[:, :1], self.vertices[:, 1:]
        xj, yj = np.roll(xi, 1, axis=0), np.roll(yi, 1, axis=0)
        straddles = (yi > y) != (yj > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            crossing_x = xi + (y - yi) * (xj - xi) / (yj - yi)
        return (((straddles & (x < crossing_x)).sum(axis=0) % 2) == 1).reshape(shape)

    def bbox(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1)."""
        (x0, y0), (x1, y1) = self.vertices.min(axis=0), self.vertices.max(axis=0)
        return float(x0), float(y0), float(x1), float(y1)


@dataclass(frozen=True)
class Ellipse:
    """A rotated ellipse: centre (x, y), semi-axes (a, b), rotation in radians."""

    center: tuple[float, float]
    axes: tuple[float, float]
    angle: float

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Inside or on the boundary."""
        dx, dy = x - self.center[0], y - self.center[1]
        cos, sin = np.cos(self.angle), np.sin(self.angle)
        along, across = dx * cos + dy * sin, -dx * sin + dy * cos
        return (along / self.axes[0]) ** 2 + (across / self.axes[1]) ** 2 <= 1

    def bbox(self) -> tuple[float, float, float, float]:
        """Axis-aligned bounds of the rotated ellipse."""
        cos, sin = np.cos(self.angle), np.sin(self.angle)
        half_w = float(np.hypot(self.axes[0] * cos, self.axes[1] * sin))
        half_h = float(np.hypot(self.axes[0] * sin, self.axes[1] * cos))
        return self.center[0] - half_w, self.center[1] - half_h, self.center[0] + half_w, self.center[1] + half_h


@dataclass(frozen=True)
class Segment:
    """A thin structure (pole, wire): points within ``half_width`` of the segment p0–p1."""

    p0: tuple[float, float]
    p1: tuple[float, float]
    half_width: float

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Distance to the segment at most ``half_width``."""
        (x0, y0), (x1, y1) = self.p0, self.p1
        ex, ey = x1 - x0, y1 - y0
        t = np.clip(((x - x0) * ex + (y - y0) * ey) / (ex * ex + ey * ey), 0, 1)
        return (x - x0 - t * ex) ** 2 + (y - y0 - t * ey) ** 2 <= self.half_width**2

    def bbox(self) -> tuple[float, float, float, float]:
        """Bounds of the end points grown by the half width."""
        w = self.half_width
        return (min(self.p0[0], self.p1[0]) - w, min(self.p0[1], self.p1[1]) - w,
                max(self.p0[0], self.p1[0]) + w, max(self.p0[1], self.p1[1]) + w)


# ----------------------------------------------------------------------------- scene


@dataclass(frozen=True)
class Layer:
    """A planar surface: its outline (left frame), disparity plane ``(a, b, c)`` and texture."""

    shape: Shape
    plane: tuple[float, float, float]
    texture: Texture

    def disparity(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``a·x + b·y + c`` at left-frame points."""
        a, b, c = self.plane
        return a * x + b * y + c

    def surface_x(self, view: str, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Left-frame x of the surface point this layer shows at ``(x, y)`` of ``view``."""
        if view == "left":
            return x
        a, b, c = self.plane
        return (x + b * y + c) / (1 - a)

    def candidates(self, view: str, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Indices of the points that may fall on the layer in ``view`` (bounding-box test)."""
        box = self.shape.bbox()
        if box is None:
            return np.arange(x.size)
        x0, y0, x1, y1 = box
        if view == "right":
            corners = self.disparity(np.array([x0, x0, x1, x1]), np.array([y0, y1, y0, y1]))
            x0, x1 = x0 - corners.max(), x1 - corners.min()
        return np.flatnonzero((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1))


@dataclass(frozen=True)
class StereoScene:
    """Layers seen by a rectified pair of ``height``×``width`` views; the first layer is the
    background and covers the whole plane (so every point sees some surface)."""

    layers: tuple[Layer, ...]
    height: int
    width: int

    def __post_init__(self) -> None:
        if not self.layers or self.layers[0].shape.bbox() is not None:
            raise ValueError("a scene's first layer must be a background covering everything (Everywhere)")

    def visible_surface(self, view: str, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What ``view`` sees at points ``(x, y)`` (any real coordinates, flattened): disparity,
        layer index and left-frame x of the surface point, each ``[N]`` (z-buffer by disparity)."""
        if view not in VIEWS:
            raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
        x, y = np.ravel(np.asarray(x, np.float64)), np.ravel(np.asarray(y, np.float64))
        background = self.layers[0]
        surface_x = background.surface_x(view, x, y)
        best_disparity = background.disparity(surface_x, y)
        best_layer = np.zeros(x.size, np.int64)
        for index, layer in enumerate(self.layers[1:], start=1):
            points = layer.candidates(view, x, y)
            xs = layer.surface_x(view, x[points], y[points])
            disparity = layer.disparity(xs, y[points])
            nearer = layer.shape.contains(xs, y[points]) & (disparity > best_disparity[points])
            won = points[nearer]
            best_disparity[won], best_layer[won], surface_x[won] = disparity[nearer], index, xs[nearer]
        return best_disparity, best_layer, surface_x

    def sample(self, view: str, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Colour ``[N, 3]``, disparity ``[N]`` and layer index ``[N]`` of ``view`` at any real
        coordinates: the continuous image, which :meth:`render` samples at pixel centres."""
        disparity, layer_index, surface_x = self.visible_surface(view, x, y)
        y = np.ravel(np.asarray(y, np.float64))
        color = np.zeros((y.size, 3), np.float32)
        for index, layer in enumerate(self.layers):
            shown = np.flatnonzero(layer_index == index)
            if shown.size:
                color[shown] = layer.texture.sample(surface_x[shown], y[shown])
        return color, disparity, layer_index

    def pixel_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """x and y of every pixel centre, each ``[H, W]`` float64 (read-only views)."""
        return _pixel_grid(self.height, self.width)

    def render(self, view: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Image ``[H, W, 3]`` float32, disparity ``[H, W]`` and layer index ``[H, W]`` of ``view``."""
        xs, ys = self.pixel_grid()
        color, disparity, layer = self.sample(view, xs, ys)
        shape = (self.height, self.width)
        return color.reshape(*shape, 3), disparity.reshape(shape), layer.reshape(shape)

    def occlusion(self, disparity: np.ndarray, layer: np.ndarray) -> np.ndarray:
        """Left pixels not visible in the right view, from the left render's disparity and layers.

        Occluded: ``x − d`` falls left of the right frame's first pixel centre, or the right view
        shows another layer there (a nearer one; the same plane always maps to the same point).
        """
        xs, ys = self.pixel_grid()
        x_right = xs - disparity
        _, right_layer, _ = self.visible_surface("right", x_right, ys)
        return (x_right < 0) | (right_layer.reshape(layer.shape) != layer)


@lru_cache(maxsize=8)
def _pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    xs = np.broadcast_to(np.arange(width, dtype=np.float64), (height, width))
    ys = np.broadcast_to(np.arange(height, dtype=np.float64)[:, None], (height, width))
    return xs, ys


def _plane_within(rng: np.random.Generator, box: tuple[float, float, float, float],
                  low: float, high: float) -> tuple[float, float, float]:
    """A random plane whose disparity stays within [low, high] over ``box`` (|a| <= 0.5)."""
    x0, y0, x1, y1 = box
    center = rng.uniform(low, high)
    margin = min(center - low, high - center)
    a, b = rng.normal(0, 1, 2) * margin
    spread = abs(a) * (x1 - x0) / 2 + abs(b) * (y1 - y0) / 2
    if spread > margin:
        a, b = a * margin / spread, b * margin / spread
    a = float(np.clip(a, -0.5, 0.5))
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return a, float(b), float(center - a * cx - b * cy)


def _random_polygon(rng: np.random.Generator, center: np.ndarray, radius: float) -> Polygon:
    """A star-shaped polygon with 3–9 vertices around ``center``."""
    count = int(rng.integers(3, 10))
    angles = np.sort(rng.uniform(0, 2 * np.pi, count))
    radii = radius * rng.uniform(0.4, 1.0, count)
    return Polygon(center + np.stack([np.cos(angles), np.sin(angles)], axis=1) * radii[:, None])


def _random_object(rng: np.random.Generator, height: int, width: int) -> Shape:
    center = rng.uniform([-0.1 * width, -0.1 * height], [1.1 * width, 1.1 * height])
    radius = min(height, width) * rng.uniform(0.05, 0.35)
    if rng.random() < 0.5:
        return _random_polygon(rng, center, radius)
    axes = (float(radius), float(radius * rng.uniform(0.2, 1.0)))
    return Ellipse((float(center[0]), float(center[1])), axes, float(rng.uniform(0, np.pi)))


def _random_thin_structure(rng: np.random.Generator, height: int, width: int) -> Segment:
    """A pole (near vertical) or a wire (near horizontal), 1–5 px wide, crossing much of the view."""
    length = rng.uniform(0.3, 1.2) * max(height, width)
    vertical = rng.random() < 0.5
    angle = np.pi / 2 * vertical + rng.normal(0, 0.15)
    center = rng.uniform([0, 0], [width, height])
    offset = 0.5 * length * np.array([np.cos(angle), np.sin(angle)])
    p0, p1 = center - offset, center + offset
    return Segment((float(p0[0]), float(p0[1])), (float(p1[0]), float(p1[1])), float(rng.uniform(0.5, 2.5)))


def random_scene(
    rng: np.random.Generator,
    size: tuple[int, int],
    max_disp: float = 192,
    n_objects: tuple[int, int] = (3, 8),
    n_thin: tuple[int, int] = (0, 3),
    low_texture_p: float | None = None,
) -> StereoScene:
    """A random scene of ``size`` (H, W): background plane, objects and thin structures.

    ``low_texture_p`` goes to :func:`make_texture` for every layer.

    Disparities lie in ``[0.5, min(max_disp, 0.6·W) − 1]`` (objects wider than most of the view
    would leave it entirely); the background takes the far part of that range.
    """
    height, width = size
    high = max(min(float(max_disp), 0.6 * width) - 1, 2.0)
    low = 0.5
    far = low + 0.3 * (high - low)
    # The right view sees background points up to x = W + far: keep the plane positive there.
    background_box = (0.0, 0.0, width + far, float(height))
    layers = [Layer(Everywhere(), _plane_within(rng, background_box, low, far),
                    _random_texture_map(rng, make_texture(rng, low_texture_p=low_texture_p)))]
    shapes = [_random_object(rng, height, width) for _ in range(int(rng.integers(n_objects[0], n_objects[1] + 1)))]
    shapes += [_random_thin_structure(rng, height, width) for _ in range(int(rng.integers(n_thin[0], n_thin[1] + 1)))]
    for shape in shapes:
        plane = _plane_within(rng, shape.bbox(), low, high)
        texture = make_texture(rng, low_texture_p=low_texture_p)
        layers.append(Layer(shape, plane, _random_texture_map(rng, texture)))
    return StereoScene(tuple(layers), height, width)


def _photometric_jitter(rng: np.random.Generator, image: np.ndarray) -> np.ndarray:
    """Per-view camera differences: gain per channel, gamma, offset and sensor noise."""
    gain = rng.uniform(0.8, 1.2) * rng.uniform(0.95, 1.05, 3)
    out = np.clip(image * gain.astype(np.float32) + np.float32(rng.uniform(-0.03, 0.03)), 0, 1)
    out = out ** np.float32(rng.uniform(0.85, 1.15))
    # Uniform noise of the drawn standard deviation: as good as Gaussian here and 8× cheaper to draw.
    sigma = np.float32(rng.uniform(0, 0.01) * np.sqrt(12))
    out += (rng.random(out.shape, dtype=np.float32) - np.float32(0.5)) * sigma
    return np.clip(out, 0, 1)


def generate_pair(
    rng: np.random.Generator,
    size: tuple[int, int],
    max_disp: float = 192,
    photometric: bool = True,
    **scene_kwargs: Any,
) -> dict[str, Any]:
    """Render one random stereo pair.

    Returns ``left``/``right`` (float32 ``[H, W, 3]`` in [0, 1]), ``disparity`` (exact float32 left
    disparity), ``occlusion`` (bool, left pixels not visible in the right view, out of frame
    included) and the ``scene`` (to sample the continuous views). ``photometric`` applies
    independent per-view gain/gamma/noise; ``scene_kwargs`` go to :func:`random_scene`.
    """
    scene = random_scene(rng, size, max_disp, **scene_kwargs)
    left, disparity, left_layer = scene.render("left")
    right, _, _ = scene.render("right")
    if photometric:
        left, right = _photometric_jitter(rng, left), _photometric_jitter(rng, right)
    return {
        "left": left,
        "right": right,
        "disparity": disparity.astype(np.float32),
        "occlusion": scene.occlusion(disparity, left_layer),
        "scene": scene,
    }


class SyntheticStereo(Dataset):
    """``n`` random pairs, item ``i`` determined by ``(seed, i)`` alone (any worker, any order).

    Items are ``(left, right, disparity, valid)`` like the other datasets: images float32
    ``[3, H, W]`` in [0, 1], disparity float32 ``[H, W]``, valid = finite and ``0 < d < max_disp``;
    ``transform`` (if given) maps that 4-tuple. :meth:`pair` gives the full dict with ``occlusion``.
    """

    def __init__(
        self,
        n: int,
        size: tuple[int, int] = (256, 512),
        seed: int = 0,
        max_disp: float = 192,
        transform: Callable | None = None,
        **generator_kwargs: Any,
    ) -> None:
        if n < 1:
            raise ValueError(f"a synthetic dataset needs n >= 1 pairs, got {n}")
        if min(size) < 8:
            raise ValueError(f"synthetic image size must be at least 8×8, got {size}")
        self.n, self.size, self.seed, self.max_disp = n, tuple(size), seed, max_disp
        self.transform = transform
        self.generator_kwargs = generator_kwargs

    def __len__(self) -> int:
        return self.n

    def pair(self, index: int) -> dict[str, Any]:
        """The generated dict of item ``index`` (see :func:`generate_pair`)."""
        if not 0 <= index < self.n:
            raise IndexError(f"index {index} out of range for {self.n} synthetic pairs")
        rng = np.random.default_rng((self.seed, index))
        return generate_pair(rng, self.size, self.max_disp, **self.generator_kwargs)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, ...]:
        pair = self.pair(index)
        disparity = torch.from_numpy(pair["disparity"])
        valid = torch.isfinite(disparity) & (disparity > 0) & (disparity < self.max_disp)
        sample = (
            torch.from_numpy(pair["left"]).permute(2, 0, 1).contiguous(),
            torch.from_numpy(pair["right"]).permute(2, 0, 1).contiguous(),
            disparity,
            valid,
        )
        return self.transform(*sample) if self.transform else sample
