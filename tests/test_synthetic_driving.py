"""The driving layout: a street from a car camera, its ground truth the projection of the street."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from PIL import Image

from acvstereo.cli import main
from acvstereo.data.synthetic import SyntheticStereo, generate_pair, random_scene
from acvstereo.data.synthetic.driving import (BASELINE, POLE_WIDTH_PX, _ground, driving_scene, pole, random_street,
                                              vehicle)
from acvstereo.data.synthetic.scene import Layer, StereoScene
from acvstereo.data.synthetic.shapes import Everywhere
from acvstereo.data.synthetic.street_paint import image_texture
from acvstereo.io import read_pfm
from synthetic_checks import consistent_fraction

SIZE = (96, 320)
MAX_DISP = 192
SEEDS = range(6)


def _street_and_scene(seed: int, size: tuple[int, int] = SIZE, **options):
    rng = np.random.default_rng(seed)
    street = random_street(rng, size, MAX_DISP)
    return street, driving_scene(rng, street, **options)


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
@pytest.mark.parametrize("furniture_p", [0.0, 1.0])
def test_ground_truth_is_the_projection_of_the_street(seed, furniture_p):
    street, scene = _street_and_scene(seed, furniture_p=furniture_p)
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


def _without(scene, **cleared):
    """``scene`` with the given layer fields (``opacity=None``, ``reflection=None``) on every layer."""
    return dataclasses.replace(scene, layers=tuple(dataclasses.replace(layer, **cleared) for layer in scene.layers))


def _see_through_scene(seed: int):
    rng = np.random.default_rng(seed)
    scene = driving_scene(rng, random_street(rng, SIZE, MAX_DISP), n_objects=(4, 6), see_through_p=1.0)
    return scene, _without(scene, opacity=None)


# Seeds whose streets show vehicle windows in both views at SIZE.
SEE_THROUGH_SEEDS = (0, 5, 7)


@pytest.mark.parametrize("seed", SEE_THROUGH_SEEDS)
def test_see_through_windows_blend_what_is_behind_them_and_keep_the_glass_as_ground_truth(seed):
    scene, opaque = _see_through_scene(seed)
    assert scene._translucent, "every vehicle has see-through windows at see_through_p=1"
    for view in ("left", "right"):
        image, disparity, layer_index = scene.render(view)
        opaque_image, opaque_disparity, opaque_index = opaque.render(view)
        np.testing.assert_array_equal(disparity, opaque_disparity)  # the glass stays the ground truth
        np.testing.assert_array_equal(layer_index, opaque_index)
        changed = np.abs(image - opaque_image).max(axis=-1) > 1e-6
        assert changed.any() and np.isin(layer_index[changed], scene._translucent).all()
        # At a changed pixel: opacity * glass colour + (1 - opacity) * the view without that vehicle face.
        xs, ys = scene.pixel_grid()
        rows, cols = np.nonzero(changed)
        for r, c in list(zip(rows, cols))[:: max(1, len(rows) // 40)]:
            index = layer_index[r, c]
            without = dataclasses.replace(opaque, layers=tuple(
                dataclasses.replace(layer, shape=_Nowhere()) if i == index else layer
                for i, layer in enumerate(opaque.layers)))
            behind, _, _ = without.sample(view, xs[r, c:c + 1], ys[r, c:c + 1])
            surface = scene.visible_surface(view, xs[r, c:c + 1], ys[r, c:c + 1])[2]
            alpha = scene.layers[index].opacity.sample_planes(surface, ys[r, c:c + 1])[0, 0]
            assert 0.3 - 1e-6 <= alpha < 1
            np.testing.assert_allclose(image[r, c], alpha * opaque_image[r, c] + (1 - alpha) * behind[0], atol=1e-5)


class _Nowhere:
    """A shape that contains no point (a layer removed from the scene without renumbering the rest)."""

    def bbox(self):
        return (-1e9, -1e9, -1e9 + 1, -1e9 + 1)

    def contains(self, x, y):
        return np.zeros(np.shape(x), bool)


def _reflective_scene(seed: int):
    rng = np.random.default_rng(seed)
    scene = driving_scene(rng, random_street(rng, SIZE, MAX_DISP), n_objects=(4, 6), reflection_p=1.0)
    return scene, _without(scene, reflection=None)


@pytest.mark.parametrize("seed", SEE_THROUGH_SEEDS)
def test_reflections_mix_in_a_mirror_image_at_its_own_disparity_and_keep_the_surface_as_ground_truth(seed):
    scene, plain = _reflective_scene(seed)
    assert scene._reflective and not scene._translucent, "every vehicle mirrors at reflection_p=1, none is see-through"
    xs, ys = scene.pixel_grid()
    for view in ("left", "right"):
        image, disparity, layer_index = scene.render(view)
        plain_image, plain_disparity, plain_index = plain.render(view)
        np.testing.assert_array_equal(disparity, plain_disparity)  # the car's surface stays the ground truth
        np.testing.assert_array_equal(layer_index, plain_index)
        changed = np.abs(image - plain_image).max(axis=-1) > 1e-6
        assert changed.any() and np.isin(layer_index[changed], scene._reflective).all()
        # At a changed pixel: (1 - s) * the car's colour + s * the mirror image, which the right view
        # sees at the mirror's own disparity (its left-frame x is the right pixel's x plus it).
        rows, cols = np.nonzero(changed)
        for r, c in list(zip(rows, cols))[:: max(1, len(rows) // 40)]:
            reflection = scene.layers[layer_index[r, c]].reflection
            assert 0 <= reflection.disparity < disparity[r, c]
            surface = scene.visible_surface(view, xs[r, c:c + 1], ys[r, c:c + 1])[2]
            strength = reflection.strength.sample_planes(surface, ys[r, c:c + 1])[0, 0]
            virtual_x = xs[r, c:c + 1] + (reflection.disparity if view == "right" else 0.0)
            mirrored = reflection.image.sample(virtual_x, ys[r, c:c + 1])[0]
            assert 0 < strength <= 0.6 + 1e-6  # bilinear between the sills (0) and the paint (>= 0.05)
            np.testing.assert_allclose(image[r, c], (1 - strength) * plain_image[r, c] + strength * mirrored, atol=1e-5)


@pytest.mark.parametrize("scene_pair", [_see_through_scene, _reflective_scene], ids=["see-through", "reflections"])
def test_the_vehicles_glass_and_mirrors_are_the_only_inconsistency_between_the_views(scene_pair):
    scene, plain = scene_pair(SEE_THROUGH_SEEDS[0])
    left, disparity, layer_index = scene.render("left")
    visible = ~scene.occlusion(disparity, layer_index)
    xs, ys = scene.pixel_grid()
    right = scene.sample("right", xs - disparity, ys)[0].reshape(left.shape)
    changed = np.abs(left - plain.render("left")[0]).max(axis=-1) > 1e-6
    mismatch = np.abs(right - left).max(axis=-1) > 1e-4
    assert not (mismatch & visible & ~changed).any()
    # Behind glass the views see different surfaces; a mirror image moves by its own disparity.
    assert mismatch[visible & changed].mean() > 0.3


def test_reflections_spare_the_dark_sills():
    scene, plain = _reflective_scene(SEE_THROUGH_SEEDS[0])
    left, _, layer_index = scene.render("left")
    mirrored = np.abs(left - plain.render("left")[0]).max(axis=-1) > 1e-6
    on_vehicles = np.isin(layer_index, scene._reflective)
    assert 0 < (on_vehicles & ~mirrored).sum() < on_vehicles.sum()


def test_see_through_and_reflections_are_off_by_default_and_combine():
    rng = lambda: np.random.default_rng(5)  # noqa: E731
    plain = random_scene(rng(), SIZE, MAX_DISP, layout="driving")
    assert not plain._translucent and not plain._reflective
    both = random_scene(rng(), SIZE, MAX_DISP, layout="driving", see_through_p=1.0, reflection_p=1.0, n_objects=(3, 3))
    assert both._translucent and set(both._translucent) <= set(both._reflective)


@pytest.mark.parametrize("option, what", [("see_through_p", "the windows of its vehicles"),
                                          ("reflection_p", "the glass and paint of its vehicles"),
                                          ("furniture_p", "the furniture of its sidewalks"),
                                          ("photo_p", "photographs on its surfaces")])
def test_driving_options_are_validated_probabilities_of_the_driving_layout(option, what):
    rng = lambda: np.random.default_rng(5)  # noqa: E731
    with pytest.raises(ValueError, match=rf"{option} is an option of layout='driving' \({what}\)"):
        random_scene(rng(), SIZE, MAX_DISP, **{option: 0.5})
    for bad in (1.5, -0.1):
        with pytest.raises(ValueError, match=rf"{option} must be a probability in \[0, 1\]"):
            random_scene(rng(), SIZE, MAX_DISP, layout="driving", **{option: bad})
    item = SyntheticStereo(1, SIZE, seed=2, max_disp=MAX_DISP, layout="driving", **{option: 1.0}).pair(0)
    expected = generate_pair(np.random.default_rng((2, 0)), SIZE, MAX_DISP, layout="driving", **{option: 1.0})
    np.testing.assert_array_equal(item["left"], expected["left"])


@pytest.mark.parametrize("flag, option", [("--see-through", "see_through_p"), ("--reflections", "reflection_p"),
                                          ("--furniture", "furniture_p"), ("--photos", "photo_p")])
def test_synth_command_writes_streets_with_driving_options(tmp_path, flag, option):
    out = tmp_path / "streets"
    args = ["synth", "--out", str(out), "--n", "1", "--size", "96x320", "--seed", "4", "--layout", "driving",
            flag, "1", "--no-photometric"]
    assert main(args) == 0
    expected = generate_pair(np.random.default_rng((4, 0)), SIZE, MAX_DISP, layout="driving", photometric=False,
                             **{option: 1.0})
    left = np.asarray(Image.open(out / "left" / "000000.png"), np.float32) / 255
    np.testing.assert_allclose(left, expected["left"], atol=1 / 255 + 1e-6)
    np.testing.assert_array_equal(read_pfm(out / "disp" / "000000.pfm"), expected["disparity"])


def _one_vehicle_street(seed: int, lateral: float):
    """Sky, ground and one see-through vehicle at 30 px: (scene, indices of its body faces, of its inside)."""
    rng = np.random.default_rng(seed)
    street = random_street(rng, (160, 512), MAX_DISP)
    sky = Layer(Everywhere(), (0.0, 0.0, 0.3), image_texture(np.full((4, 4, 3), 0.8, np.float32), 0.0, 0.0))
    faces = vehicle(rng, street, lateral, street.depth_of(30.0), see_through_p=1.0)
    scene = StereoScene((sky, _ground(rng, street, 0.3, (-6.0, 6.0), 3.2), *faces), street.height, street.width)
    body = [2 + i for i, face in enumerate(faces) if face.opacity is not None]
    return scene, body, [i for i in range(2, len(scene.layers)) if i not in body]


@pytest.mark.parametrize("seed, lateral", [(1, -4.0), (2, 3.5), (3, -1.2)])
def test_see_through_windows_show_the_vehicles_inside_just_behind_the_glass(seed, lateral):
    scene, body, inside = _one_vehicle_street(seed, lateral)
    assert len(body) == 2 and len(inside) == 2  # rear and side; a face across the car and its far side
    opaque = _without(scene, opacity=None)
    disparity, layer_index = opaque.render("left")[1:]
    body_pixels = np.isin(layer_index, body)
    # Hidden behind the opaque body, but for the gap between the rear's and the side's cabin outlines.
    assert np.isin(layer_index, inside).sum() < 0.05 * body_pixels.sum()
    without_body = dataclasses.replace(scene, layers=tuple(
        dataclasses.replace(layer, shape=_Nowhere()) if i in body else layer for i, layer in enumerate(scene.layers)))
    xs, ys = scene.pixel_grid()
    glass = body_pixels & (np.abs(scene.render("left")[0] - opaque.render("left")[0]).max(axis=-1) > 1e-6)
    behind, behind_layer = without_body.visible_surface("left", xs[glass], ys[glass])[:2]
    # A third or more of the rays through the glass meet the inside, within a third of the glass's
    # disparity behind it; the rest meet the street, as through a real car's far windows.
    seen_inside = np.isin(behind_layer, inside)
    assert seen_inside.mean() > 0.25
    offset = disparity[glass] - behind
    assert 0 < offset[seen_inside].min() and offset[seen_inside].max() < 0.35 * 30
    assert np.median(offset[seen_inside]) < np.median(offset[~seen_inside])
