"""Synthetic stereo generator: view consistency, exact occlusion, determinism, ranges, dataset.

Geometry tests run on both generators; the v2-only properties (texture, clutter, disparity spread,
camera) and v1's exact reproduction are in test_synthetic_v2.py.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from acvstereo.data import synthetic
from acvstereo.data.synthetic import (
    Ellipse,
    Everywhere,
    Layer,
    Polygon,
    Segment,
    StereoScene,
    SyntheticStereo,
    Texture,
    generate_pair,
    make_texture,
    random_scene,
)

SIZE = (40, 80)
GENERATORS = ("v1", "v2")


def _pair(seed: int, generator: str = "v2", **kwargs):
    return generate_pair(np.random.default_rng(seed), SIZE, max_disp=32, photometric=False, generator=generator,
                         **kwargs)


def _flat_texture(value: float) -> Texture:
    return Texture(np.full((4, 4, 3), value, np.float32), np.array([[1.0, 0, 0], [0, 1.0, 0]]))


@pytest.mark.parametrize("generator", GENERATORS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_right_view_at_x_minus_d_reproduces_left_on_visible_pixels(seed, generator):
    pair = _pair(seed, generator)
    scene, disparity, visible = pair["scene"], pair["disparity"].astype(np.float64), ~pair["occlusion"]
    xs, ys = scene.pixel_grid()
    # The continuous right image, sampled exactly at x - d.
    color, right_disparity, _ = scene.sample("right", xs - disparity, ys)
    color = color.reshape(pair["left"].shape)
    assert visible.mean() > 0.5
    np.testing.assert_allclose(color[visible], pair["left"][visible], atol=1e-4)
    np.testing.assert_allclose(right_disparity.reshape(SIZE)[visible], disparity[visible], atol=1e-4)
    # The rendered (pixel) right image, bilinearly warped: close except where texture is sharp.
    height, width = SIZE
    grid = np.stack([(xs - disparity) / ((width - 1) / 2) - 1, ys / ((height - 1) / 2) - 1], axis=-1)
    right = torch.from_numpy(pair["right"]).permute(2, 0, 1)[None]
    warped = F.grid_sample(right, torch.from_numpy(grid.astype(np.float32))[None], align_corners=True)
    error = np.abs(warped[0].permute(1, 2, 0).numpy() - pair["left"])[visible]
    assert np.median(error) < 0.01 and error.mean() < 0.03


def _integer_scene() -> StereoScene:
    """Fronto-parallel layers at integer disparities: forward projection lands on pixel centres."""
    square = Polygon(np.array([[10.0, 4.0], [22.0, 4.0], [22.0, 16.0], [10.0, 16.0]]))
    disc = Ellipse((30.0, 10.0), (6.0, 4.0), 0.3)
    pole = Segment((4.0, 0.0), (5.0, 19.0), 1.0)
    layers = (
        Layer(Everywhere(), (0.0, 0.0, 2.0), _flat_texture(0.1)),
        Layer(square, (0.0, 0.0, 7.0), _flat_texture(0.5)),
        Layer(disc, (0.0, 0.0, 4.0), _flat_texture(0.7)),
        Layer(pole, (0.0, 0.0, 9.0), _flat_texture(0.9)),
    )
    return StereoScene(layers, 20, 40)


def _forward_zbuffer_visibility(scene: StereoScene) -> tuple[np.ndarray, np.ndarray]:
    """Independent check by forward projection: left depth by max over layers, then splat every
    layer's surface points into a right-view z-buffer; visible iff the buffer holds the same depth."""
    height, width = scene.height, scene.width
    margin = 20
    ys, xs = np.mgrid[0:height, -margin:width + margin].astype(np.float64)
    right_depth = np.full((height, width), -np.inf)
    left_depth = np.full((height, width), -np.inf)
    for layer in scene.layers:
        inside = layer.shape.contains(xs, ys)
        d = layer.disparity(xs, ys)
        in_left = inside & (xs >= 0) & (xs < width)
        cols = xs[in_left].astype(int)
        np.maximum.at(left_depth, (ys[in_left].astype(int), cols), d[in_left])
        x_right = xs - d
        in_right = inside & (x_right >= 0) & (x_right < width)
        np.maximum.at(right_depth, (ys[in_right].astype(int), np.rint(x_right[in_right]).astype(int)), d[in_right])
    left_x = np.arange(width)[None, :] - left_depth
    occluded = np.ones((height, width), bool)
    inside = left_x >= 0
    rows = np.nonzero(inside)[0]
    occluded[inside] = right_depth[rows, np.rint(left_x[inside]).astype(int)] > left_depth[inside]
    return left_depth, occluded


def test_occlusion_mask_is_exactly_the_invisible_pixels_of_a_tiny_scene():
    scene = _integer_scene()
    image, disparity, layer = scene.render("left")
    expected_depth, expected_occlusion = _forward_zbuffer_visibility(scene)
    np.testing.assert_array_equal(disparity, expected_depth)
    occlusion = scene.occlusion(disparity, layer)
    assert occlusion.sum() > 20  # occlusion at every object's left edge, and out of frame
    np.testing.assert_array_equal(occlusion, expected_occlusion)
    # Colours follow the z-buffer: the pole (nearest) wins over the square and the background.
    assert image[10, 5, 0] == pytest.approx(0.9) and image[10, 15, 0] == pytest.approx(0.5)
    assert occlusion[:, :2].all()  # disparity 2 background: x - d < 0


@pytest.mark.parametrize("generator", GENERATORS)
def test_occlusion_of_slanted_random_scenes_matches_fine_forward_splatting(generator):
    scene = random_scene(np.random.default_rng(3), (24, 48), max_disp=20, generator=generator)
    _, disparity, layer = scene.render("left")
    occlusion = scene.occlusion(disparity, layer)
    # Splat each layer from a 1/64 px grid into 1/16 px right-view bins (|1 - a| <= 1.5: no gaps).
    steps, source_steps = 16, 64
    height, width = scene.height, scene.width
    ys, xs = np.mgrid[0:height, -40 * source_steps:(width + 40) * source_steps].astype(np.float64)
    xs /= source_steps
    right_depth = np.full((height, width * steps), -np.inf)
    splats = []
    for item in scene.layers:
        d = item.disparity(xs, ys)
        bins = np.rint((xs - d) * steps).astype(int)
        keep = item.shape.contains(xs, ys) & (bins >= 0) & (bins < width * steps)
        splats.append((ys[keep].astype(int), bins[keep], d[keep]))
        np.maximum.at(right_depth, splats[-1][:2], splats[-1][2])
    right_layer = np.full(right_depth.shape, -1)
    for index, (rows, cols, d) in enumerate(splats):
        front = d == right_depth[rows, cols]
        right_layer[rows[front], cols[front]] = index
    x_right = np.arange(width)[None, :] - disparity
    bins = np.clip(np.rint(x_right * steps).astype(int), 0, width * steps - 1)
    splat_occluded = (x_right < 0) | (right_layer[np.arange(height)[:, None], bins] != layer)
    assert (splat_occluded == occlusion).mean() > 0.995


@pytest.mark.parametrize("generator", GENERATORS)
def test_same_seed_same_pair_and_different_seed_different_pair(generator):
    first, again, other = _pair(5, generator), _pair(5, generator), _pair(6, generator)
    for key in ("left", "right", "disparity", "occlusion"):
        np.testing.assert_array_equal(first[key], again[key])
    assert not np.array_equal(first["disparity"], other["disparity"])
    jittered = generate_pair(np.random.default_rng(5), SIZE, max_disp=32, photometric=True, generator=generator)
    assert not np.array_equal(jittered["left"], first["left"])
    np.testing.assert_array_equal(jittered["disparity"], first["disparity"])


@pytest.mark.parametrize("generator", GENERATORS)
@pytest.mark.parametrize("max_disp", [16, 192])
def test_disparity_ranges(max_disp, generator):
    high = min(max_disp, 0.6 * SIZE[1]) - 1
    for seed in range(4):
        pair = generate_pair(np.random.default_rng(seed), SIZE, max_disp=max_disp, generator=generator)
        d = pair["disparity"]
        assert d.dtype == np.float32 and np.isfinite(d).all()
        assert d.min() >= 0.5 - 1e-4 and d.max() <= high + 1e-4
        assert pair["left"].dtype == np.float32 and 0 <= pair["left"].min() and pair["right"].max() <= 1
        assert pair["occlusion"].dtype == bool and pair["occlusion"].shape == SIZE


def test_v1_scene_has_background_objects_and_thin_structures():
    scene = random_scene(np.random.default_rng(0), (64, 128), n_objects=(2, 2), n_thin=(3, 3), generator="v1")
    kinds = [type(layer.shape) for layer in scene.layers]
    assert kinds[0] is Everywhere and len(kinds) == 6 and kinds.count(Segment) == 3
    assert all(isinstance(layer.shape, (Polygon, Ellipse)) for layer in scene.layers[1:3])
    _, _, layer = scene.render("left")
    assert (layer == 0).any() and layer.max() >= 1


def test_shapes_contain_and_bound():
    square = Polygon(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]))
    x, y = np.array([1.0, 3.9, 4.5, -0.1]), np.array([1.0, 3.9, 1.0, 2.0])
    np.testing.assert_array_equal(square.contains(x, y), [True, True, False, False])
    assert square.bbox() == (0.0, 0.0, 4.0, 4.0)
    ellipse = Ellipse((0.0, 0.0), (4.0, 1.0), np.pi / 2)  # long axis vertical
    np.testing.assert_array_equal(ellipse.contains(np.array([0.0, 3.0, 0.5]), np.array([3.5, 0.0, 0.5])),
                                  [True, False, True])
    np.testing.assert_allclose(ellipse.bbox(), (-1.0, -4.0, 1.0, 4.0), atol=1e-9)
    wire = Segment((0.0, 0.0), (10.0, 0.0), 0.5)
    np.testing.assert_array_equal(wire.contains(np.array([5.0, 5.0, 10.4, 10.6]), np.array([0.4, 0.6, 0.0, 0.0])),
                                  [True, False, True, False])
    assert wire.bbox() == (-0.5, -0.5, 10.5, 0.5)
    assert Everywhere().contains(x, y).all() and Everywhere().bbox() is None


def test_layer_maps_right_view_points_back_to_its_surface():
    layer = Layer(Everywhere(), (0.1, -0.05, 3.0), _flat_texture(0.2))
    x, y = np.array([5.0, 20.0]), np.array([2.0, 7.0])
    surface = layer.surface_x("right", x, y)
    np.testing.assert_allclose(surface - layer.disparity(surface, y), x)
    np.testing.assert_array_equal(layer.surface_x("left", x, y), x)
    assert layer.candidates("right", x, y).tolist() == [0, 1]
    boxed = Layer(Polygon(np.array([[10.0, 0.0], [12.0, 0.0], [12.0, 2.0]])), (0.0, 0.0, 4.0), _flat_texture(0.2))
    # In the right view the box shifts left by the disparity: x in [6, 8].
    assert boxed.candidates("right", np.array([5.0, 7.0, 11.0]), np.array([1.0, 1.0, 1.0])).tolist() == [1]


def test_texture_sampling_is_bilinear_and_mirrored():
    image = np.arange(4 * 4 * 3, dtype=np.float32).reshape(4, 4, 3)
    texture = Texture(image, np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    np.testing.assert_allclose(texture.sample(np.array([2.0]), np.array([1.0])), image[1, 2][None], atol=1e-4)
    np.testing.assert_allclose(texture.sample(np.array([0.5]), np.array([0.0])),
                               ((image[0, 0] + image[0, 1]) / 2)[None], atol=1e-4)
    # Mirrored at the last pixel centre: x = 4 reads x = 2.
    np.testing.assert_allclose(texture.sample(np.array([4.0]), np.array([0.0])), image[0, 2][None], atol=1e-4)


@pytest.mark.parametrize("generator", GENERATORS)
def test_make_texture_and_photos(generator):
    rng = np.random.default_rng(0)
    textures = [make_texture(rng, 32, generator=generator) for _ in range(12)]
    for texture in textures:
        assert texture.shape == (32, 32, 3) and texture.dtype == np.float32
        assert texture.min() >= 0 and texture.max() <= 1
    assert len({float(t.std()) for t in textures}) == len(textures)
    assert "stereo_motorcycle" not in synthetic.COLOR_PHOTOS + synthetic.GRAY_PHOTOS + synthetic.patterns.PHOTOS
    for name in synthetic.COLOR_PHOTOS[:2] + synthetic.GRAY_PHOTOS[:1]:
        photo = synthetic.texture._photo(name)
        assert photo.ndim == 3 and photo.shape[2] == 3 and photo.max() <= 1


def test_scene_rejects_an_unknown_view_and_a_missing_background():
    with pytest.raises(ValueError, match="view"):
        _integer_scene().sample("middle", np.zeros(1), np.zeros(1))
    disc = Layer(Ellipse((5.0, 5.0), (2.0, 2.0), 0.0), (0.0, 0.0, 3.0), _flat_texture(0.5))
    for layers in ((), (disc,)):
        with pytest.raises(ValueError, match="background"):
            StereoScene(layers, 8, 8)


def test_dataset_items_are_deterministic_tensors():
    dataset = SyntheticStereo(3, size=(32, 64), seed=7, max_disp=24)
    assert len(dataset) == 3
    left, right, disparity, valid = dataset[1]
    assert left.shape == right.shape == (3, 32, 64) and left.dtype == torch.float32
    assert disparity.shape == valid.shape == (32, 64) and valid.dtype == torch.bool
    assert 0 <= left.min() and left.max() <= 1
    torch.testing.assert_close(valid, torch.isfinite(disparity) & (disparity > 0) & (disparity < 24))
    again = SyntheticStereo(3, size=(32, 64), seed=7, max_disp=24)[1]
    for a, b in zip(dataset[1], again):
        torch.testing.assert_close(a, b)
    assert not torch.equal(dataset[0][2], disparity)
    pair = dataset.pair(1)
    torch.testing.assert_close(torch.from_numpy(pair["disparity"]), disparity)
    assert pair["occlusion"].shape == (32, 64)
    with pytest.raises(IndexError):
        dataset.pair(3)


def test_dataset_transform_and_argument_checks():
    flipped = SyntheticStereo(1, size=(16, 32), transform=lambda l, r, d, v: (r, l, d, v))
    plain = SyntheticStereo(1, size=(16, 32))
    torch.testing.assert_close(flipped[0][0], plain[0][1])
    with pytest.raises(ValueError, match="n >= 1"):
        SyntheticStereo(0)
    with pytest.raises(ValueError, match="size"):
        SyntheticStereo(1, size=(4, 32))


@pytest.mark.parametrize("generator", GENERATORS)
def test_low_texture_probability_controls_the_share_of_low_texture_layers(generator):
    def vertical_gradients(p):
        rng = np.random.default_rng(5)
        textures = [make_texture(rng, 32, low_texture_p=p, generator=generator) for _ in range(40)]
        return np.array([np.abs(np.diff(t, axis=0)).mean() for t in textures])

    low, textured = vertical_gradients(1.0), vertical_gradients(0.0)
    assert (low < 0.02).all() and np.median(low) < 0.004
    assert np.median(textured) > 0.01
