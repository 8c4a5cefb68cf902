"""The driving layout (``layout="driving"``): a street seen from a car-mounted stereo camera.

The camera and the planes every surface lies on are :mod:`.street`'s: the ground, faces along the
road and faces across it. Here they make a street: the ground up to the drawn disparity at the
bottom row (35–100 % of the range), the sky as the background at a near-zero disparity, facades,
fences, hedges and parked cars along both sides, vehicles in the lanes, poles with signs, trees and,
optionally, street furniture on the sidewalks (:mod:`.street_furniture`).
"""
from __future__ import annotations

import numpy as np

from .layout_v1 import disparity_limits
from .photo_textures import photo_bank, with_photo_textures
from .scene import Layer, StereoScene
from .shapes import Blob, Everywhere, Polygon, Shape
from .street import (BASELINE, Mirror, Street, cross_face, cross_polygon, painted_layer, random_depth, upright,
                     vertical_face)
from .street_furniture import furniture
from .street_paint import (blend, colorize, image_texture, muted, octave_noise, paint_facade, paint_fence,
                           paint_interior, paint_metal, paint_mirrored_world, paint_road, paint_sky,
                           paint_vegetation, paint_vehicle)

N_VEHICLES = (2, 10)
N_POLES = (3, 12)
POLE_WIDTH_PX = (1.0, 8.0)


def random_mirror(rng: np.random.Generator) -> Mirror:
    """Glass mirroring 20–60 % and paint 5–30 % of a world at 0–60 % of the face's disparity (a
    convex car body images the sky and the tree crowns above it just behind its surface)."""
    reflectance = (float(rng.uniform(0.2, 0.6)), float(rng.uniform(0.05, 0.3)))
    return Mirror(reflectance, float(rng.uniform(0.0, 0.6)), lambda xs, ys: paint_mirrored_world(rng, xs, ys))


def _ground(rng: np.random.Generator, street: Street, sky_disparity: float, edges: tuple[float, float],
            lane_width: float) -> Layer:
    """The ground plane from where it passes the sky's disparity down to the bottom row."""
    slope = BASELINE / street.camera_height
    first_row = street.horizon + sky_disparity / slope + 0.5
    right = street.width + street.high + 2
    shape = Polygon(np.array([[-2.0, first_row], [right, first_row], [right, street.height + 1.0],
                              [-2.0, street.height + 1.0]]))

    def coordinates(xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        depth = street.focal * street.camera_height / (ys - street.horizon)
        return (xs - street.cx) * depth / street.focal, depth

    painter = lambda u, v, fp: paint_road(rng, u, v, fp, edges, lane_width)  # noqa: E731
    return painted_layer(street, shape, (0.0, slope, -street.horizon * slope), painter, coordinates)


def _skyline(rng: np.random.Generator, street: Street, sky_color: np.ndarray) -> Layer | None:
    """Distant buildings or hills across the view at 0.8–3 px, hazy towards the sky's colour."""
    depth = street.depth_of(rng.uniform(max(street.low, 0.8), 3.0))
    half = depth * (street.width + street.high) / street.focal
    count = int(rng.integers(4, 30))
    lateral = np.sort(rng.uniform(-half, half, count))
    heights = rng.uniform(5, 40, count) if rng.random() < 0.6 else np.abs(np.cumsum(rng.normal(0, 6, count))) + 5
    steps = np.repeat(lateral, 2)[1:]
    points = [(-half, 0.0), *zip(steps, np.repeat(heights, 2)[:-1]), (half, float(heights[-1])), (half, 0.0)]
    detail = paint_vegetation if rng.random() < 0.4 else paint_facade
    haze = rng.uniform(0.3, 0.8)
    painter = lambda u, v, fp: blend(detail(rng, u, v, fp), sky_color, np.full(u.shape, haze, np.float32))  # noqa: E731
    return cross_polygon(street, depth, points, painter)


def _side(rng: np.random.Generator, street: Street, side: int, edge: float, far: float) -> list[Layer]:
    """Facades, fences, hedges and gaps along one side of the road (``side`` −1 left, +1 right),
    from the nearest allowed depth to ``far``, set back from the road ``edge`` by a sidewalk."""
    layers, depth = [], street.nearest()
    sidewalk = rng.uniform(1.5, 5.0)
    while depth < far:
        length = rng.uniform(8, 40)
        kind = rng.choice(4, p=(0.5, 0.2, 0.15, 0.15))
        lateral = edge + side * (sidewalk + (rng.uniform(0, 4) if kind == 0 else rng.uniform(0, 1)))
        end = min(depth + length, far)
        if kind == 0:
            height = rng.uniform(6, 30)
            top, painter = [(depth, height), (end, height)], lambda u, v, fp: paint_facade(rng, u, v, fp)
        elif kind == 1:
            stations = np.linspace(depth, end, 16)
            top = list(zip(stations, rng.uniform(1.0, 4.0) + rng.uniform(-0.5, 0.5, 16)))
            painter = lambda u, v, fp: paint_vegetation(rng, u, v, fp)  # noqa: E731
        elif kind == 2:
            height = rng.uniform(0.8, 2.2)
            top, painter = [(depth, height), (end, height)], lambda u, v, fp: paint_fence(rng, u, v, fp)
        else:
            top = []
        layer = vertical_face(street, lateral, 0.0, top, painter) if top else None
        layers += [layer] if layer is not None else []
        depth = end + (rng.uniform(0, 6) if rng.random() < 0.3 else 0.0)
    return layers


def vehicle(rng: np.random.Generator, street: Street, lateral: float, depth: float,
            see_through_p: float = 0.0, reflection_p: float = 0.0) -> list[Layer]:
    """A car, van or truck whose rear is at ``depth`` ahead and centred at ``lateral`` (metres): its
    rear face and, where it shows, the side facing the camera's axis. With probability
    ``see_through_p`` its windows let 20–70 % of what is behind them through (the scene's layer
    behind, at its own disparity; the ground truth stays the glass), and behind them is its inside
    (:func:`interior`); with probability ``reflection_p`` its glass and paint mirror a world behind
    them (:func:`random_mirror`)."""
    glass_opacity = float(rng.uniform(0.3, 0.8)) if see_through_p and rng.random() < see_through_p else None
    mirror = random_mirror(rng) if reflection_p and rng.random() < reflection_p else None
    reflectance = None if mirror is None else mirror.reflectance
    truck = rng.random() < 0.2
    width, height = rng.uniform(1.6, 2.0), (rng.uniform(2.5, 3.8) if truck else rng.uniform(1.4, 1.9))
    length = rng.uniform(6, 14) if truck else rng.uniform(3.8, 5.0)
    clearance = rng.uniform(0.15, 0.35)
    body = muted(rng, 0.1, 0.95, 0.8)
    shoulder = height if truck else height * rng.uniform(0.55, 0.65)
    inset = 0.0 if truck else width * rng.uniform(0.08, 0.16)
    rear_outline = [(lateral - width / 2, clearance), (lateral + width / 2, clearance), (lateral + width / 2, shoulder),
                    (lateral + width / 2 - inset, height), (lateral - width / 2 + inset, height),
                    (lateral - width / 2, shoulder)]
    glass_from = 0.8 if truck else shoulder / height

    def rear(u: np.ndarray, v: np.ndarray, fp: np.ndarray) -> np.ndarray:
        across, up = (u - lateral + width / 2) / width, (v - clearance) / (height - clearance)
        return paint_vehicle(rng, across, up, fp / width, body, glass_from, inset / width + 0.05, lights=True,
                             glass_opacity=glass_opacity, reflectance=reflectance)

    layers = [cross_polygon(street, depth, rear_outline, rear, mirror)]
    near_side = lateral - width / 2 if lateral > 0 else lateral + width / 2
    if abs(lateral) > width / 2:
        cabin = [(depth, shoulder), (depth + 0.25 * length, height), (depth + 0.75 * length, height),
                 (depth + length, shoulder)]
        top = [(depth, height), (depth + length, height)] if truck else cabin

        def side(u: np.ndarray, v: np.ndarray, fp: np.ndarray) -> np.ndarray:
            across, up = (u - depth) / length, (v - clearance) / (height - clearance)
            return paint_vehicle(rng, across, up, fp / length, body, glass_from, 0.2, lights=False,
                                 glass_opacity=glass_opacity, reflectance=reflectance)

        layers.append(vertical_face(street, near_side, clearance, top, side, mirror))
    if glass_opacity is not None:
        far_side = near_side + np.sign(lateral) * width if abs(lateral) > width / 2 else None
        layers += interior(rng, street, (lateral - width / 2 + inset, lateral + width / 2 - inset), depth, length,
                           (shoulder * 0.9, height * 0.97), far_side)
    return [layer for layer in layers if layer is not None]


def interior(rng: np.random.Generator, street: Street, across: tuple[float, float], rear: float, length: float,
             heights: tuple[float, float], far_side: float | None) -> list[Layer]:
    """The inside of a vehicle whose rear is at ``rear`` metres ahead, as its see-through windows
    show it (a few px behind the glass, nearer than the street beyond): a face across the car
    (seat backs, dashboard) at 45–75 % of its ``length`` between the lateral bounds ``across``, and
    the far side's inner face at lateral ``far_side`` (None: not seen) along the cabin, both over the
    window band ``heights`` (metres above the ground). Hidden behind the body wherever it is opaque."""
    low, high = heights

    def inside(u: np.ndarray, v: np.ndarray, fp: np.ndarray) -> np.ndarray:
        return paint_interior(rng, u, (v - low) / (high - low), fp)

    depth = rear + length * rng.uniform(0.45, 0.75)
    layers = [cross_polygon(street, depth, [(across[0], low), (across[1], low), (across[1], high), (across[0], high)],
                            inside)]
    if far_side is not None:
        cabin = [(rear + 0.25 * length, high), (rear + 0.75 * length, high)]
        layers.append(vertical_face(street, far_side, low, cabin, inside))
    return layers


def pole(rng: np.random.Generator, street: Street, lateral: float, depth: float) -> list[Layer]:
    """A pole 1–8 px wide in the image, with a sign on top half of the time."""
    width = rng.uniform(*POLE_WIDTH_PX) * depth / street.focal
    height = rng.uniform(2.5, 8.0)
    gray = muted(rng, 0.2, 0.8, 0.1)
    shaft = lambda u, v, fp: paint_metal(rng, u, v, fp, gray)  # noqa: E731
    layers = [cross_polygon(street, depth, upright(lateral, width, height), shaft)]
    if rng.random() < 0.5:
        size = rng.uniform(0.4, 1.0)
        face, rim = muted(rng, 0.5, 1.0, 1.0), muted(rng, 0.6, 1.0, 0.1)
        # The sign 5 cm in front of the pole.
        sign_depth, center = depth - 0.05, (lateral, height - size / 2)
        x, y = street.project(center[0], center[1], sign_depth)[0]
        radius = size / 2 * street.focal / sign_depth
        corners = int(rng.choice([0, 3, 4, 8]))
        if corners:
            angles = np.arange(corners) * 2 * np.pi / corners + rng.choice([0, np.pi / corners])
            shape: Shape = Polygon(np.stack([x + radius * np.cos(angles), y + radius * np.sin(angles)], 1))
        else:
            shape = Blob((float(x), float(y)), float(radius), (0.0,), (0.0,))

        def sign(u: np.ndarray, v: np.ndarray, fp: np.ndarray) -> np.ndarray:
            distance = np.hypot(u - center[0], v - center[1]) / (size / 2)
            return blend(colorize(np.ones_like(u), face), rim, (distance > 0.75).astype(np.float32))

        layers.append(cross_face(street, sign_depth, shape, sign))
    return [layer for layer in layers if layer is not None]


def tree(rng: np.random.Generator, street: Street, lateral: float, depth: float) -> list[Layer]:
    """A trunk and a crown of fine foliage in front of it."""
    trunk_width, crown = rng.uniform(0.15, 0.5), rng.uniform(1.5, 4.0)
    top = rng.uniform(3, 8)
    bark = muted(rng, 0.15, 0.4, 0.3)
    trunk = cross_polygon(street, depth, upright(lateral, trunk_width, top),
                          lambda u, v, fp: colorize(0.7 + 0.6 * octave_noise(rng, u * 8, v, fp * 8, 0.5), bark))
    crown_depth = depth - 0.1
    x, y = street.project(lateral, top + crown * 0.5, crown_depth)[0]
    terms = rng.normal(0, 0.12, (2, 4)) / np.arange(1, 5)
    outline = Blob((float(x), float(y)), float(crown * street.focal / crown_depth), tuple(terms[0]), tuple(terms[1]))
    leaves = cross_face(street, crown_depth, outline, lambda u, v, fp: paint_vegetation(rng, u, v, fp))
    return [layer for layer in (trunk, leaves) if layer is not None]


def random_street(rng: np.random.Generator, size: tuple[int, int], max_disp: float) -> Street:
    """A camera: focal length 0.5–0.7 of the width (KITTI: 0.58), horizon at 30–50 % of the height,
    and a camera height giving the bottom row 35–100 % of the disparity range."""
    height, width = size
    low, high = disparity_limits(width, max_disp)
    horizon = height * rng.uniform(0.3, 0.5)
    bottom = high * float(np.exp(rng.uniform(np.log(0.35), 0.0)))
    return Street(height, width, width * rng.uniform(0.5, 0.7), width / 2 + rng.normal(0, 0.02 * width),
                  horizon, BASELINE * (height - horizon) / bottom, low, high)


def random_driving_scene(rng: np.random.Generator, size: tuple[int, int], max_disp: float = 192,
                         n_objects: tuple[int, int] = N_VEHICLES, n_thin: tuple[int, int] = N_POLES,
                         low_texture_p: float | None = None, see_through_p: float = 0.0,
                         reflection_p: float = 0.0, furniture_p: float = 0.0, photo_p: float = 0.0,
                         photos: tuple[np.ndarray, ...] | None = None) -> StereoScene:
    """A street of ``size`` (H, W): :func:`driving_scene` of a :func:`random_street` (``n_objects``
    vehicles, ``n_thin`` poles, ``see_through_p`` and ``reflection_p`` see :func:`vehicle`,
    ``furniture_p``, ``photo_p`` and ``photos`` :func:`driving_scene`; ``low_texture_p`` is a clutter
    option without effect here)."""
    return driving_scene(rng, random_street(rng, size, max_disp), n_objects, n_thin, see_through_p, reflection_p,
                         furniture_p, photo_p, photos)


def driving_scene(rng: np.random.Generator, street: Street, n_objects: tuple[int, int] = N_VEHICLES,
                  n_thin: tuple[int, int] = N_POLES, see_through_p: float = 0.0,
                  reflection_p: float = 0.0, furniture_p: float = 0.0, photo_p: float = 0.0,
                  photos: tuple[np.ndarray, ...] | None = None) -> StereoScene:
    """Sky, an optional skyline, the road with its lanes, both sides of the street (facades, fences,
    hedges, parked cars, trees), vehicles in the lanes and poles with signs (module doc); each vehicle's
    windows see-through with probability ``see_through_p``, its glass and paint mirroring with
    probability ``reflection_p`` (:func:`vehicle`), and each sidewalk with street furniture (bollards,
    railings, people: :func:`~.street_furniture.furniture`) with probability ``furniture_p``; every
    surface but the sky photo-textured with probability ``photo_p``
    (:func:`~.photo_textures.with_photo_textures`, photographs ``photos``, None: the bundled ones).
    The photos draw after everything else, so a scene's geometry does not depend on ``photo_p``."""
    sky_disparity = float(rng.uniform(street.low * 0.1, 0.6))
    sky_image = paint_sky(rng, street.height + 2, int(street.width + street.high + 4), street.horizon)
    layers = [Layer(Everywhere(), (0.0, 0.0, sky_disparity), image_texture(sky_image, -1.0, -1.0))]
    lane_width, lanes = rng.uniform(2.8, 3.8), int(rng.integers(1, 5))
    left = -lane_width * (int(rng.integers(lanes)) + rng.uniform(0.3, 0.7))
    edges = (left, left + lanes * lane_width)
    far = street.depth_of(rng.uniform(1.5, 5.0))
    if rng.random() < 0.7:
        # A contiguous copy of the row: the mean's rounding depends on the memory layout.
        layers.append(_skyline(rng, street, np.ascontiguousarray(sky_image[int(street.horizon)]).mean(axis=0)))
    layers.append(_ground(rng, street, sky_disparity, edges, lane_width))
    for side, edge in ((-1, edges[0]), (1, edges[1])):
        layers += _side(rng, street, side, edge, far)
        for _ in range(int(rng.integers(0, 6)) if rng.random() < 0.6 else 0):
            lateral = edge - side * rng.uniform(0.9, 1.2)
            layers += vehicle(rng, street, lateral, random_depth(rng, street, 0.8), see_through_p, reflection_p)
        for _ in range(int(rng.integers(0, 5)) if rng.random() < 0.5 else 0):
            layers += tree(rng, street, edge + side * rng.uniform(0.5, 2.0), random_depth(rng, street, 0.9))
        if furniture_p and rng.random() < furniture_p:
            layers += furniture(rng, street, side, edge)
    for _ in range(int(rng.integers(n_objects[0], n_objects[1] + 1))):
        lane = edges[0] + lane_width * (int(rng.integers(lanes)) + 0.5 + rng.uniform(-0.15, 0.15))
        layers += vehicle(rng, street, lane, random_depth(rng, street, 0.7), see_through_p, reflection_p)
    for _ in range(int(rng.integers(n_thin[0], n_thin[1] + 1))):
        side = rng.choice([-1, 1])
        edge = edges[0] if side < 0 else edges[1]
        layers += pole(rng, street, edge + side * rng.uniform(0.2, 2.0), random_depth(rng, street, 0.95))
    layers = [layer for layer in layers if layer is not None]
    if photo_p:
        layers = layers[:1] + with_photo_textures(rng, layers[1:], photo_bank() if photos is None else photos, photo_p)
    return StereoScene(tuple(layers), street.height, street.width)

