"""``acvstereo evaluate --scale``: the views are resized for the model, the prediction is scored in the
ground truth's pixels."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from acvstereo.cli import main
from acvstereo.errors import InputError
from acvstereo.evaluation import PROTOCOLS, evaluate, prepare_inputs
from acvstereo.io import read_pfm
from evaluate_fixtures import (  # noqa: F401  (model_and_checkpoint: a module fixture)
    NoInference, normalised)
from predict_fixtures import one_thread  # noqa: F401  (autouse fixture: one torch thread)


class _ColumnCounter(torch.nn.Module):
    """Predicts, at every pixel, ``size`` times the width of the input it is given (as padded), so
    that what a scale does to the prediction's values and grid is exactly known."""

    input_multiple = 32

    def __init__(self, size: float) -> None:
        super().__init__()
        self.size, self.widths = size, []
        self.weight = torch.nn.Parameter(torch.zeros(1))

    def forward(self, left, right):
        self.widths.append(left.shape[-1])
        return [torch.full((left.shape[0], *left.shape[-2:]), self.size * left.shape[-1])]


def test_prepare_inputs_at_a_scale_resizes_the_views_and_restores_the_prediction():
    left, right = torch.rand(3, 40, 70), torch.rand(3, 40, 70)
    disparity, valid = torch.rand(40, 70), torch.ones(40, 70, dtype=torch.bool)
    l, r, gt, v, restore = prepare_inputs(left, right, disparity, valid, PROTOCOLS["middlebury"], 32, 0.5)
    assert l.shape == (3, 32, 64) and torch.equal(gt, disparity) and torch.equal(v, valid)
    torch.testing.assert_close(l[:, 12:, 29:], normalised(F.interpolate(left[None], size=(20, 35), mode="bilinear",
                                                                        align_corners=False, antialias=True)[0]))
    restored = restore(torch.full((32, 64), 3.0))
    assert restored.shape == (40, 70) and torch.allclose(restored, torch.full((40, 70), 6.0))
    l, _, _, _, restore = prepare_inputs(left, right, disparity, valid, PROTOCOLS["kitti2015"], 32, 2.0)
    assert l.shape == (3, 384, 1248) and (l[:, :304] == 0).all() and (l[:, :, 140:] == 0).all()
    assert torch.allclose(restore(torch.full((384, 1248), 3.0)), torch.full((40, 70), 1.5))
    with pytest.raises(InputError, match="crops"):
        prepare_inputs(left, right, disparity, valid, PROTOCOLS["sceneflow"], 16, 0.5)


def test_evaluate_at_a_scale_scores_the_prediction_in_the_ground_truths_pixels(tmp_path, capsys):
    root = tmp_path / "synth"
    assert main(["synth", "--out", str(root), "--n", "1", "--size", "64x128", "--max-disp", "24"]) == 0
    truth = read_pfm(root / "disp" / "000000.pfm")
    valid = (truth > 0) & (truth < 192)
    # At scale 0.5 the model sees 32x64 inputs: it predicts 0.1 * 64 px there, 12.8 px once restored.
    model = _ColumnCounter(0.1)
    result = evaluate(model, "folder", root, progress=False, scale=0.5)
    assert model.widths == [64] and result.meta["scale"] == 0.5
    assert result.summary()["epe"] == pytest.approx(np.abs(truth[valid] - 12.8).mean(), rel=1e-5)
    assert "scale" not in evaluate(_ColumnCounter(0.1), "folder", root, progress=False).meta
    with pytest.raises(InputError, match="crops"):
        evaluate(NoInference(), "sceneflow", root, scale=2.0)
    for bad in (0, -1.0, float("nan"), "2"):
        with pytest.raises(InputError, match="positive number"):
            evaluate(NoInference(), "folder", root, scale=bad)
    assert main(["evaluate", "--dataset", "folder", "--root", str(root), "--scale", "zero"]) == 2
    assert "--scale must be a number" in capsys.readouterr().err
