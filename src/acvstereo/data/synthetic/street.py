"""The street camera of the driving layout and the three kinds of plane its surfaces lie on.

A pinhole pair (focal length ``f`` px, baseline :data:`BASELINE` m, principal point on the horizon
row, optical axis along the road) sees a world point ``(X, Y, Z)`` (lateral, down, ahead; metres) at
``x = cx + f·X/Z``, ``y = horizon + f·Y/Z`` with disparity ``d = f·B/Z``. Every surface is one of
three planes, so its disparity is exactly affine in the left image, as :class:`~.scene.Layer` needs:

* the ground ``Y = h`` (camera height): ``d = B·(y − horizon)/h``, linear in the row below the
  horizon (:mod:`.driving` draws it);
* vertical faces along the road (facades, fences, hedges, vehicle sides, rails) at ``X = X₀``:
  ``d = B·(x − cx)/X₀``, linear in x towards the vanishing point (:func:`vertical_face`);
* faces across the road (vehicle rears, poles, signs, tree crowns, a far skyline) at ``Z = Z₀``:
  constant ``d = f·B/Z₀`` (:func:`cross_face`).

Textures are painted in each surface's own metric coordinates (:mod:`.street_paint`), so markings
and windows foreshorten as they should.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from .scene import Layer, Reflection
from .shapes import Polygon, Shape
from .street_paint import image_texture, pixel_footprint
from .texture import Texture

BASELINE = 0.54  # m, KITTI's

Painter = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

@dataclass(frozen=True)
class Mirror:
    """How a vehicle mirrors the street: the reflectance of its glass and of its paint, how far
    behind its faces the mirrored world appears (its disparity, a fraction of a face's smallest) and
    the painter of that world in image pixels (columns ``[1, W]``, rows ``[H, 1]``)."""

    reflectance: tuple[float, float]
    disparity_fraction: float
    world: Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Street:
    """The camera of a driving scene: image size, focal length (px), principal point column
    ``cx``, horizon row, camera height above the ground (m) and the scene's disparity limits."""

    height: int
    width: int
    focal: float
    cx: float
    horizon: float
    camera_height: float
    low: float
    high: float

    def depth_of(self, disparity: float) -> float:
        """Distance ahead (m) at which a point has ``disparity``."""
        return self.focal * BASELINE / disparity

    def nearest(self) -> float:
        """The nearest depth the scene allows (disparity at most ``high``)."""
        return self.depth_of(self.high)

    def project(self, lateral: np.ndarray, up: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Left-image points ``[K, 2]`` of world points ``up`` metres above the ground."""
        lateral, up, depth = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, np.float64)) for v in (lateral, up, depth)))
        x = self.cx + self.focal * lateral / depth
        y = self.horizon + self.focal * (self.camera_height - up) / depth
        return np.stack([x, y], axis=1)

    def pixel_box(self, box: tuple[float, float, float, float]) -> tuple[np.ndarray, np.ndarray] | None:
        """Pixel-centre columns ``xs`` ``[1, W]`` and rows ``ys`` ``[H, 1]`` of ``box`` within what
        either view can see of the left frame (``0 ≤ x < W + high``); None where that is empty."""
        x0, x1 = max(np.floor(box[0]), -1.0), min(np.ceil(box[2]), self.width + self.high + 1)
        y0, y1 = max(np.floor(box[1]), -1.0), min(np.ceil(box[3]), self.height + 1.0)
        if x1 < x0 or y1 < y0:
            return None
        # At least 2×2 samples: a pixel footprint needs neighbours.
        x1, y1 = max(x1, x0 + 1), max(y1, y0 + 1)
        ys, xs = np.ogrid[y0:y1 + 1, x0:x1 + 1]
        return xs.astype(np.float64), ys.astype(np.float64)


def painted_layer(street: Street, shape: Shape, plane: tuple[float, float, float], painter: Painter,
                   coordinates: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
                   mirror: Mirror | None = None) -> Layer | None:
    """A layer whose texture is ``painter`` applied to the surface ``coordinates`` of each pixel of
    the shape's bounding box (a fourth channel the painter returns is the layer's opacity, a fifth
    the strength of ``mirror``'s reflection there). ``coordinates`` get the box's columns ``[1, W]``
    and rows ``[H, 1]``, so a coordinate that varies along one image axis only stays a row or a
    column (far less work)."""
    grid = street.pixel_box(shape.bbox())
    if grid is None:
        return None
    xs, ys = grid
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = coordinates(xs, ys)
    u, v = np.nan_to_num(u, posinf=1e6, neginf=-1e6), np.nan_to_num(v, posinf=1e6, neginf=-1e6)
    footprint = pixel_footprint(u, v)
    painted = painter(u, v, footprint)

    def glue(channels: np.ndarray) -> Texture:
        return image_texture(np.clip(np.broadcast_to(channels, (*footprint.shape, channels.shape[-1])), 0, 1),
                             xs[0, 0], ys[0, 0])

    texture = glue(painted[..., :3])
    if painted.shape[-1] == 3:
        return Layer(shape, plane, texture)
    opacity = glue(painted[..., 3:4]) if mirror is None or np.any(painted[..., 3] < 1) else None
    layer = Layer(shape, plane, texture, opacity=opacity)
    if mirror is None:
        return layer
    mirrored_disparity = mirror.disparity_fraction * max(layer.disparity_range(shape.bbox())[0], 0.0)
    reflection = Reflection(glue(mirror.world(xs, ys)), glue(painted[..., 4:5]), mirrored_disparity)
    return replace(layer, reflection=reflection)


def vertical_face(street: Street, lateral: float, bottom: float, top: list[tuple[float, float]],
                  painter: Painter, mirror: Mirror | None = None) -> Layer | None:
    """A face along the road at ``lateral`` metres, from ``bottom`` metres above the ground up to
    the outline ``top`` (``(depth, height)`` points, ordered by depth); painted over (distance
    ahead, height), mirroring as ``mirror`` says (:func:`painted_layer`). None where it is nearer
    than the scene allows or invisible."""
    top = [(depth, height) for depth, height in top if depth >= street.nearest()]
    # Right of the camera the face must turn less than 1 px of disparity per px (exact inverse mapping).
    if len(top) < 2 or 0 <= lateral <= 1.2 * BASELINE:
        return None
    depths = np.array([p[0] for p in top])
    outline = np.concatenate([
        street.project(lateral, bottom, depths[[0, -1]]),
        street.project(lateral, np.array([p[1] for p in top[::-1]]), depths[::-1]),
    ])
    slope = BASELINE / lateral
    plane = (slope, 0.0, -street.cx * slope)

    def coordinates(xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        depth = street.focal * lateral / (xs - street.cx)
        return depth, street.camera_height - (ys - street.horizon) * depth / street.focal

    return painted_layer(street, Polygon(outline), plane, painter, coordinates, mirror)


def cross_face(street: Street, depth: float, shape: Shape, painter: Painter,
               mirror: Mirror | None = None) -> Layer | None:
    """A face across the road at ``depth`` metres with ``shape`` in the left image, painted over
    (lateral, height) metres, mirroring as ``mirror`` says. None where nearer than the scene allows."""
    if depth < street.nearest():
        return None

    def coordinates(xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lateral = (xs - street.cx) * depth / street.focal
        return lateral, street.camera_height - (ys - street.horizon) * depth / street.focal

    return painted_layer(street, shape, (0.0, 0.0, street.focal * BASELINE / depth), painter, coordinates, mirror)


def cross_polygon(street: Street, depth: float, points: list[tuple[float, float]], painter: Painter,
                  mirror: Mirror | None = None) -> Layer | None:
    """:func:`cross_face` with a polygon of ``(lateral, height)`` points in metres."""
    lateral, up = np.array(points, np.float64).T
    return cross_face(street, depth, Polygon(street.project(lateral, up, depth)), painter, mirror)


def upright(lateral: float, width: float, height: float) -> list[tuple[float, float]]:
    """The ``(lateral, height)`` corners of an upright ``width`` × ``height`` rectangle standing on the
    ground, centred at ``lateral`` (a pole, a trunk)."""
    return [(lateral - width / 2, 0.0), (lateral + width / 2, 0.0), (lateral + width / 2, height),
            (lateral - width / 2, height)]


def random_depth(rng: np.random.Generator, street: Street, reach: float) -> float:
    """A depth whose disparity is log-uniform between 2 px and ``reach`` of the range (as many
    objects within 4–8 px as within 40–80 px: most of a street is far away)."""
    return street.depth_of(float(np.exp(rng.uniform(np.log(2.0), np.log(max(2.5, reach * street.high))))))
