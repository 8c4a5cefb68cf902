"""Street furniture on the sidewalks of the driving layout: rows of bollards, railings and people.

On KITTI frames most of the bundled weights' bad pixels are predicted too far, and outside the
vehicles' glass the largest group is thin things in front of the street: bollards along the curb,
bicycle stands, sign posts, people (1.4–1.9 % of the pixels with ground truth, wrong at 54–75 %).
These are the same objects at the sizes a car camera sees them: posts 4–20 cm wide, railings of
thin bars running along the road, people whose legs and arms are a few pixels wide. Each is made of
:mod:`.street`'s planes, so its ground truth is exact like the rest of the street.
"""
from __future__ import annotations

import numpy as np

from .scene import Layer
from .shapes import Blob
from .street import Street, cross_face, cross_polygon, random_depth, upright, vertical_face
from .street_paint import band, blend, colorize, muted, octave_noise, paint_metal

KINDS = ("bollards", "railing", "people")
KIND_P = (0.4, 0.3, 0.3)
GROUPS_PER_SIDE = (1, 3)


def bollards(rng: np.random.Generator, street: Street, lateral: float, start: float) -> list[Layer]:
    """4–14 posts 0.5–1.1 m tall and 8–20 cm wide, 1.2–3 m apart along the curb from ``start``
    metres ahead, half the rows with a reflective band near the top."""
    width, height, spacing = rng.uniform(0.08, 0.2), rng.uniform(0.5, 1.1), rng.uniform(1.2, 3.0)
    gray, stripe = muted(rng, 0.15, 0.85, 0.6), rng.random() < 0.5
    white = np.full(3, rng.uniform(0.8, 1.0), np.float32)

    def painter(u: np.ndarray, v: np.ndarray, fp: np.ndarray) -> np.ndarray:
        post = paint_metal(rng, u, v, fp, gray, 8.0)
        return blend(post, white, band(v, 0.8 * height, 0.06, fp)) if stripe else post

    layers = []
    for k in range(int(rng.integers(4, 15))):
        here = lateral + rng.normal(0, 0.03)
        layers.append(cross_polygon(street, start + k * spacing, upright(here, width, height), painter))
    return [layer for layer in layers if layer is not None]


def railing(rng: np.random.Generator, street: Street, lateral: float, start: float) -> list[Layer]:
    """A railing or a bicycle stand 3–20 m long from ``start`` metres ahead: posts 3–8 cm wide every
    0.8–2.5 m and one or two bars 3–8 cm thick along the road at 0.4–1.1 m."""
    length, spacing = rng.uniform(3.0, 20.0), rng.uniform(0.8, 2.5)
    thickness, height = rng.uniform(0.03, 0.08), rng.uniform(0.8, 1.1)
    gray = muted(rng, 0.15, 0.9, 0.5)
    painter = lambda u, v, fp: paint_metal(rng, u, v, fp, gray)  # noqa: E731
    layers = [cross_polygon(street, float(depth), upright(lateral, thickness, height), painter)
              for depth in np.arange(start, start + length + 1e-9, spacing)]
    # The bars 2 cm in front of the posts, on the road's side.
    bars_at, end = lateral - np.sign(lateral) * 0.02, start + length
    for level in (height, rng.uniform(0.4, 0.6))[:int(rng.integers(1, 3))]:
        layers.append(vertical_face(street, bars_at, level - thickness, [(start, level), (end, level)], painter))
    return [layer for layer in layers if layer is not None]


def person(rng: np.random.Generator, street: Street, lateral: float, depth: float) -> list[Layer]:
    """A person 1.5–1.9 m tall facing the road at ``depth`` metres ahead: legs 11–17 cm wide and
    0–30 cm apart, a torso up to the shoulders 22 cm below the top, arms 7–10 cm wide hanging 2–6 cm
    from it and a head sitting on the shoulders 2 cm in front of them."""
    height, leg, gap = rng.uniform(1.5, 1.9), rng.uniform(0.11, 0.17), rng.uniform(0.0, 0.3)
    arm, armpit = rng.uniform(0.07, 0.1), rng.uniform(0.02, 0.06)
    hip, shoulder = 0.47 * height, height - 0.22
    half, hand = leg + gap / 2, 0.95 * hip
    right = [(gap / 2, 0.0), (half, 0.0), (half, shoulder - 0.1), (half + armpit, shoulder - 0.1),
             (half + armpit, hand), (half + armpit + arm, hand), (half + armpit + arm, shoulder)]
    # The outline: up the right side from between the legs, across the shoulders, down the left.
    outline = [(0.0, hip), *right, *[(-x, y) for x, y in reversed(right)]]
    trousers, shirt, skin = muted(rng, 0.05, 0.6, 0.5), muted(rng, 0.05, 0.95, 1.0), muted(rng, 0.3, 0.8, 0.4)

    def clothes(u: np.ndarray, v: np.ndarray, fp: np.ndarray) -> np.ndarray:
        shade = 0.85 + 0.3 * octave_noise(rng, u * 6, v * 6, fp * 6, 0.5)
        return colorize(shade, np.ones(3, np.float32)) * np.where((v < hip)[..., None], trousers, shirt)

    layers = [cross_polygon(street, depth, [(lateral + x, y) for x, y in outline], clothes)]
    x, y = street.project(lateral, height - 0.12, depth)[0]
    head = Blob((float(x), float(y)), float(0.12 * street.focal / depth), (0.0,), (0.0,))
    layers.append(cross_face(street, depth - 0.02, head, lambda u, v, fp: colorize(np.ones_like(u), skin)))
    return [layer for layer in layers if layer is not None]


def furniture(rng: np.random.Generator, street: Street, side: int, edge: float) -> list[Layer]:
    """1–3 groups of street furniture on the sidewalk of one side (``side`` −1 left, +1 right) of a
    road whose ``edge`` is at that lateral: a row of bollards, a railing or a few people, each
    starting at a depth whose disparity is log-uniform (:func:`~.street.random_depth`)."""
    layers = []
    for _ in range(int(rng.integers(GROUPS_PER_SIDE[0], GROUPS_PER_SIDE[1] + 1))):
        kind = KINDS[int(rng.choice(len(KINDS), p=KIND_P))]
        lateral, start = edge + side * rng.uniform(0.3, 1.5), random_depth(rng, street, 0.9)
        if kind == "bollards":
            layers += bollards(rng, street, lateral, start)
        elif kind == "railing":
            layers += railing(rng, street, lateral, start)
        else:
            for _ in range(int(rng.integers(1, 5))):
                layers += person(rng, street, lateral + side * rng.uniform(0.0, 2.0), start + rng.uniform(0.0, 6.0))
    return layers
