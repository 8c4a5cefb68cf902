"""Photographs on the surfaces of the driving layout: real image detail, the geometry untouched."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from acvstereo.cli import main
from acvstereo.data.synthetic import generate_pair, random_scene
from acvstereo.data.synthetic.driving import driving_scene, random_street
from acvstereo.data.synthetic.patterns import PHOTOS
from acvstereo.data.synthetic.photo_textures import (MAX_SIDE, photo_bank, photo_patch, relative_detail, with_photo,
                                                     with_photo_textures)
from acvstereo.data.synthetic.scene import Layer
from acvstereo.data.synthetic.shapes import Everywhere
from acvstereo.data.synthetic.texture import Texture
from synthetic_checks import consistent_fraction

SIZE = (96, 320)
MAX_DISP = 192


def _write_photos(folder, images: dict[str, np.ndarray]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, image in images.items():
        cv2.imwrite(str(folder / name), image)


def test_photo_bank_reads_a_folder_in_name_order_without_the_excluded_scenes(tmp_path):
    rng = np.random.default_rng(0)
    gray = rng.integers(0, 256, (40, 60), dtype=np.uint8)
    big = rng.integers(0, 256, (MAX_SIDE * 2, 100, 3), dtype=np.uint8)
    _write_photos(tmp_path, {"b_gray.png": gray, "a_big.png": big, "c_held_out.png": gray})
    (tmp_path / "notes.txt").write_text("not an image")
    bank = photo_bank(str(tmp_path), ("c_held_out",))
    assert [photo.shape for photo in bank] == [(MAX_SIDE, 50, 3), (40, 60, 3)]
    assert all(photo.dtype == np.uint8 for photo in bank)
    np.testing.assert_array_equal(bank[1], np.repeat(gray[..., None], 3, axis=2))


def test_photo_bank_errors_name_the_folder(tmp_path):
    with pytest.raises(ValueError, match="photo_dir is not a folder"):
        photo_bank(str(tmp_path / "missing"))
    _write_photos(tmp_path, {"only.png": np.zeros((8, 8), np.uint8)})
    with pytest.raises(ValueError, match="no images .* outside photo_exclude"):
        photo_bank(str(tmp_path), ("only",))


def test_the_default_bank_is_the_bundled_photographs():
    bank = photo_bank()
    assert len(bank) == len(PHOTOS)
    assert all(photo.ndim == 3 and photo.shape[2] == 3 and photo.dtype == np.uint8 for photo in bank)


def test_photo_patch_has_the_asked_size_also_beyond_a_small_photo():
    small = (np.arange(12 * 16 * 3) % 256).astype(np.uint8).reshape(12, 16, 3)
    for height, width in [(5, 7), (40, 300)]:
        patch = photo_patch(np.random.default_rng(1), (small,), height, width)
        assert patch.shape == (height, width, 3) and patch.dtype == np.float32
        assert 0 <= patch.min() and patch.max() <= 1 and patch.std() > 0.01
    again = photo_patch(np.random.default_rng(1), (small,), 5, 7)
    np.testing.assert_array_equal(again, photo_patch(np.random.default_rng(1), (small,), 5, 7))


def test_relative_detail_is_the_photo_around_one():
    patch = np.random.default_rng(2).uniform(0.2, 0.8, (30, 40, 3)).astype(np.float32)
    detail = relative_detail(patch, 1.0)
    np.testing.assert_allclose(detail.reshape(-1, 3).mean(axis=0), 1.0, atol=2e-3)
    np.testing.assert_allclose(relative_detail(np.full((4, 4, 3), 0.3, np.float32), 0.7), 1.0, atol=1e-3)
    assert relative_detail(patch, 0.5).std() < detail.std()


def test_with_photo_changes_only_the_texture():
    image = np.full((20, 30, 3), 0.5, np.float32)
    layer = Layer(Everywhere(), (0.1, 0.0, 3.0), Texture(image, np.array([[1.0, 0, 0], [0, 1.0, 0]])))
    photo = np.random.default_rng(3).integers(0, 256, (50, 50, 3), dtype=np.uint8)
    textured = with_photo(np.random.default_rng(4), layer, (photo,))
    assert (textured.shape, textured.plane, textured.opacity, textured.reflection) == \
        (layer.shape, layer.plane, layer.opacity, layer.reflection)
    np.testing.assert_array_equal(textured.texture.matrix, layer.texture.matrix)
    assert textured.texture.image.shape == image.shape and textured.texture.image.std() > 0.02
    flat = with_photo(np.random.default_rng(4), layer, (np.full((50, 50, 3), 90, np.uint8),))
    np.testing.assert_allclose(flat.texture.image, image, atol=1e-3)


def test_with_photo_textures_takes_each_layer_with_its_probability():
    layer = Layer(Everywhere(), (0.0, 0.0, 1.0), Texture(np.full((8, 8, 3), 0.5, np.float32), np.eye(2, 3)))
    photo = np.random.default_rng(5).integers(0, 256, (20, 20, 3), dtype=np.uint8)
    assert all(out is layer for out in with_photo_textures(np.random.default_rng(6), [layer] * 5, (photo,), 0.0))
    assert all(out is not layer for out in with_photo_textures(np.random.default_rng(6), [layer] * 5, (photo,), 1.0))
    share = np.mean([out is not layer for out in with_photo_textures(np.random.default_rng(7), [layer] * 400,
                                                                      (photo,), 0.3)])
    assert 0.22 < share < 0.38


@pytest.mark.parametrize("seed", range(3))
def test_photos_change_the_streets_colours_not_their_geometry(seed):
    def scene(photo_p: float):
        rng = np.random.default_rng(seed)
        return driving_scene(rng, random_street(rng, SIZE, MAX_DISP), furniture_p=1.0, photo_p=photo_p)

    plain, photographed = scene(0.0), scene(1.0)
    plain_left, plain_disparity, plain_layers = plain.render("left")
    left, disparity, layers = photographed.render("left")
    np.testing.assert_array_equal(disparity, plain_disparity)
    np.testing.assert_array_equal(layers, plain_layers)
    np.testing.assert_array_equal(photographed.layers[0].texture.image, plain.layers[0].texture.image)  # the sky
    assert np.abs(left - plain_left).mean() > 0.01


def test_photographed_pairs_stay_photo_consistent(tmp_path):
    rng = np.random.default_rng(8)
    _write_photos(tmp_path, {f"{i}.png": rng.integers(0, 256, (64, 96, 3), dtype=np.uint8) for i in range(3)})
    pairs = [generate_pair(np.random.default_rng(seed), SIZE, MAX_DISP, photometric=False, layout="driving",
                           photo_p=1.0, photo_dir=str(tmp_path)) for seed in range(3)]
    assert consistent_fraction(pairs) >= 0.8


def test_photo_options_are_checked():
    with pytest.raises(ValueError, match="photo_dir needs photo_p > 0"):
        random_scene(np.random.default_rng(0), SIZE, MAX_DISP, layout="driving", photo_dir=".")


@pytest.mark.parametrize("bad, message", [(["--photo-dir", "."], "--photo-dir needs --photos"),
                                          (["--photos", "1", "--photo-dir", "missing"], "not a folder")])
def test_synth_rejects_bad_photo_options(tmp_path, capsys, bad, message):
    assert main(["synth", "--out", str(tmp_path / "x"), "--layout", "driving", *bad]) == 2
    error = capsys.readouterr().err
    assert message in error and error.count("\n") == 1
