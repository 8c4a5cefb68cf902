"""The second-generation synthetic generator (v2) and the exact reproduction of the first (v1).

v2: every surface textured, dense clutter of many shapes, disparities spread over the range, curved
surfaces with exact inverse mapping, a shared camera with small left/right differences. The
geometry tests common to both generators (warp consistency, exact occlusion) are in
test_synthetic.py.
"""
from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest

from acvstereo.cli import main
from acvstereo.data.synthetic import (
    Bars,
    Blob,
    Ellipse,
    Everywhere,
    Holed,
    Layer,
    Polygon,
    Segment,
    Spokes,
    StereoScene,
    SyntheticStereo,
    Texture,
    generate_pair,
    random_scene,
)
from acvstereo.data.synthetic.layout_v1 import disparity_limits
from acvstereo.io import read_pfm
from synthetic_checks import consistent_fraction

SIZE = (64, 128)
MAX_DISP = 48
SEEDS = range(4)

# Computed with the generator as it was before v2 (the single-module synthetic.py), 64x96,
# max_disp 48: (seed, photometric, v1 kwargs) -> sha256[:16] of the disparity and of the occlusion
# bytes, and the mean of left/right times fixed weights (image values depend on OpenCV's resampling,
# so they are compared to 1e-5 rather than bit for bit).
BUNDLED_KWARGS = {"n_objects": (6, 16), "n_thin": (1, 4), "low_texture_p": 0.1}
V1_REFERENCE = [
    (0, True, {}, "91d0c9ee23a61cd8", "133ba0cab4c81f35", 0.1944332, 0.2026178),
    (0, False, BUNDLED_KWARGS, "082e047d9c32dc44", "898b32924984bedb", 0.2716643, 0.2674601),
    (1, True, {}, "b27daf49436e790a", "41ca5aaa4cf955d0", 0.2180855, 0.2007956),
    (1, False, BUNDLED_KWARGS, "0956bcf88f17b2dc", "58210581ad5c40c9", 0.2279717, 0.2208508),
    (2, True, {}, "d241677675c51258", "4f2da9f6c0980f2e", 0.1249523, 0.1124029),
    (2, False, BUNDLED_KWARGS, "055265a91429915a", "d7387ce47a79d563", 0.2772499, 0.2763942),
]


def _digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()[:16]


def _pair(seed: int, **kwargs) -> dict:
    return generate_pair(np.random.default_rng(seed), SIZE, MAX_DISP, **kwargs)


def _local_std(image: np.ndarray, window: int = 5) -> np.ndarray:
    gray = image.mean(axis=2)
    mean, mean_sq = cv2.blur(gray, (window, window)), cv2.blur(gray * gray, (window, window))
    return np.sqrt(np.maximum(mean_sq - mean * mean, 0))


@pytest.mark.parametrize("seed, photometric, kwargs, disparity, occlusion, left, right", V1_REFERENCE)
def test_v1_reproduces_the_original_generator(seed, photometric, kwargs, disparity, occlusion, left, right):
    pair = generate_pair(np.random.default_rng(seed), (64, 96), 48, photometric=photometric, generator="v1",
                         **kwargs)
    assert _digest(pair["disparity"]) == disparity and _digest(pair["occlusion"]) == occlusion
    weights = np.random.default_rng(123).random(pair["left"].shape)
    assert float((pair["left"] * weights).mean()) == pytest.approx(left, abs=1e-5)
    assert float((pair["right"] * weights).mean()) == pytest.approx(right, abs=1e-5)


def test_v1_scenes_keep_their_shapes_and_v2_scenes_are_richer():
    kinds_v1 = {type(layer.shape) for layer in random_scene(np.random.default_rng(0), SIZE, generator="v1").layers}
    assert kinds_v1 <= {Everywhere, Polygon, Ellipse, Segment}
    kinds_v2 = set()
    for seed in SEEDS:
        kinds_v2 |= {type(layer.shape) for layer in random_scene(np.random.default_rng(seed), SIZE).layers}
    assert {Everywhere, Polygon, Ellipse, Segment, Blob, Holed} <= kinds_v2


def test_every_surface_is_textured_when_low_texture_is_off():
    for seed in SEEDS:
        pair = _pair(seed, photometric=False, low_texture_p=0.0)
        textured = (_local_std(pair["left"]) > 0.01).mean()
        assert textured >= 0.9, f"seed {seed}: only {textured:.1%} of pixels textured"
    flat = [(_local_std(_pair(seed, photometric=False, low_texture_p=1.0)["left"]) > 0.01).mean() for seed in SEEDS]
    assert np.mean(flat) < 0.75  # only object edges and faint gradients left


def test_object_counts_follow_the_requested_ranges():
    for seed in SEEDS:
        scene = random_scene(np.random.default_rng(seed), SIZE, n_objects=(12, 15), n_thin=(2, 3))
        kinds = [type(layer.shape) for layer in scene.layers]
        assert kinds[0] is Everywhere and 2 <= kinds.count(Segment) <= 3
        assert 12 <= len(kinds) - 1 - kinds.count(Segment) <= 15
    counts = [len(random_scene(np.random.default_rng(seed), SIZE).layers) - 1 for seed in range(8)]
    assert min(counts) >= 11 and max(counts) <= 66 and max(counts) - min(counts) >= 10


def test_objects_cover_most_of_the_frame_and_occlude_each_other():
    coverage, occluded = [], []
    for seed in SEEDS:
        pair = _pair(seed, photometric=False)
        _, _, layer = pair["scene"].render("left")
        coverage.append((layer > 0).mean())
        occluded.append(pair["occlusion"][:, MAX_DISP:].mean())  # away from the out-of-frame strip
        assert len(np.unique(layer)) >= 8
    assert np.mean(coverage) >= 0.55 and min(coverage) >= 0.4
    assert np.mean(occluded) > 0.02


def test_disparities_spread_over_the_range_and_the_background_is_not_pinned_near_zero():
    low, high = disparity_limits(SIZE[1], MAX_DISP)
    span = high - low
    disparities, backgrounds = [], []
    for seed in range(6):
        pair = _pair(seed, photometric=False)
        _, _, layer = pair["scene"].render("left")
        disparities.append(pair["disparity"].ravel())
        backgrounds.append(np.median(pair["disparity"][layer == 0]))
    pooled = np.concatenate(disparities)
    assert np.median(backgrounds) > low + 0.1 * span
    assert np.percentile(pooled, 95) - np.percentile(pooled, 5) > 0.6 * span
    shares = np.histogram(pooled, bins=10, range=(low, high))[0] / pooled.size
    assert (shares[1:-1] > 0.03).all() and shares.max() < 0.25, np.round(shares, 3)


@pytest.mark.parametrize("max_disp", [6, 48, 192])
def test_max_disp_is_respected(max_disp):
    low, high = disparity_limits(SIZE[1], max_disp)
    for seed in range(3):
        disparity = generate_pair(np.random.default_rng(seed), SIZE, max_disp, photometric=False)["disparity"]
        assert disparity.min() >= low - 1e-6 and disparity.max() <= high + 1e-6 and high < max_disp


def test_surfaces_are_slanted_and_curved():
    scene = random_scene(np.random.default_rng(1), SIZE, MAX_DISP)
    planes = np.array([layer.plane[:2] for layer in scene.layers])
    curvatures = np.array([layer.curvature for layer in scene.layers])
    assert (np.abs(planes) > 1e-3).any(axis=1).mean() > 0.8
    assert (curvatures[1:, 0] != 0).mean() > 0.2 and (curvatures[:, 1] != 0).any()
    assert curvatures[0, 0] == 0  # the background curves along y only


def test_curved_layers_map_right_view_points_back_exactly():
    texture = Texture(np.zeros((4, 4, 3), np.float32), np.array([[1.0, 0, 0], [0, 1.0, 0]]))
    layer = Layer(Ellipse((30.0, 20.0), (15.0, 10.0), 0.2), (0.1, 0.05, 5.0), texture, (0.004, -0.002))
    x, y = np.meshgrid(np.linspace(10, 50, 41), np.linspace(8, 32, 25))
    x_right = x - layer.disparity(x, y)
    np.testing.assert_allclose(layer.surface_x("right", x_right, y), x, atol=1e-9)
    # Over the layer's box the exact disparity range bounds every point and is attained.
    box = layer.shape.bbox()
    low, high = layer.disparity_range(box)
    xs, ys = np.meshgrid(np.linspace(box[0], box[2], 201), np.linspace(box[1], box[3], 201))
    d = layer.disparity(xs, ys)
    assert low <= d.min() + 1e-9 and d.max() <= high + 1e-9
    assert d.min() - low < 1e-2 and high - d.max() < 1e-2
    # Where no surface point projects (past the turning point of the parabola) there is none.
    assert np.isnan(layer.surface_x("right", np.array([1e4]), np.array([20.0]))).all()


def test_exact_geometry_holds_on_a_curved_cluttered_scene():
    pair = _pair(3, photometric=False, n_objects=(40, 50))
    scene, disparity, visible = pair["scene"], pair["disparity"].astype(np.float64), ~pair["occlusion"]
    xs, ys = scene.pixel_grid()
    color, right_disparity, _ = scene.sample("right", xs - disparity, ys)
    np.testing.assert_allclose(color.reshape(pair["left"].shape)[visible], pair["left"][visible], atol=1e-4)
    np.testing.assert_allclose(right_disparity.reshape(SIZE)[visible], disparity[visible], atol=1e-6)
    assert visible.mean() > 0.4
    # Points in any order see the same surfaces.
    order = np.random.default_rng(0).permutation(xs.size)
    shuffled = scene.visible_surface("right", (xs - disparity).ravel()[order], ys.ravel()[order])
    for values, expected in zip(shuffled, scene.visible_surface("right", xs - disparity, ys)):
        np.testing.assert_array_equal(values, expected[order])


def test_blobs_and_holed_shapes():
    blob = Blob((10.0, 5.0), 4.0, (0.2, 0.1), (0.0, -0.1))
    angles = np.linspace(0, 2 * np.pi, 90)
    radius = 4.0 * (1 + 0.2 * np.cos(angles) + 0.1 * np.cos(2 * angles) - 0.1 * np.sin(2 * angles))
    for scale, inside in ((0.99, True), (1.01, False)):
        x, y = 10 + scale * radius * np.cos(angles), 5 + scale * radius * np.sin(angles)
        assert (blob.contains(x, y) == inside).all()
    x0, y0, x1, y1 = blob.bbox()
    outline_x, outline_y = 10 + radius * np.cos(angles), 5 + radius * np.sin(angles)
    assert x0 <= outline_x.min() and outline_x.max() <= x1 and y0 <= outline_y.min() and outline_y.max() <= y1
    assert x1 - x0 < 2 * 4.0 * 1.4 + 0.5  # tight: not the square of the largest possible radius
    ring = Holed(Ellipse((0.0, 0.0), (4.0, 4.0), 0.0), Ellipse((0.0, 0.0), (2.0, 2.0), 0.0))
    np.testing.assert_array_equal(ring.contains(np.array([0.0, 3.0, 5.0]), np.zeros(3)), [False, True, False])
    assert ring.bbox() == Ellipse((0.0, 0.0), (4.0, 4.0), 0.0).bbox()


def test_default_camera_keeps_the_views_photometrically_consistent():
    pairs = [_pair(seed) for seed in SEEDS]
    assert consistent_fraction(pairs) >= 0.7
    assert all(consistent_fraction([pair]) >= 0.4 for pair in pairs)
    for pair, clean in zip(pairs, (_pair(seed, photometric=False) for seed in SEEDS)):
        assert not np.array_equal(pair["left"], clean["left"])
        np.testing.assert_array_equal(pair["disparity"], clean["disparity"])
        assert 0 <= pair["left"].min() and pair["right"].max() <= 1 and pair["left"].dtype == np.float32


def test_asymmetry_scales_the_left_right_differences():
    fractions = [consistent_fraction([_pair(seed, asymmetry=asymmetry) for seed in SEEDS])
                 for asymmetry in (0.0, 1.0, 8.0)]
    assert fractions[0] >= fractions[1] - 0.02 and fractions[2] < fractions[1] - 0.1
    with pytest.raises(ValueError, match="asymmetry"):
        _pair(0, asymmetry=-1.0)
    with pytest.raises(ValueError, match="asymmetry"):
        _pair(0, generator="v1", asymmetry=2.0)


def test_generator_is_validated_and_the_background_may_not_curve_in_x():
    with pytest.raises(ValueError, match="generator"):
        _pair(0, generator="v3")
    with pytest.raises(ValueError, match="generator"):
        SyntheticStereo(1, size=(16, 32), generator="v0").pair(0)
    texture = Texture(np.zeros((4, 4, 3), np.float32), np.eye(2, 3))
    with pytest.raises(ValueError, match="y only"):
        StereoScene((Layer(Everywhere(), (0.0, 0.0, 2.0), texture, (1e-3, 0.0)),), 8, 8)


def test_dataset_and_cli_select_the_generator(tmp_path):
    v1 = SyntheticStereo(2, (32, 64), seed=3, max_disp=24, generator="v1").pair(1)
    v2 = SyntheticStereo(2, (32, 64), seed=3, max_disp=24).pair(1)
    expected_v1 = generate_pair(np.random.default_rng((3, 1)), (32, 64), 24, generator="v1")
    np.testing.assert_array_equal(v1["disparity"], expected_v1["disparity"])
    assert not np.array_equal(v1["disparity"], v2["disparity"])
    for generator, expected in (("v1", v1), ("v2", v2)):
        out = tmp_path / generator
        args = ["synth", "--out", str(out), "--n", "2", "--size", "32x64", "--seed", "3", "--max-disp", "24"]
        assert main(args + ["--generator", generator]) == 0
        np.testing.assert_array_equal(read_pfm(out / "disp" / "000001.pfm"), expected["disparity"])


# sha256[:16] of the disparity and the left image of v2 pairs (64x128, max_disp 48, photometric
# off), computed before lattices existed: without lattice_p the scenes are what they were.
V2_BEFORE_LATTICES = {0: ("e8caebd0aa6db2a5", "e0895463281e46b1"), 1: ("5e08c52ec288cf88", "c569bf0b7737dfcf")}


def test_bars_and_spokes_shapes():
    bars = Bars(0.0, 10.0, 1.0, phase=2.0)  # vertical bars at x = 2 + 10k, 2 px wide
    np.testing.assert_array_equal(bars.contains(np.array([2.0, 2.9, 3.1, 7.0, 12.5, -8.0]), np.zeros(6)),
                                  [True, True, False, False, True, True])
    tilted = Bars(np.pi / 2, 10.0, 1.0)  # horizontal bars: only y matters
    assert tilted.contains(np.array([123.0]), np.array([20.5]))[0] and not tilted.contains(np.array([0.0]),
                                                                                         np.array([5.0]))[0]
    spokes = Spokes((0.0, 0.0), 4, 1.0)  # rays along +x, +y, -x, -y
    x, y = np.array([10.0, 10.0, 0.5, -30.0, 7.0, 5.0]), np.array([0.9, 1.1, -20.0, 0.0, 7.0, 0.0])
    np.testing.assert_array_equal(spokes.contains(x, y), [True, False, True, True, False, True])
    assert bars.bbox() is None and spokes.bbox() is None
    with pytest.raises(ValueError, match="count >= 3"):
        Spokes((0.0, 0.0), 2, 1.0)


def _lattice_layers(scene: StereoScene) -> list[int]:
    """Indices of the layers that are lattices: a frame whose hole is an opening cut by bars or spokes."""
    return [i for i, layer in enumerate(scene.layers) if isinstance(layer.shape, Holed)
            and isinstance(layer.shape.hole, Holed) and isinstance(layer.shape.hole.hole, (Bars, Spokes))]


def test_lattices_show_what_lies_behind_between_their_bars():
    seen_through, bar_pixels = 0, 0
    for seed in SEEDS:
        pair = _pair(seed, photometric=False, lattice_p=1.0, n_thin=(0, 0))
        scene = pair["scene"]
        lattices = _lattice_layers(scene)
        assert lattices == list(range(1, len(scene.layers)))  # every object, no thin structures asked for
        _, _, layer = scene.render("left")
        xs, ys = scene.pixel_grid()
        for index in lattices:
            shape = scene.layers[index].shape
            inside = shape.contains(xs, ys)
            # The renderer shows the layer exactly where its shape holds and nothing nearer hides it.
            assert not (layer == index)[~inside].any()
            opening = shape.outer.contains(xs, ys) & ~inside
            seen_through += int((opening & (layer < index)).sum())
            bar = inside & shape.hole.outer.contains(xs, ys)  # bars (and hub) inside the frame's opening
            bar_pixels += int((bar & (layer == index)).sum())
    assert seen_through > 1000 and bar_pixels > 100


def test_scenes_with_lattices_keep_the_views_consistent_and_without_them_are_unchanged():
    pairs = [_pair(seed, photometric=False, lattice_p=0.5) for seed in SEEDS]
    assert consistent_fraction(pairs) >= 0.8
    assert any(_lattice_layers(pair["scene"]) for pair in pairs)
    for seed, (disparity, left) in V2_BEFORE_LATTICES.items():
        pair = _pair(seed, photometric=False)
        assert (_digest(pair["disparity"]), _digest(pair["left"])) == (disparity, left)
        assert not _lattice_layers(pair["scene"])


def test_lattice_probability_is_checked_and_only_for_v2_clutter():
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="lattice_p must be a probability"):
            random_scene(np.random.default_rng(0), SIZE, lattice_p=bad)
    for kwargs in ({"generator": "v1"}, {"layout": "driving"}):
        with pytest.raises(ValueError, match="lattice_p is an option of generator='v2' with layout='clutter'"):
            random_scene(np.random.default_rng(0), SIZE, lattice_p=0.5, **kwargs)


def test_synth_command_writes_lattices_and_refuses_them_elsewhere(tmp_path, capsys):
    out = tmp_path / "lattices"
    assert main(["synth", "--out", str(out), "--n", "1", "--size", "64x128", "--seed", "3", "--max-disp", "48",
                 "--lattices", "1", "--no-photometric"]) == 0
    expected = generate_pair(np.random.default_rng((3, 0)), SIZE, MAX_DISP, photometric=False, lattice_p=1.0)
    np.testing.assert_array_equal(read_pfm(out / "disp" / "000000.pfm"), expected["disparity"])
    for extra, message in ((["--lattices", "2"], "--lattices must be a probability"),
                           (["--lattices", "0.5", "--layout", "driving"], "--lattices is an option of --generator v2")):
        assert main(["synth", "--out", str(tmp_path / "x"), "--n", "1", *extra]) == 2
        assert message in capsys.readouterr().err
