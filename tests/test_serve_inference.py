"""The web server's own helpers that need no Gradio."""
from __future__ import annotations

import numpy as np

from acvstereo.serve.inference import VIEW_DEPTH_PERCENTILE, view_points


def test_view_points_leave_out_the_far_outliers_and_turn_y_up():
    rng = np.random.default_rng(0)
    scene = np.concatenate([rng.uniform(-1, 1, (1000, 2)), rng.uniform(10, 40, (1000, 1)), rng.uniform(0, 255, (1000, 3))], 1)
    far = scene[:5].copy()
    far[:, 2] = 5000.0  # disparities near zero
    points = np.concatenate([scene, far])
    shown = view_points(points)
    assert shown[:, 2].max() <= 40
    assert len(shown) >= len(points) * VIEW_DEPTH_PERCENTILE / 100 - 1
    kept = np.isin(points[:, 2], shown[:, 2])
    np.testing.assert_array_equal(shown[:, 1], -points[kept, 1])
    np.testing.assert_array_equal(shown[:, [0, 2, 3, 4, 5]], points[kept][:, [0, 2, 3, 4, 5]])
    assert points[-1, 2] == 5000.0  # the caller's points are left as they were


def test_view_points_of_an_empty_cloud_is_empty():
    assert view_points(np.zeros((0, 6))).shape == (0, 6)
