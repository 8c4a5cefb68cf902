"""The driving layout: a street from a car camera, its ground truth the projection of the street."""
from __future__ import annotations

import numpy as np
import pytest

from acvstereo.cli import main
from acvstereo.data.synthetic import SyntheticStereo, generate_pair, random_scene
from acvstereo.data.synthetic.driving import BASELINE, POLE_WIDTH_PX, driving_scene, pole, random_street
from acvstereo.io import read_pfm
from synthetic_checks import consistent_fraction

SIZE = (96, 320)
MAX_DISP = 192
SEEDS = range(6)


def _street_and_scene(seed: int, size: tuple[int, int] = SIZE):
    rng = np.random.default_rng(seed)
    street = random_street(rng, size, MAX_DISP)
    return street, driving_scene(rng, street)


def _projected_disparity(street, layer, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """The disparity of the world point a layer shows at left pixels (xs, ys), found by intersecting
    the pixel's ray with the layer's world plane and projecting that point into both cameras."""
    a, b, c = layer.plane
    ray_x, ray_y = (xs - street.cx) / street.focal, (ys - street.horizon) / street.focal
    if b:  # the ground, Y = camera height
        depth = street.camera_height / ray_y
    elif a:  # a vertical face along the road at X = B / a
        depth = (BASELINE / a) / ray_x
    else:  # a face across the road
        depth = street.focal * BASELINE / c
    world_x = ray_x * depth
    left_x = street.cx + street.focal * world_x / depth
    right_x = street.cx + street.focal * (world_x - BASELINE) / depth
    return left_x - right_x


@pytest.mark.parametrize("seed", SEEDS)
def test_ground_truth_is_the_projection_of_the_street(seed):
    street, scene = _street_and_scene(seed)
    _, disparity, layer_index = scene.render("left")
    xs, ys = scene.pixel_grid()
    for index in np.unique(layer_index):
        layer, here = scene.layers[index], layer_index == index
        expected = _projected_disparity(street, layer, xs[here], ys[here])
        np.testing.assert_allclose(disparity[here], expected, atol=1e-6)
    # The right view shows the same surface point with the same colour wherever it is visible.
    pair_left, _, _ = scene.render("left")
    visible = ~scene.occlusion(disparity, layer_index)
    color, right_disparity, right_layer = scene.sample("right", xs - disparity, ys)
    np.testing.assert_allclose(color.reshape(pair_left.shape)[visible], pair_left[visible], atol=1e-4)
    np.testing.assert_allclose(right_disparity.reshape(SIZE)[visible], disparity[visible], atol=1e-6)
    assert visible.mean() > 0.6


def test_ground_disparity_is_linear_in_the_row_up_to_the_drawn_bottom():
    for seed in SEEDS:
        street, scene = _street_and_scene(seed)
        ground = next(layer for layer in scene.layers if layer.plane[1])
        rows = np.arange(SIZE[0], dtype=np.float64)
        line = ground.disparity(np.zeros_like(rows), rows)
        np.testing.assert_allclose(np.diff(line), BASELINE / street.camera_height)
        assert 0.35 * street.high - 1e-9 <= line[-1] * SIZE[0] / (SIZE[0] - 1) + 1 and line[-1] <= street.high
        assert abs(ground.disparity(np.zeros(1), np.array([street.horizon]))[0]) < 1e-9


def test_default_camera_keeps_driving_views_photometrically_consistent():
    pairs = [generate_pair(np.random.default_rng(seed), SIZE, MAX_DISP, layout="driving") for seed in SEEDS]
    assert consistent_fraction(pairs) >= 0.8
    assert all(consistent_fraction([pair]) >= 0.7 for pair in pairs)


def test_disparities_are_distributed_as_designed():
    """Sky near zero; the ground and the faces along the road spread linearly in disparity, so the
    view is near-heavy (most pixels above 32 px, as from a car) with every octave from 2 px up
    present; the bottom row at 35-100 % of the range; poles 1-8 px wide; faces on both sides."""
    disparities, bottoms, sky, slopes = [], [], [], []
    for seed in range(12):
        street, scene = _street_and_scene(seed, (128, 416))
        _, disparity, layer_index = scene.render("left")
        disparities.append(disparity.ravel())
        bottoms.append(np.median(disparity[-1]) / street.high)
        sky.append(disparity[layer_index == 0])
        slopes += [layer.plane[0] for layer in scene.layers if layer.plane[0]]
    every = np.concatenate(disparities)
    assert np.concatenate(sky).max() < 0.6 and np.mean(np.concatenate(sky) < 0.6) == 1
    shares = [np.mean((every >= low) & (every < 2 * low)) for low in (2, 4, 8, 16, 32, 64)]
    assert min(shares) > 0.01, shares
    assert np.mean(every < 8) > 0.03 and np.mean(every > 32) > 0.3
    assert 0.3 < np.median(bottoms) <= 1.0 and max(bottoms) > 0.6
    assert min(slopes) < 0 < max(slopes) and max(slopes) < 1
    assert every.max() < MAX_DISP


def test_poles_are_1_to_8_pixels_wide_at_any_depth():
    rng = np.random.default_rng(0)
    street = random_street(rng, (320, 1024), MAX_DISP)
    widths, disparities = [], []
    for depth in np.geomspace(street.nearest() * 1.001, street.depth_of(2.0), 40):
        shaft = pole(rng, street, 0.3, float(depth))[0]
        x0, _, x1, _ = shaft.shape.bbox()
        widths.append(x1 - x0)
        disparities.append(shaft.plane[2])
    assert POLE_WIDTH_PX[0] - 1e-9 <= min(widths) and max(widths) <= POLE_WIDTH_PX[1] + 1e-9
    assert min(disparities) < 3 and max(disparities) > 150


def test_layout_is_selectable_and_validated(tmp_path):
    with pytest.raises(ValueError, match="layout"):
        random_scene(np.random.default_rng(0), SIZE, layout="city")
    with pytest.raises(ValueError, match="layout"):
        random_scene(np.random.default_rng(0), SIZE, generator="v1", layout="driving")
    item = SyntheticStereo(2, SIZE, seed=4, max_disp=MAX_DISP, layout="driving").pair(1)
    expected = generate_pair(np.random.default_rng((4, 1)), SIZE, MAX_DISP, layout="driving")
    np.testing.assert_array_equal(item["disparity"], expected["disparity"])
    out = tmp_path / "streets"
    args = ["synth", "--out", str(out), "--n", "2", "--size", "96x320", "--seed", "4", "--layout", "driving"]
    assert main(args) == 0
    np.testing.assert_array_equal(read_pfm(out / "disp" / "000001.pfm"), expected["disparity"])
