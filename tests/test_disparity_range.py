"""Pairs beyond the 192 px disparity range: the warning, ``scale="auto"`` / ``--scale auto`` (from a
quick pass or a calibration) and their errors, with the bundled weights on small synthetic pairs."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from PIL import Image
from torch import nn

from acvstereo.cli import main as cli_main
from acvstereo.disparity_range import probe_scale
from acvstereo.errors import InputError
from acvstereo.predict import (DisparityRangeWarning, StereoMatcher, expected_disparity, fitting_scale,
                               range_warning, resized_images, scaled_size)

from predict_fixtures import one_thread  # noqa: F401  (autouse fixture: one torch thread)
from serve_fixtures import texture

SIZE = (96, 448)
# Two fronto-parallel layers: the top rows just under the limit, the bottom rows beyond it.
LAYERS = (178, 240)


def layered_pair(size: tuple[int, int] = SIZE, shifts: tuple[int, ...] = LAYERS) -> tuple[np.ndarray, ...]:
    """Left, right (uint8) and the true disparity of horizontal bands of constant disparity ``shifts``."""
    height, width = size
    rows = np.repeat(np.array(shifts), height // len(shifts))
    scene = texture(height, width + max(shifts), seed=0)
    right = np.stack([scene[y, shift:shift + width] for y, shift in enumerate(rows)])
    truth = np.repeat(rows[:, None].astype(np.float32), width, axis=1)
    return np.ascontiguousarray(scene[:, :width]), right, truth


def layer_errors(disparity: np.ndarray, truth: np.ndarray) -> list[float]:
    """The median error of each layer, over the pixels that see their match in the right view."""
    seen = np.arange(truth.shape[1])[None, :] >= truth
    return [float(np.median(np.abs(disparity - truth)[seen & (truth == shift)])) for shift in LAYERS]


class Recording(nn.Module):
    """The matcher's network, recording the size of every input it runs on."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model
        self.sizes: list[tuple[int, int]] = []

    def forward(self, left, right, **kwargs):
        self.sizes.append(tuple(left.shape[-2:]))
        return self.model(left, right, **kwargs)


@pytest.fixture(scope="module")
def matcher():
    return StereoMatcher()


@pytest.fixture(scope="module")
def pair():
    return layered_pair()


def test_a_pair_beyond_the_range_warns_once_with_the_rule_and_the_remedy(pair):
    left, right, truth = pair
    matcher = StereoMatcher()  # its own: the warning comes once per matcher
    with pytest.warns(DisparityRangeWarning, match=r"within 16 px of the 192 px disparity limit .*more than 1%"
                                                   r".*--scale auto / scale='auto'"):
        result = matcher.predict(left, right)
    assert result.scale == 1.0
    assert layer_errors(result.disparity, truth)[1] > 50, "the layer beyond the limit should come out wrong"
    with warnings.catch_warnings():
        warnings.simplefilter("error", DisparityRangeWarning)
        matcher.predict(left, right)


def test_scale_auto_picks_a_smaller_scale_that_brings_the_pair_in_range(matcher, pair):
    left, right, truth = pair
    result = matcher.predict(left, right, scale="auto")
    # The quick pass sees ~240 px at its 99.5th percentile: 0.9 * 192 / 240 = 0.72.
    assert 0.65 <= result.scale <= 0.75
    assert range_warning(result) is None
    assert max(layer_errors(result.disparity, truth)) < 5
    assert result.disparity.shape == SIZE
    small, _, _ = layered_pair((64, 128), (4, 8))
    assert matcher.predict(small, np.roll(small, -4, axis=1), scale="auto").scale == 1.0


def test_scale_auto_from_a_calibration_runs_no_quick_pass(matcher, pair):
    left, right, _ = pair
    # Calibrated on images twice as wide: vmax 480 px there is 240 px here.
    calib = {"vmax": 480.0, "ndisp": 600, "width": 2 * SIZE[1]}
    assert expected_disparity(calib, SIZE[1]) == 240.0
    assert expected_disparity({"ndisp": 300}, SIZE[1]) == 300.0
    assert expected_disparity({"focal": 721.5, "baseline": 0.54}, SIZE[1]) is None  # KITTI: the quick pass
    original, matcher.model = matcher.model, Recording(matcher.model)
    try:
        result = matcher.predict(left, right, scale="auto", calib=calib)
        assert len(matcher.model.sizes) == 1, "a calibration with vmax needs no quick pass"
    finally:
        matcher.model = original
    assert result.scale == fitting_scale(240.0) == 0.72


def test_scale_auto_enlarges_a_pair_up_to_max_scale_where_its_disparities_leave_room(matcher, pair):
    small, _, _ = layered_pair((64, 128), (4, 8))
    result = matcher.predict(small, np.roll(small, -4, axis=1), scale="auto", max_scale=1.5)
    assert result.scale == 1.5 and result.disparity.shape == (64, 128)
    left, right, _ = pair
    calib = {"vmax": 240.0, "width": SIZE[1]}
    assert matcher.predict(left, right, scale="auto", calib=calib, max_scale=2).scale == 0.72  # no room
    assert fitting_scale(100.0, 192, 2.0) == 1.72 and fitting_scale(0.0, max_scale=1.5) == 1.5


def test_bad_scales_and_a_calibration_without_auto_are_clear_errors(matcher, pair):
    left, right, _ = pair
    for scale in ("big", ""):
        with pytest.raises(InputError, match=f"scale must be a positive number or 'auto', got '{scale}'"):
            matcher.predict(left, right, scale=scale)
    with pytest.raises(InputError, match="calib is read by scale='auto' only"):
        matcher.predict(left, right, scale=0.5, calib={"vmax": 240.0})
    with pytest.raises(InputError, match="max_scale is read by scale='auto' only"):
        matcher.predict(left, right, max_scale=2.0)
    for max_scale in (0.5, "big", float("inf")):
        with pytest.raises(InputError, match="max_scale must be a number >= 1"):
            matcher.predict(left, right, scale="auto", max_scale=max_scale)


def _save_pair(folder, pair) -> tuple[str, str]:
    paths = folder / "left.png", folder / "right.png"
    for path, image in zip(paths, pair[:2]):
        Image.fromarray(image).save(path)
    return str(paths[0]), str(paths[1])


def test_cli_warns_names_the_pair_and_scale_auto_prints_the_scale(tmp_path, capsys, pair):
    left, right = _save_pair(tmp_path, pair)
    calib = tmp_path / "calib.txt"
    calib.write_text("cam0=[500 0 224; 0 500 48; 0 0 1]\ncam1=[500 0 224; 0 500 48; 0 0 1]\ndoffs=0\n"
                     f"baseline=100\nwidth={SIZE[1]}\nheight={SIZE[0]}\nndisp=260\nvmax=240\n")
    assert cli_main(["predict", left, right, "-o", str(tmp_path / "plain"), "--npy"]) == 0
    error = capsys.readouterr().err
    warned = [line for line in error.splitlines() if "warning" in line]
    assert len(warned) == 1 and warned[0].startswith("acvstereo predict: warning: left: ")
    assert "within 16 px of the 192 px disparity limit" in warned[0]
    assert cli_main(["predict", left, right, "-o", str(tmp_path / "auto"), "--npy", "--scale", "auto",
                     "--calib", str(calib)]) == 0
    captured = capsys.readouterr()
    assert "left: matched at scale 0.72 (--scale auto)" in captured.out and "warning" not in captured.err
    assert cli_main(["predict", left, right, "-o", str(tmp_path / "bad"), "--scale", "big"]) == 2
    assert "--scale must be a number or 'auto', got 'big'" in capsys.readouterr().err
    assert cli_main(["predict", left, right, "-o", str(tmp_path / "up"), "--npy", "--scale", "auto",
                     "--calib", str(calib), "--max-scale", "2"]) == 0
    assert "left: matched at scale 0.72 (--scale auto)" in capsys.readouterr().out
    assert cli_main(["predict", left, right, "-o", str(tmp_path / "bad2"), "--max-scale", "2"]) == 2
    assert "--max-scale is read by --scale auto only" in capsys.readouterr().err
    assert cli_main(["predict", left, right, "-o", str(tmp_path / "bad3"), "--scale", "auto", "--max-scale", "0.5"]) == 2
    assert "--max-scale must be a number >= 1, got '0.5'" in capsys.readouterr().err


def test_scaled_size_and_resized_images():
    assert scaled_size(1.5, 40, 70) == (60, 105) and scaled_size(1.0, 40, 70) == (40, 70)
    with pytest.raises(InputError, match="too small to match"):
        scaled_size(0.01, 40, 70)
    images = torch.rand(2, 3, 40, 70)
    assert resized_images(images, (40, 70)) is images
    torch.testing.assert_close(resized_images(images, (20, 35)), torch.nn.functional.interpolate(
        images, size=(20, 35), mode="bilinear", align_corners=False, antialias=True))
    torch.testing.assert_close(resized_images(images, (80, 140)), torch.nn.functional.interpolate(
        images, size=(80, 140), mode="bilinear", align_corners=False))


def test_probe_scale_is_a_quarter_but_keeps_small_images_matchable():
    assert probe_scale(1000, 2000) == 0.25
    assert probe_scale(128, 512) == 0.5
    assert probe_scale(40, 100) == 1.0
