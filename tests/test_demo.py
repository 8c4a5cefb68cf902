"""The demo path and the bundled weights (issue: bundled weights + `make demo`)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from acvstereo import create_model
from acvstereo.checkpoint import detect_architecture, read_state_dict
from acvstereo.cli import main
from acvstereo.demo import fill_from_left, load_motorcycle, run_demo, sgbm_disparity
from acvstereo.errors import InputError
from acvstereo.io import read_pfm
from acvstereo.metrics import score
from acvstereo.predict import bundled_checkpoint

BUNDLED = "fast_acvnet"


def test_bundled_weights_load_into_registered_architecture():
    path = bundled_checkpoint(BUNDLED)
    assert path.is_file(), f"bundled weights missing: {path}"
    assert detect_architecture(path) == BUNDLED
    model = create_model(BUNDLED, checkpoint=str(path))
    state = read_state_dict(path)
    assert all(torch.equal(model.state_dict()[k], v) for k, v in state.items())
    assert path.stat().st_size < 20e6


def test_demo_on_downscaled_pair_writes_outputs_with_finite_scores(tmp_path):
    out = tmp_path / "demo"
    report = tmp_path / "scores.json"
    assert main(["demo", "--out", str(out), "--scale", "0.25", "--json", str(report)]) == 0
    for name in ("disparity.pfm", "disparity.png", "confidence.png", "error.png", "sgbm.png", "figure.png"):
        assert (out / name).stat().st_size > 0, name
    scores = json.loads(report.read_text())
    for row in (scores, scores["sgbm"]):
        assert all(math.isfinite(row[key]) for key in ("epe", "bad2", "seconds"))
        assert 0 <= row["bad2"] <= 100
    left, _, _ = load_motorcycle(0.25)
    assert read_pfm(out / "disparity.pfm").shape == left.shape[:2]


def test_demo_refuses_to_replace_files_it_did_not_write(tmp_path):
    (tmp_path / "figure.png").write_bytes(b"mine")
    with pytest.raises(InputError, match="--overwrite"):
        run_demo(tmp_path, scale=0.1)
    assert (tmp_path / "figure.png").read_bytes() == b"mine"


def test_load_motorcycle_scales_images_and_disparity_together():
    left, right, disparity = load_motorcycle(0.5)
    full = load_motorcycle()[2]
    assert left.shape == right.shape == disparity.shape + (3,)
    assert disparity.shape == (250, 370) or disparity.shape == (250, 371)
    assert np.nanmax(disparity) == pytest.approx(np.nanmax(full) * 0.5, rel=0.02)
    with pytest.raises(InputError):
        load_motorcycle(3.0)


def test_fill_from_left_takes_the_nearest_valid_value_on_the_left():
    disparity = np.array([[0.0, 5.0, 0.0, 0.0, 7.0, 0.0]], dtype=np.float32)
    invalid = np.array([[True, False, True, True, False, True]])
    assert fill_from_left(disparity, invalid).tolist() == [[0.0, 5.0, 5.0, 5.0, 7.0, 7.0]]


def test_sgbm_recovers_a_constant_shift():
    rng = np.random.default_rng(0)
    right = (rng.random((64, 160, 3)) * 255).astype(np.uint8)
    left = np.roll(right, 12, axis=1)  # left(x) = right(x - 12): disparity 12
    disparity = sgbm_disparity(left, right, max_disp=32)
    core = disparity[8:-8, 40:-8]
    assert np.median(core) == pytest.approx(12, abs=0.5)


def test_motorcycle_folder_reads_back_as_the_demo_pair(tmp_path):
    from acvstereo.data import StereoFolder
    from acvstereo.demo import save_motorcycle_folder

    folder = StereoFolder(save_motorcycle_folder(tmp_path / "moto"))
    left, _, disparity, valid = folder[0]
    expected_left, _, expected = load_motorcycle()
    assert len(folder) == 1 and left.shape == (3, *expected.shape)
    assert torch.equal((left * 255).round().byte().permute(1, 2, 0), torch.from_numpy(expected_left))
    assert torch.equal(valid, torch.from_numpy(np.isfinite(expected)))
    assert torch.allclose(disparity[valid], torch.from_numpy(expected[np.isfinite(expected)]))


# What the committed weights score on the demo pair at half scale (fp32, every pixel with ground
# truth). An export must not be worse by more than the margin; exporting better weights lowers these.
COMMITTED_HALF_SCALE = {"epe": 1.224, "bad2": 11.08}
REGRESSION_MARGIN = {"epe": 0.05, "bad2": 0.5}


def test_bundled_weights_do_not_regress_on_the_demo_pair():
    from acvstereo.predict import StereoMatcher

    left, right, truth = load_motorcycle(0.5)
    scores = score(StereoMatcher(BUNDLED).predict(left, right).disparity, truth, 0.0)
    for metric, committed in COMMITTED_HALF_SCALE.items():
        assert getattr(scores, metric) <= committed + REGRESSION_MARGIN[metric], (metric, scores)
