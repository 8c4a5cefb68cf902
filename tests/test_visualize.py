"""Colour maps, KITTI error maps and side-by-side figures."""
from __future__ import annotations

import numpy as np
import pytest

from acvstereo.errors import InputError
from acvstereo.visualize import colorize, colorize_confidence, error_map, side_by_side


def test_colorize_orders_colours_and_blanks_invalid():
    disparity = np.array([[0.0, 1.0, 2.0, np.nan]], np.float32)
    rgb = colorize(disparity, vmin=1.0, vmax=2.0, cmap="gray")
    assert rgb.dtype == np.uint8 and rgb.shape == (1, 4, 3)
    np.testing.assert_array_equal(rgb[0, 0], [0, 0, 0])
    np.testing.assert_array_equal(rgb[0, 3], [0, 0, 0])
    np.testing.assert_array_equal(rgb[0, 1], [0, 0, 0])
    np.testing.assert_array_equal(rgb[0, 2], [255, 255, 255])


def test_colorize_default_range_is_robust_to_an_outlier():
    disparity = np.concatenate([np.linspace(1, 10, 999), [1e6]]).reshape(10, 100).astype(np.float32)
    rgb = colorize(disparity, cmap="gray")
    assert len(np.unique(rgb[..., 0])) > 100  # the outlier did not flatten the picture
    assert np.all(colorize(np.zeros((3, 3))) == 0)  # nothing valid: all black


def test_colorize_confidence_fixed_scale():
    rgb = colorize_confidence(np.array([[0.0, 1.0]]), cmap="gray")
    np.testing.assert_array_equal(rgb, [[[0, 0, 0], [255, 255, 255]]])


def test_error_map_uses_kitti_colours():
    truth = np.array([[10.0, 10.0, 100.0, 0.0]], np.float32)
    prediction = np.array([[10.1, 14.0, 110.0, 5.0]], np.float32)
    rgb = error_map(prediction, truth)
    np.testing.assert_array_equal(rgb[0, 0], [49, 54, 149])    # 0.1 px: normalised 0.033
    np.testing.assert_array_equal(rgb[0, 1], [254, 224, 144])  # 4 px of 10: min(1.33, 8) -> [1, 2)
    np.testing.assert_array_equal(rgb[0, 2], [253, 174, 97])   # 10 px of 100: min(3.33, 2) -> [2, 4)
    np.testing.assert_array_equal(rgb[0, 3], [0, 0, 0])        # no ground truth
    masked = error_map(prediction, truth, valid=np.array([[False, True, True, True]]))
    np.testing.assert_array_equal(masked[0, 0], [0, 0, 0])


def test_side_by_side_renders_a_grid():
    panels = [np.zeros((20, 40, 3), np.uint8), np.ones((20, 40), np.float32)]
    one_row = side_by_side(panels, ["left", "disparity"])
    two_rows = side_by_side(panels, columns=1)
    assert one_row.dtype == np.uint8 and one_row.ndim == 3 and one_row.shape[2] == 3
    assert one_row.shape[1] > one_row.shape[0] and two_rows.shape[0] > two_rows.shape[1]


@pytest.mark.parametrize("call,message", [
    (lambda: colorize(np.zeros((2, 2, 3))), "2-D"),
    (lambda: colorize(np.ones((2, 2)), cmap="no-such-map"), "unknown matplotlib colour map"),
    (lambda: error_map(np.ones((2, 2)), np.ones((2, 3))), "differ in size"),
    (lambda: side_by_side([]), "at least one panel"),
    (lambda: side_by_side([np.zeros((2, 2))], ["a", "b"]), "2 titles for 1 panels"),
])
def test_visualize_errors(call, message):
    with pytest.raises(InputError, match=message):
        call()
