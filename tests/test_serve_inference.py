"""The web server's own helpers that need no Gradio."""
from __future__ import annotations

import numpy as np

from acvstereo.serve.inference import ENLARGE_LIMIT, VIEW_DEPTH_PERCENTILE, Budget, _scale_note, view_points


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


def test_largest_enlargement_stays_within_the_budget_and_the_limit():
    budget = Budget(20_000)
    assert budget.largest_enlargement(64, 128) == ENLARGE_LIMIT  # 1.56 would fit
    assert budget.largest_enlargement(100, 150) == 1.15  # sqrt(20000 / 15000) = 1.1547
    assert budget.largest_enlargement(100, 200) == 1.0  # fills the budget
    assert budget.largest_enlargement(200, 200) == 1.0  # above it: downscale's business


def test_scale_note_says_why():
    assert _scale_note(1.0, 1.5) == ""
    assert "enlarged ×1.50" in _scale_note(1.5, 1.5)
    assert "to fit the size limit" in _scale_note(0.781, 1.0)
    assert "for the disparity range" in _scale_note(0.8, 1.5)
