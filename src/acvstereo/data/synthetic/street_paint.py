"""Textures of street surfaces, painted in the coordinates of the surface itself (metres along the
road, up a facade, across a car), so that lane markings converge to the vanishing point and bricks
shrink with distance exactly as a camera sees them.

Each painter gets the surface coordinates ``(u, v)`` of every pixel of a layer's bounding box in the
left frame (arrays that broadcast over the box: one that varies along one image axis only is a row
or a column), and the footprint of one pixel there (surface units per pixel, at every pixel); detail
finer than the footprint is faded out rather than aliased. The result is an image in left-frame
pixels, glued with :func:`image_texture`: both views sample the same surface points of it, as with
every texture.
"""
from __future__ import annotations

import cv2
import numpy as np

from .channels import channels, planar, scaled
from .texture import Texture

NOISE_GRID = 64


def image_texture(image: np.ndarray, x0: float, y0: float) -> Texture:
    """A texture whose pixel ``(0, 0)`` lies at left-frame point ``(x0, y0)`` (unit scale); the image
    keeps its memory layout (painted ones are colour planes, which torch then takes without a copy)."""
    return Texture(np.asarray(image, np.float32), np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0]]))


def pixel_footprint(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Surface units one pixel spans at each pixel: the larger of the row and column steps."""
    (u_y, u_x), (v_y, v_x) = _steps(u), _steps(v)
    step = np.broadcast_to(np.maximum(np.hypot(u_x, v_x), np.hypot(u_y, v_y)), np.broadcast_shapes(u.shape, v.shape))
    return np.nan_to_num(step, nan=1e6, posinf=1e6).astype(np.float32)


def _steps(coordinate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.gradient(coordinate)``, the row and the column steps, without its work along an axis
    where ``coordinate`` is constant (of size 1, broadcasting): the steps there are 0."""
    return tuple(np.zeros((1, 1)) if coordinate.shape[axis] == 1 else np.gradient(coordinate, axis=axis)
                 for axis in (0, 1))


def octave_noise(rng: np.random.Generator, u: np.ndarray, v: np.ndarray, footprint: np.ndarray,
                 cell: float, octaves: int = 5, persistence: float = 0.6) -> np.ndarray:
    """Value noise in ``[0, 1]`` with cells of ``cell`` surface units halving per octave; an octave
    fades to its mean where its cells are smaller than the pixel footprint (no aliasing far away)."""
    total = np.zeros(footprint.shape, np.float32)
    double_footprint = footprint * np.float32(2.0)
    weight, norm = 1.0, 0.0
    for octave in range(octaves):
        size = cell / 2**octave
        grid = rng.random((NOISE_GRID, NOISE_GRID), dtype=np.float32)
        faded = _faded_octave(grid, u, v, double_footprint, size)
        faded *= np.float32(weight)
        total += faded
        norm += weight
        weight *= persistence
    return total / np.float32(norm)


def _faded_octave(grid: np.ndarray, u: np.ndarray, v: np.ndarray, double_footprint: np.ndarray,
                  size: float) -> np.ndarray:
    """``fade·sample + (1 − fade)·0.5``: ``grid`` sampled at ``(u, v) / size``, faded by ``fade =
    clip(2 − 2·footprint / size, 0, 1)`` to its mean where a pixel spans its cells."""
    map_u, map_v = (np.ascontiguousarray(np.broadcast_to(_grid_coordinate(coordinate, size), double_footprint.shape))
                    for coordinate in (u, v))
    sample = cv2.remap(grid, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    fade = double_footprint / size
    np.clip(np.subtract(2.0, fade, out=fade), 0, 1, out=fade)
    sample *= fade
    np.subtract(1, fade, out=fade)
    fade *= np.float32(0.5)
    sample += fade
    return sample


def _grid_coordinate(coordinate: np.ndarray, size: float) -> np.ndarray:
    """``np.mod(coordinate / size, NOISE_GRID)`` as float32, bit for bit (for values that are not
    subnormal) at a third of its cost: ``NOISE_GRID`` is a power of two, so dividing by it and
    multiplying by it are exact, and the one rounding, of ``turns − floor(turns)``, is that of the
    ``fmod(x, NOISE_GRID) + NOISE_GRID`` which ``np.mod`` computes for negative ``x``."""
    turns = coordinate / (size * NOISE_GRID)
    turns -= np.floor(turns)
    return np.multiply(turns, NOISE_GRID, out=np.empty(turns.shape, np.float32), casting="same_kind")


def band(coordinate: np.ndarray, center: float, half_width: float, footprint: np.ndarray) -> np.ndarray:
    """Anti-aliased coverage in ``[0, 1]`` of the band ``|coordinate − center| ≤ half_width``."""
    return np.clip((half_width - np.abs(coordinate - center)) / np.maximum(footprint, 1e-6) + 0.5, 0, 1)


def dashes(coordinate: np.ndarray, period: float, duty: float, phase: float, footprint: np.ndarray) -> np.ndarray:
    """Anti-aliased coverage of dashes ``duty·period`` long every ``period`` along ``coordinate``;
    where a pixel spans a whole period, the average ``duty``."""
    position = np.mod(coordinate - phase, period)
    edge = np.maximum(footprint, 1e-6)
    coverage = np.clip(np.minimum(position, duty * period - position) / edge + 0.5, 0, 1)
    mix = np.clip(footprint / period, 0, 1)
    return (1 - mix) * coverage + mix * duty


def colorize(shade: np.ndarray, color: np.ndarray) -> np.ndarray:
    """``[H, W]`` brightness times an RGB ``color`` → ``[H, W, 3]`` float32."""
    return scaled(np.asarray(color, np.float32), shade)


def blend(base: np.ndarray, color: np.ndarray, coverage: np.ndarray) -> np.ndarray:
    """``base`` with ``color`` (RGB or an image) laid over where ``coverage`` says."""
    coverage, color = np.asarray(coverage, np.float32), np.asarray(color, np.float32)
    keep = 1 - coverage
    shape = np.broadcast_shapes(np.shape(base), color.shape, (*coverage.shape, 3))
    out = planar(shape, np.result_type(base, color))
    for target, base_channel, color_channel in zip(channels(out), channels(base, shape), channels(color, shape)):
        np.multiply(base_channel, keep, out=target)
        target += color_channel * coverage
    return out


def muted(rng: np.random.Generator, low: float = 0.2, high: float = 0.8, saturation: float = 0.25) -> np.ndarray:
    """A random colour of brightness in ``[low, high]`` and limited saturation (walls, asphalt)."""
    gray = rng.uniform(low, high)
    return np.clip(gray * (1 + rng.uniform(-saturation, saturation, 3)), 0, 1).astype(np.float32)


def paint_road(rng: np.random.Generator, lateral: np.ndarray, forward: np.ndarray, footprint: np.ndarray,
               edges: tuple[float, float], lane_width: float) -> np.ndarray:
    """The ground seen from a car: asphalt between the road ``edges`` (lateral coordinate, the camera
    at 0) with lane lines (solid at the edges, dashed between lanes, sometimes a stop line),
    sidewalks or grass beyond, and soft shadows; ``forward`` is the distance ahead."""
    left, right = edges
    asphalt = muted(rng, 0.2, 0.5, 0.06)
    grain = octave_noise(rng, lateral, forward, footprint, cell=rng.uniform(0.5, 2.0), octaves=6)
    patches = octave_noise(rng, lateral, forward, footprint, cell=rng.uniform(8, 30), octaves=2)
    image = colorize(0.75 + 0.5 * grain * (0.7 + 0.6 * patches), asphalt)
    verge = muted(rng, 0.35, 0.7, 0.1) if rng.random() < 0.6 else np.array([0.2, 0.4, 0.12], np.float32)
    verge_shade = 0.7 + 0.6 * octave_noise(rng, lateral, forward, footprint, cell=rng.uniform(0.3, 1.5), octaves=6)
    road = band(lateral, (left + right) / 2, (right - left) / 2, footprint)
    image = blend(colorize(verge_shade, verge), image, road)
    paint = np.array([0.9, 0.9, 0.88], np.float32) if rng.random() < 0.8 else np.array([0.9, 0.75, 0.2], np.float32)
    half_line = rng.uniform(0.06, 0.12)
    for position in (left + 2 * half_line, right - 2 * half_line):
        image = blend(image, paint, 0.9 * band(lateral, position, half_line, footprint))
    period = rng.uniform(8, 20)
    for position in np.arange(left + lane_width, right - lane_width / 2, lane_width):
        coverage = band(lateral, position, half_line, footprint) * dashes(forward, period, 0.4, rng.uniform(0, period), footprint)
        image = blend(image, paint, 0.85 * coverage)
    if rng.random() < 0.3:
        stop = rng.uniform(15, 60)
        image = blend(image, paint, 0.85 * band(forward, stop, rng.uniform(0.2, 0.5), footprint) * road)
    shadow = octave_noise(rng, lateral, forward, footprint, cell=rng.uniform(4, 12), octaves=3)
    darkness = np.clip((shadow - rng.uniform(0.45, 0.6)) * 12, 0, 1) * rng.uniform(0.3, 0.6)
    return scaled(image, 1 - darkness)


def paint_sky(rng: np.random.Generator, height: int, width: int, horizon: float) -> np.ndarray:
    """A smooth sky, brighter towards ``horizon`` (row), with faint clouds; sometimes overexposed
    to flat white, as a car camera exposed for the road records it."""
    rows = np.arange(height, dtype=np.float32)[:, None]
    toward_horizon = np.clip(1 - (horizon - rows) / max(horizon, 1.0), 0, 1)
    top, bottom = muted(rng, 0.45, 0.85, 0.3), muted(rng, 0.7, 1.0, 0.08)
    image = blend(top, bottom, toward_horizon)
    ys, xs = (axis.astype(np.float32) for axis in np.ogrid[0:height, 0:width])
    clouds = octave_noise(rng, xs, ys * 3, np.ones((height, width), np.float32), cell=rng.uniform(60, 200), octaves=4)
    image = blend(image, np.array([0.95, 0.95, 0.97], np.float32), np.clip(clouds - 0.45, 0, 1) * rng.uniform(0, 1.2))
    if rng.random() < 0.3:
        image *= np.float32(rng.uniform(1.3, 2.0))
    return np.clip(image, 0, 1)


def paint_facade(rng: np.random.Generator, along: np.ndarray, up: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """A building front: wall texture with rows of dark, reflective windows (``up`` grows upwards)."""
    wall = muted(rng, 0.25, 0.85, 0.3)
    grain = octave_noise(rng, along, up, footprint, cell=rng.uniform(0.3, 3.0), octaves=5)
    image = colorize(0.7 + 0.6 * grain, wall)
    if rng.random() < 0.4:  # brick courses
        courses = 1 - 0.25 * dashes(up, rng.uniform(0.15, 0.3), 0.15, 0.0, footprint)
        for channel in channels(image):
            channel *= courses
    floor, bay = rng.uniform(5, 7), rng.uniform(3, 8)
    window = dashes(up, floor, rng.uniform(0.35, 0.6), rng.uniform(0, floor), footprint)
    window = window * dashes(along, bay, rng.uniform(0.3, 0.7), rng.uniform(0, bay), footprint)
    glass = colorize(0.08 + 0.25 * octave_noise(rng, along, up, footprint, cell=rng.uniform(5, 20), octaves=2),
                     muted(rng, 0.5, 1.0, 0.2))
    return blend(image, glass, window * (up > rng.uniform(0.5, 2.0)))


def paint_vegetation(rng: np.random.Generator, u: np.ndarray, v: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Foliage: fine self-similar leaves (many octaves, persistent) with dark gaps."""
    green = np.array([rng.uniform(0.1, 0.35), rng.uniform(0.25, 0.55), rng.uniform(0.05, 0.2)], np.float32)
    leaves = octave_noise(rng, u, v, footprint, cell=rng.uniform(0.5, 2.0), octaves=7, persistence=0.75)
    shade = np.clip(0.25 + 1.5 * (leaves - 0.3), 0.1, 1.4)
    return colorize(shade, green)


def paint_metal(rng: np.random.Generator, u: np.ndarray, v: np.ndarray, footprint: np.ndarray, gray: np.ndarray,
                grain: float = 20.0) -> np.ndarray:
    """A painted post or bar: ``gray`` with fine streaks along ``v`` (``grain`` of them per metre of ``u``)."""
    return colorize(0.8 + 0.4 * octave_noise(rng, u * grain, v, footprint * grain, cell=1.0, octaves=3), gray)


def paint_fence(rng: np.random.Generator, along: np.ndarray, up: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """A fence or low wall: vertical slats or panels over a darker backing."""
    backing = colorize(0.6 + 0.4 * octave_noise(rng, along, up, footprint, cell=1.0, octaves=4), muted(rng, 0.1, 0.4))
    slat = muted(rng, 0.4, 0.9, 0.3)
    period = rng.uniform(0.1, 0.6)
    return blend(backing, slat, dashes(along, period, rng.uniform(0.3, 0.8), 0.0, footprint))


def paint_vehicle(rng: np.random.Generator, across: np.ndarray, up: np.ndarray, footprint: np.ndarray,
                  body: np.ndarray, glass_from: float, glass_inset: float, lights: bool,
                  glass_opacity: float | None = None, reflectance: tuple[float, float] | None = None) -> np.ndarray:
    """A vehicle's rear or side: ``body`` colour with a glossy gradient, dark reflective glass above
    height ``glass_from`` (``up`` in [0, 1] over the face, ``across`` in [0, 1]), inset by
    ``glass_inset``; ``lights``: tail lights and a number plate (rear faces). With
    ``glass_opacity`` the result has a fourth channel, the opacity: that value on the glass, 1 elsewhere.
    With ``reflectance`` (glass, paint) a fifth: how much of a mirror image each point shows, those
    values on the glass and on the paint above the dark sills (the fourth then is 1 without ``glass_opacity``)."""
    gloss = 0.7 + 0.35 * up + 0.2 * octave_noise(rng, across * 20, up * 20, footprint * 20, cell=2.0, octaves=5)
    image = colorize(gloss, body)
    glass = (up > glass_from) & (up < 0.95) & (np.abs(across - 0.5) < 0.5 - glass_inset)
    reflection = 0.06 + 0.2 * np.clip(up - glass_from, 0, 1) + 0.08 * octave_noise(
        rng, across * 6, up * 6, footprint * 6, cell=2.0, octaves=2)
    image = blend(image, colorize(reflection, np.array([0.8, 0.85, 1.0], np.float32)), glass.astype(np.float32))
    sill = up < 0.12
    image = blend(image, np.array([0.05, 0.05, 0.05], np.float32), sill.astype(np.float32) * 0.8)
    if lights:
        lamp = (np.abs(np.abs(across - 0.5) - 0.4) < 0.07) & (np.abs(up - 0.55) < 0.07)
        image = blend(image, np.array([0.7, 0.05, 0.05], np.float32), lamp.astype(np.float32))
        plate = (np.abs(across - 0.5) < 0.12) & (np.abs(up - 0.3) < 0.06)
        image = blend(image, np.array([0.9, 0.9, 0.85], np.float32), plate.astype(np.float32))
    if glass_opacity is None and reflectance is None:
        return image
    extra = [np.where(glass, np.float32(1.0 if glass_opacity is None else glass_opacity), np.float32(1.0))]
    if reflectance is not None:
        paint = np.where(sill, np.float32(0.0), np.float32(reflectance[1]))
        extra.append(np.where(glass, np.float32(reflectance[0]), paint))
    planes = (np.broadcast_to(channel, image.shape[:-1])[..., None] for channel in extra)
    return np.concatenate([image, *planes], axis=-1)


def paint_interior(rng: np.random.Generator, across: np.ndarray, up: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """A vehicle's inside seen through its windows (``across`` along the face, ``up`` in [0, 1]
    from the sills to the roof, metres): dark seats and headrests, and above them the far windows,
    a bright blur of the outside."""
    upholstery = colorize(0.6 + 0.8 * octave_noise(rng, across, up, footprint, cell=rng.uniform(0.2, 0.6), octaves=3),
                          muted(rng, 0.03, 0.2, 0.3))
    outside = colorize(0.5 + octave_noise(rng, across, up, footprint, cell=rng.uniform(0.5, 2.0), octaves=2),
                       muted(rng, 0.3, 0.8, 0.2))
    return blend(upholstery, outside, np.clip((up - rng.uniform(0.45, 0.7)) * 8, 0, 1))


def paint_mirrored_world(rng: np.random.Generator, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """What a car's glass and paint mirror, in image pixels (``xs`` ``[1, W]``, ``ys`` ``[H, 1]``): a
    bright sky with the dark crowns of trees and roof lines against it, leaves within them."""
    footprint = np.ones(np.broadcast_shapes(xs.shape, ys.shape), np.float32)
    cell = rng.uniform(10, 60)
    outline = octave_noise(rng, xs, ys * rng.uniform(1, 3), footprint, cell=cell, octaves=3)
    cover = np.clip((outline - rng.uniform(0.35, 0.65)) * 10, 0, 1)
    leaves = octave_noise(rng, xs, ys, footprint, cell=cell / 6, octaves=3)
    sky = colorize(0.9 + 0.2 * outline, muted(rng, 0.6, 1.0, 0.15))
    return blend(sky, colorize(0.4 + leaves, muted(rng, 0.03, 0.3, 0.4)), cover)
