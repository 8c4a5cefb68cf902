"""Checks shared by the synthetic-generator tests: the right view warped by the ground truth."""
from __future__ import annotations

import numpy as np


def right_at_x_minus_d(right: np.ndarray, disparity: np.ndarray) -> np.ndarray:
    """The right image linearly interpolated along rows at ``x − d``."""
    height, width = disparity.shape
    x = np.arange(width) - disparity.astype(np.float64)
    left_column = np.clip(np.floor(x).astype(int), 0, width - 2)
    weight = np.clip(x - left_column, 0, 1)[..., None]
    rows = np.arange(height)[:, None]
    return right[rows, left_column] * (1 - weight) + right[rows, left_column + 1] * weight


def consistent_fraction(pairs: list[dict]) -> float:
    """Share of non-occluded pixels with |L(x) − R(x − d)| < 8 grey levels in every channel."""
    hits, total = 0, 0
    for pair in pairs:
        visible = ~pair["occlusion"]
        error = np.abs(pair["left"] - right_at_x_minus_d(pair["right"], pair["disparity"])).max(axis=2) * 255
        hits, total = hits + int((error[visible] < 8).sum()), total + int(visible.sum())
    return hits / total
