"""The first generator's scene layout (``generator="v1"``), kept draw for draw so its scenes reproduce.

A slanted background plane in the far 30 % of the disparity range, a few polygons and ellipses and
some thin structures, each an affine disparity plane anywhere in the range.
"""
from __future__ import annotations

import numpy as np

from .patterns_v1 import make_texture_v1
from .scene import Layer, StereoScene
from .shapes import Box, Ellipse, Everywhere, Polygon, Segment, Shape
from .texture import random_texture_map


def disparity_limits(width: int, max_disp: float) -> tuple[float, float]:
    """The disparity range of a scene: ``[0.5, min(max_disp, 0.6·W) − 1]`` (objects wider than most
    of the view would leave it entirely), at least 2 at the top."""
    return 0.5, max(min(float(max_disp), 0.6 * width) - 1, 2.0)


def _plane_within(rng: np.random.Generator, box: Box, low: float, high: float) -> tuple[float, float, float]:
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


def random_polygon(rng: np.random.Generator, center: np.ndarray, radius: float) -> Polygon:
    """A star-shaped polygon with 3–9 vertices around ``center``."""
    count = int(rng.integers(3, 10))
    angles = np.sort(rng.uniform(0, 2 * np.pi, count))
    radii = radius * rng.uniform(0.4, 1.0, count)
    return Polygon(center + np.stack([np.cos(angles), np.sin(angles)], axis=1) * radii[:, None])


def _random_object(rng: np.random.Generator, height: int, width: int) -> Shape:
    center = rng.uniform([-0.1 * width, -0.1 * height], [1.1 * width, 1.1 * height])
    radius = min(height, width) * rng.uniform(0.05, 0.35)
    if rng.random() < 0.5:
        return random_polygon(rng, center, radius)
    axes = (float(radius), float(radius * rng.uniform(0.2, 1.0)))
    return Ellipse((float(center[0]), float(center[1])), axes, float(rng.uniform(0, np.pi)))


def random_thin_structure(rng: np.random.Generator, height: int, width: int) -> Segment:
    """A pole (near vertical) or a wire (near horizontal), 1–5 px wide, crossing much of the view."""
    length = rng.uniform(0.3, 1.2) * max(height, width)
    vertical = rng.random() < 0.5
    angle = np.pi / 2 * vertical + rng.normal(0, 0.15)
    center = rng.uniform([0, 0], [width, height])
    offset = 0.5 * length * np.array([np.cos(angle), np.sin(angle)])
    p0, p1 = center - offset, center + offset
    return Segment((float(p0[0]), float(p0[1])), (float(p1[0]), float(p1[1])), float(rng.uniform(0.5, 2.5)))


def random_scene_v1(
    rng: np.random.Generator,
    size: tuple[int, int],
    max_disp: float = 192,
    n_objects: tuple[int, int] = (3, 8),
    n_thin: tuple[int, int] = (0, 3),
    low_texture_p: float | None = None,
) -> StereoScene:
    """A v1 scene of ``size`` (H, W): background plane, objects and thin structures.

    ``low_texture_p`` goes to :func:`make_texture_v1` for every layer. Disparities lie in
    :func:`disparity_limits`; the background takes the far 30 % of that range.
    """
    height, width = size
    low, high = disparity_limits(width, max_disp)
    far = low + 0.3 * (high - low)
    # The right view sees background points up to x = W + far: keep the plane positive there.
    background_box = (0.0, 0.0, width + far, float(height))
    layers = [Layer(Everywhere(), _plane_within(rng, background_box, low, far),
                    random_texture_map(rng, make_texture_v1(rng, low_texture_p=low_texture_p)))]
    shapes = [_random_object(rng, height, width) for _ in range(int(rng.integers(n_objects[0], n_objects[1] + 1)))]
    shapes += [random_thin_structure(rng, height, width) for _ in range(int(rng.integers(n_thin[0], n_thin[1] + 1)))]
    for shape in shapes:
        plane = _plane_within(rng, shape.bbox(), low, high)
        texture = make_texture_v1(rng, low_texture_p=low_texture_p)
        layers.append(Layer(shape, plane, random_texture_map(rng, texture)))
    return StereoScene(tuple(layers), height, width)
