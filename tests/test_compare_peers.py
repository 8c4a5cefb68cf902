"""scripts/compare_peers.py: every method matched at a scale, brought back to the pair's size."""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

from acvstereo.demo import sgbm_disparity

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


@pytest.fixture
def peers(monkeypatch):
    monkeypatch.syspath_prepend(str(SCRIPTS))
    yield importlib.import_module("compare_peers")
    sys.modules.pop("compare_peers", None)


def shifted_pair(shift: int, height: int = 96, width: int = 160) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random-texture pair whose every pixel has disparity ``shift`` (the truth NaN where the
    right view has no match)."""
    rng = np.random.default_rng(0)
    texture = (rng.random((height, width + shift)) * 255).astype(np.uint8)
    texture = np.repeat(np.repeat(texture[::2, ::2], 2, 0), 2, 1)[:height, :width + shift]
    left = np.stack([texture[:, :width]] * 3, -1)
    right = np.stack([texture[:, shift:]] * 3, -1)
    truth = np.full((height, width), float(shift))
    truth[:, :shift] = np.nan
    return np.ascontiguousarray(left), np.ascontiguousarray(right), truth


def test_sgbm_at_scale_one_is_plain_sgbm(peers):
    left, right, truth = shifted_pair(8)
    expected = sgbm_disparity(left, right, max_disp=int(np.nanmax(truth) * 1.2) + 16)
    np.testing.assert_array_equal(peers.sgbm_method()(left, right, truth), expected)


@pytest.mark.parametrize("scale", [0.5, 1.5, 2.0])
def test_sgbm_at_a_scale_comes_back_at_the_pair_size_in_its_pixels(peers, scale):
    left, right, truth = shifted_pair(12)
    disparity = peers.sgbm_method(scale)(left, right, truth)
    assert disparity.shape == truth.shape
    known = np.isfinite(truth)
    known[:, :40] = False  # SGBM's left band without a full search range
    assert np.median(np.abs(disparity[known] - 12.0)) < 0.5
