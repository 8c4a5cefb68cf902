"""The predictor's confidence ranks errors (bundled weights on held-out synthetic pairs)."""
from __future__ import annotations

import numpy as np
import pytest

from acvstereo import StereoMatcher
from acvstereo.data.synthetic import SyntheticStereo

# Seed never used by the bundled-weights training (its train/val seeds are 0 and 999).
HELD_OUT_SEED = 4242


def decile_errors(confidence: np.ndarray, error: np.ndarray) -> tuple[float, float]:
    """Mean error of the most and of the least confident 10 % of pixels."""
    order = np.argsort(confidence)
    tenth = max(1, order.size // 10)
    return float(error[order[-tenth:]].mean()), float(error[order[:tenth]].mean())


def test_decile_errors_on_a_hand_made_ranking():
    confidence = np.arange(20, dtype=np.float32)
    error = np.arange(20, 0, -1, dtype=np.float32)
    assert decile_errors(confidence, error) == (1.5, 19.5)


@pytest.fixture(scope="module")
def held_out_errors():
    matcher = StereoMatcher()
    pairs = SyntheticStereo(4, size=(160, 288), seed=HELD_OUT_SEED, max_disp=96)
    confidences, errors = [], []
    for left, right, disparity, valid in pairs:
        prediction = matcher.predict(left.permute(1, 2, 0).numpy(), right.permute(1, 2, 0).numpy())
        mask = valid.numpy()
        confidences.append(prediction.confidence[mask])
        errors.append(np.abs(prediction.disparity - disparity.numpy())[mask])
    return np.concatenate(confidences), np.concatenate(errors)


def test_most_confident_decile_has_much_lower_error_than_least_confident(held_out_errors):
    confidence, error = held_out_errors
    assert ((confidence >= 0) & (confidence <= 1)).all()
    top, bottom = decile_errors(confidence, error)
    assert top < 0.5 * bottom, f"top-decile EPE {top:.3f} px vs bottom-decile {bottom:.3f} px"
