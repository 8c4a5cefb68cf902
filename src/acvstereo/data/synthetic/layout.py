"""The v2 scene layout: a slanted, gently curved background and dense clutter in front of it.

* Background: a tilted plane with optional curvature along y (``e·y²``) spanning the frame (and
  what the right view sees beyond it) within the far 75 % of the range, centred at a disparity
  uniform in the 3–40 % part (moved up where its tilt needs the room).
* 10–60 objects (polygons, ellipses, smooth blobs, shapes with holes) sized so that their areas add
  up to :data:`COVERAGE` frames, plus thin poles and wires. With ``lattice_p``, each object is
  instead a lattice with that probability: a wheel (rim, hub, spokes) or a grating (a frame crossed
  by bars), the surfaces behind it showing between its bars. Each is a slanted plane, half of them
  curved in x and y (``p·x² + e·y²``, with ``|∂d/∂x| ≤ 0.45`` so the right view's inverse mapping
  stays exact).
* Object disparities, above the background under the object, follow the law that makes the visible
  disparities of independently placed objects flat: the nearer ones hide the farther ones, so the
  far part of the range is drawn more often (see :func:`_occlusion_balanced`).
"""
from __future__ import annotations

import numpy as np

from .layout_v1 import disparity_limits, random_polygon, random_thin_structure
from .patterns import make_texture_v2
from .scene import Layer, StereoScene
from .shapes import Bars, Blob, Box, Ellipse, Everywhere, Holed, Polygon, Shape, Spokes
from .texture import Texture, glue, log_uniform

N_OBJECTS = (10, 60)
N_THIN = (1, 6)
COVERAGE = 1.6
# Coverage assumed by the occlusion-balanced law: below COVERAGE, which favours near objects a
# little, making up for surfaces that stop short of max_disp.
BALANCE = 1.2
TEXEL_SCALE = (0.35, 1.2)
MAX_SLOPE = 0.45
OBJECT_SLOPE = 0.1
# Mean area of each kind of object relative to the disc of its radius (for the area budget).
FILL = {"polygon": 0.4, "ellipse": 0.62, "blob": 1.0, "holed": 0.6, "lattice": 0.4}
# Half-width of a lattice's bars, px: spokes and slats 1.2-5 px wide.
BAR_HALF_WIDTH = (0.6, 2.5)


Surface = tuple[tuple[float, float, float], tuple[float, float]]


def _surface_within(rng: np.random.Generator, box: Box, low: float, high: float, center: float,
                    tilt: tuple[float, float], curved_x: bool, curved_y: bool) -> Surface:
    """A random surface ``d = m + gx·u + gy·v + kx·u² + ky·v²`` (``u, v ∈ [−1, 1]`` across ``box``)
    near disparity ``center`` that stays within [low, high] over ``box`` and has ``|∂d/∂x| ≤
    MAX_SLOPE`` there. ``tilt``: the standard deviations of ``gx`` and ``gy`` (the disparity change
    from the centre to the edges); curvatures ``kx``, ``ky`` get half of them. Returns the layer's
    ``plane`` and ``curvature``."""
    x0, y0, x1, y1 = box
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    hx, hy = max((x1 - x0) / 2, 0.5), max((y1 - y0) / 2, 0.5)
    gx, gy = rng.normal(0, tilt)
    kx = rng.normal(0, tilt[0] / 2) if curved_x else 0.0
    ky = rng.normal(0, tilt[1] / 2) if curved_y else 0.0
    steepest = abs(gx) + 2 * abs(kx)
    if steepest > MAX_SLOPE * hx:
        gx, kx = gx * MAX_SLOPE * hx / steepest, kx * MAX_SLOPE * hx / steepest
    spread = abs(gx) + abs(gy) + abs(kx) + abs(ky)
    if spread > (high - low) / 2:
        gx, gy, kx, ky = np.array([gx, gy, kx, ky]) * ((high - low) / 2 / spread)
        spread = (high - low) / 2
    m = float(np.clip(center, low + spread, high - spread))
    p, e = kx / hx**2, ky / hy**2
    a, b = gx / hx - 2 * p * cx, gy / hy - 2 * e * cy
    c = m - gx * cx / hx - gy * cy / hy + p * cx * cx + e * cy * cy
    return (float(a), float(b), float(c)), (float(p), float(e))


def _occlusion_balanced(rng: np.random.Generator, coverage: float) -> float:
    """A position in [0, 1] (0 far, 1 near) drawn so that objects covering ``coverage`` frames in
    total show a flat histogram of visible positions: with density ``f`` and ``F̄(t) = ∫_t^1 f``,
    a pixel shows position ``t`` with density ``coverage·f(t)·exp(−coverage·F̄(t))``, constant iff
    ``exp(−coverage·F̄(t))`` is linear in ``t``."""
    floor = np.exp(-coverage)
    return float((np.exp(coverage * (rng.random() - 1)) - floor) / (1 - floor))


def _texture_for(rng: np.random.Generator, extent: float, low_texture_p: float | None,
                 largest: int = 128) -> Texture:
    """A texture for a surface ``extent`` pixels across, generated at about the resolution it is
    seen at, 32 to ``largest`` texels (mirrored beyond)."""
    scale = log_uniform(rng, *TEXEL_SCALE)
    size = int(np.clip(2 ** np.round(np.log2(max(extent * scale, 1.0))), 32, largest))
    return glue(rng, make_texture_v2(rng, size, low_texture_p), rng.uniform(0, 2 * np.pi), scale)


def _random_ellipse(rng: np.random.Generator, center: np.ndarray, radius: float) -> Ellipse:
    axes = (float(radius), float(radius * rng.uniform(0.25, 1.0)))
    return Ellipse((float(center[0]), float(center[1])), axes, float(rng.uniform(0, np.pi)))


def _random_blob(rng: np.random.Generator, center: np.ndarray, radius: float) -> Blob:
    """A smooth blob with 2–4 harmonics of decaying amplitude, radius never below 30 %."""
    orders = np.arange(1, int(rng.integers(3, 6)))
    terms = rng.normal(0, 1, (2, orders.size)) * (0.3 / orders)
    total = np.abs(terms).sum()
    terms *= min(1.0, 0.7 / total)
    return Blob((float(center[0]), float(center[1])), float(radius), tuple(terms[0]), tuple(terms[1]))


def _random_holed(rng: np.random.Generator, center: np.ndarray, radius: float) -> Holed:
    """An ellipse or blob with a smaller ellipse, blob or polygon cut out near its middle."""
    outer = (_random_ellipse, _random_blob)[int(rng.integers(2))](rng, center, radius)
    hole_center = center + rng.uniform(-0.15, 0.15, 2) * radius
    make_hole = (_random_ellipse, _random_blob, random_polygon)[int(rng.integers(3))]
    return Holed(outer, make_hole(rng, hole_center, radius * rng.uniform(0.25, 0.55)))


def _shrunk(shape: Ellipse | Polygon, center: np.ndarray, factor: float) -> Ellipse | Polygon:
    """``shape`` scaled by ``factor`` about ``center`` (inside it: both are star-shaped about it)."""
    if isinstance(shape, Ellipse):
        return Ellipse(shape.center, (shape.axes[0] * factor, shape.axes[1] * factor), shape.angle)
    return Polygon(center + (shape.vertices - center) * factor)


def _random_wheel(rng: np.random.Generator, center: np.ndarray, radius: float, half_width: float) -> Holed:
    """An elliptical rim around a hub, 3–12 spokes between them."""
    rim = _random_ellipse(rng, center, radius)
    opening = Holed(_shrunk(rim, center, rng.uniform(0.6, 0.85)), _shrunk(rim, center, rng.uniform(0.1, 0.25)))
    spokes = Spokes(rim.center, int(rng.integers(3, 13)), half_width, float(rng.uniform(0, 2 * np.pi)))
    return Holed(rim, Holed(opening, spokes))


def _random_grating(rng: np.random.Generator, center: np.ndarray, radius: float, half_width: float) -> Holed:
    """A polygon or ellipse frame whose opening is crossed by parallel bars, in a second direction
    as well for 40 % (a grid)."""
    frame = (random_polygon, _random_ellipse)[int(rng.integers(2))](rng, center, radius)
    hole: Shape = _shrunk(frame, center, rng.uniform(0.6, 0.9))
    angle = rng.uniform(0, np.pi)
    for turn in (0.0, rng.uniform(np.pi / 4, np.pi / 2))[:1 + int(rng.random() < 0.4)]:
        shortest = max(5.0, 4 * half_width)  # gaps at least as wide as the bars
        period = log_uniform(rng, shortest, max(1.2 * shortest, 0.5 * radius))
        hole = Holed(hole, Bars(float(angle + turn), period, half_width, float(rng.uniform(0, period))))
    return Holed(frame, hole)


def _random_lattice(rng: np.random.Generator, center: np.ndarray, radius: float) -> Holed:
    """A wheel or a grating (half each): thin bars with what lies behind showing between them."""
    half_width = rng.uniform(*BAR_HALF_WIDTH)
    make = (_random_wheel, _random_grating)[int(rng.integers(2))]
    return make(rng, center, radius, half_width)


MAKERS = {"polygon": random_polygon, "ellipse": _random_ellipse, "blob": _random_blob, "holed": _random_holed,
          "lattice": _random_lattice}
# The kinds drawn by KIND_P; with lattice_p a lattice takes an object's place.
KINDS = ("polygon", "ellipse", "blob", "holed")
KIND_P = (0.25, 0.2, 0.35, 0.2)


def _random_objects(rng: np.random.Generator, height: int, width: int, count: int,
                    lattice_p: float = 0.0) -> list[Shape]:
    """``count`` objects whose expected areas add up to ``COVERAGE`` frames (sizes spread 1:3.3 in
    radius), centred anywhere over the frame and a small margin; each a lattice with ``lattice_p``."""
    kinds = [KINDS[k] for k in rng.choice(len(KINDS), count, p=KIND_P)]
    if lattice_p:  # no draw otherwise: scenes without lattices stay what they were
        kinds = ["lattice" if lattice else kind for kind, lattice in zip(kinds, rng.random(count) < lattice_p)]
    relative = np.exp(rng.uniform(np.log(0.3), 0, count))
    fill = np.array([FILL[kind] for kind in kinds])
    scale = np.sqrt(COVERAGE * height * width / (np.pi * (fill * relative**2).sum()))
    radii = np.clip(relative * scale, 3.0, 0.6 * max(height, width))
    centers = rng.uniform([-0.05 * width, -0.05 * height], [1.05 * width, 1.05 * height], (count, 2))
    return [MAKERS[kind](rng, center, float(r)) for kind, center, r in zip(kinds, centers, radii)]


def random_scene_v2(
    rng: np.random.Generator,
    size: tuple[int, int],
    max_disp: float = 192,
    n_objects: tuple[int, int] = N_OBJECTS,
    n_thin: tuple[int, int] = N_THIN,
    low_texture_p: float | None = None,
    lattice_p: float = 0.0,
) -> StereoScene:
    """A v2 scene of ``size`` (H, W) with disparities in :func:`disparity_limits` (module doc).

    ``n_objects`` and ``n_thin`` bound the numbers of objects and of thin structures;
    ``low_texture_p`` is each surface's probability of a low-texture pattern (None: the default of
    :func:`make_texture_v2`); ``lattice_p`` each object's probability of being a lattice.
    """
    height, width = size
    low, high = disparity_limits(width, max_disp)
    span = high - low
    background_center = low + span * rng.uniform(0.03, 0.4)
    # The right view sees background points up to x = W + d: bound the surface over that box.
    background_box = (0.0, 0.0, width + high, float(height))
    plane, curvature = _surface_within(rng, background_box, low, low + 0.75 * span, background_center,
                                       tilt=(0.15 * span, 0.15 * span), curved_x=False,
                                       curved_y=rng.random() < 0.5)
    texture = _texture_for(rng, width + high, low_texture_p, largest=256)
    background = Layer(Everywhere(), plane, texture, curvature)
    count = int(rng.integers(n_objects[0], n_objects[1] + 1))
    shapes = _random_objects(rng, height, width, count, lattice_p)
    thin = int(rng.integers(n_thin[0], n_thin[1] + 1))
    shapes += [random_thin_structure(rng, height, width) for _ in range(thin)]
    layers = [background]
    for shape in shapes:
        box = shape.bbox()
        floor = max(low, background.disparity_range(box)[0])
        center = floor + (high - floor) * _occlusion_balanced(rng, BALANCE)
        curved = rng.random() < 0.5
        tilt = (OBJECT_SLOPE * (box[2] - box[0]) / 2, OBJECT_SLOPE * (box[3] - box[1]) / 2)
        plane, curvature = _surface_within(rng, box, floor, high, center, tilt, curved_x=curved, curved_y=curved)
        extent = max(box[2] - box[0], box[3] - box[1])
        layers.append(Layer(shape, plane, _texture_for(rng, extent, low_texture_p), curvature))
    return StereoScene(tuple(layers), height, width)
