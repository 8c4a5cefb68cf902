"""Street furniture of the driving layout: bollards, railings and people at a car camera's sizes."""
from __future__ import annotations

import numpy as np
import pytest

from acvstereo.data.synthetic.driving import driving_scene, random_street
from acvstereo.data.synthetic.street import BASELINE
from acvstereo.data.synthetic.street_furniture import bollards, furniture, person, railing

MAX_DISP = 192


def _street(seed: int = 0, size: tuple[int, int] = (320, 1024)):
    rng = np.random.default_rng(seed)
    return rng, random_street(rng, size, MAX_DISP)


def _depth(street, layer) -> float:
    """The depth of a face across the road, from its constant disparity."""
    assert layer.plane[:2] == (0.0, 0.0)
    return street.focal * BASELINE / layer.plane[2]


def _ground_row(street, depth: float) -> float:
    return street.horizon + street.focal * street.camera_height / depth


@pytest.mark.parametrize("seed", range(4))
def test_bollards_stand_on_the_ground_in_a_row_along_the_curb(seed):
    rng, street = _street(seed)
    posts = bollards(rng, street, lateral=-3.0, start=6.0)
    assert 4 <= len(posts) <= 14
    depths = np.array([_depth(street, post) for post in posts])
    spacing = np.diff(depths)
    assert np.all(spacing > 0) and np.ptp(spacing) < 1e-6 and 1.2 <= spacing[0] <= 3.0
    for post, depth in zip(posts, depths):
        x0, y0, x1, y1 = post.shape.bbox()
        assert y1 == pytest.approx(_ground_row(street, depth))
        assert 0.08 * street.focal / depth - 1e-6 <= x1 - x0 <= 0.2 * street.focal / depth + 1e-6
        assert 0.5 * street.focal / depth - 1e-6 <= y1 - y0 <= 1.1 * street.focal / depth + 1e-6
        # Left of the camera, -3 m (± a few cm) from its axis.
        assert (x0 + x1) / 2 == pytest.approx(street.cx - 3.0 * street.focal / depth, abs=0.15 * street.focal / depth)


@pytest.mark.parametrize("seed", range(4))
def test_a_railing_is_thin_posts_and_bars_running_along_the_road(seed):
    rng, street = _street(seed)
    layers = railing(rng, street, lateral=4.0, start=8.0)
    posts = [layer for layer in layers if layer.plane[0] == 0]
    bars = [layer for layer in layers if layer.plane[0] != 0]
    assert len(posts) >= 2 and 1 <= len(bars) <= 2
    for post in posts:
        depth = _depth(street, post)
        x0, _, x1, y1 = post.shape.bbox()
        assert x1 - x0 <= 0.08 * street.focal / depth + 1e-6 and y1 == pytest.approx(_ground_row(street, depth))
    for bar in bars:
        # On a vertical plane along the road 2 cm nearer the axis than the posts: d = B (x - cx) / X.
        assert bar.plane[0] == pytest.approx(BASELINE / 3.98)
        # 3-8 cm thick at its near end, at the height of the posts' tops or at 0.4-0.6 m.
        (x_bottom, y_bottom), (x_top, y_top) = bar.shape.vertices[0], bar.shape.vertices[-1]
        pixels_per_metre = street.focal / 8.0
        assert x_bottom == pytest.approx(x_top)
        assert 0.03 - 1e-6 <= (y_bottom - y_top) / pixels_per_metre <= 0.08 + 1e-6
        level = street.camera_height - (y_top - street.horizon) / pixels_per_metre
        assert 0.4 - 1e-6 <= level <= 1.1 + 1e-6


def test_a_person_has_legs_apart_a_torso_arms_and_a_head_in_front():
    rng, street = _street(3)
    body, head = person(rng, street, lateral=2.5, depth=10.0)
    assert _depth(street, body) == pytest.approx(10.0) and _depth(street, head) == pytest.approx(9.98)
    x0, y0, x1, y1 = body.shape.bbox()
    pixels_per_metre = street.focal / 10.0
    assert 1.5 - 0.22 - 1e-6 <= (y1 - y0) / pixels_per_metre <= 1.9 - 0.22 + 1e-6
    assert y1 == pytest.approx(_ground_row(street, 10.0))
    # Legs: at knee height the silhouette is two runs, each 11-17 cm wide, unless they touch.
    knee = y1 - 0.25 * (y1 - y0)
    xs = np.arange(np.floor(x0), np.ceil(x1) + 1, 0.05)
    inside = body.shape.contains(xs, np.full_like(xs, knee))
    runs = np.flatnonzero(np.diff(inside.astype(int)) == 1).size + int(inside[0])
    assert runs in (1, 2)
    # Arms: at chest height the silhouette is three runs (arm, torso, arm) with gaps of 2-6 cm.
    chest = y1 - 0.6 * (y1 - y0)
    inside = body.shape.contains(xs, np.full_like(xs, chest))
    assert np.flatnonzero(np.diff(inside.astype(int)) == 1).size + int(inside[0]) == 3
    # The head's bottom 2 cm below the shoulders' top: it sits on them.
    (hx, hy), radius = head.shape.center, head.shape.radius
    assert radius == pytest.approx(0.12 * pixels_per_metre)
    assert hy + radius - y0 == pytest.approx(0.02 * pixels_per_metre, abs=1e-6)
    assert hx == pytest.approx((x0 + x1) / 2, abs=1e-6)


def test_furniture_adds_thin_foreground_along_the_sidewalks():
    """Street furniture is what the layout lacked: narrow surfaces a few px in front of what is right
    beside them (KITTI's bollards, stands and people). Over the same streets, with furniture on every
    sidewalk the share of such pixels grows."""

    def thin_foreground_share(furniture_p: float) -> float:
        shares = []
        for seed in range(8):
            rng, street = _street(seed, (128, 416))
            _, disparity, _ = driving_scene(rng, street, furniture_p=furniture_p).render("left")
            pad = 8
            padded = np.pad(disparity, ((0, 0), (pad, pad)), mode="edge")
            windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * pad + 1, axis=1)
            shares.append(np.mean(disparity - np.percentile(windows, 30, axis=2) > 2))
        return float(np.mean(shares))

    assert thin_foreground_share(1.0) > 1.2 * thin_foreground_share(0.0)


def test_furniture_groups_lie_on_one_sidewalk():
    rng, street = _street(7)
    layers = furniture(rng, street, side=1, edge=5.0)
    assert layers
    for layer in layers:
        if layer.plane[0]:  # a bar along the road, right of the camera
            assert BASELINE / layer.plane[0] > 5.0
        else:
            x0, _, x1, _ = layer.shape.bbox()
            depth = _depth(street, layer)
            lateral = ((x0 + x1) / 2 - street.cx) * depth / street.focal
            assert 5.0 < lateral < 5.0 + 1.5 + 2.0 + 0.5
