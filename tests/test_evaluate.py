"""``acvstereo evaluate`` end to end on tiny datasets in every supported layout.

Each layout is written to tmp_path from synthetic pairs; the reported metrics must equal
``acvstereo.metrics`` computed on the model's outputs for inputs prepared independently here.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from acvstereo import metrics
from acvstereo.cli import main
from acvstereo.errors import InputError
from acvstereo.evaluation import PROTOCOLS, evaluate, image_tally, predict_disparity, prediction_path, prepare_inputs
from acvstereo.io import read_kitti_disparity, read_pfm
from evaluate_fixtures import (  # noqa: F401  (model_and_checkpoint: a module fixture)
    assert_summary, evaluate_cli, kitti2012_tree, kitti_pad_inputs, middlebury_style_scene, model_and_checkpoint,
    normalised, read_views, run_model, synthetic_pair, write_ground_truth_pfm, write_kitti_frame, write_views)
from predict_fixtures import one_thread  # noqa: F401  (autouse fixture: one torch thread)


def test_sceneflow_bottom_right_crop(tmp_path, model_and_checkpoint, capsys):
    model, checkpoint = model_and_checkpoint
    root = tmp_path / "sf"
    pair = synthetic_pair(0, (72, 136))
    frame = root / "FlyingThings3D" / "frames_finalpass" / "TEST" / "A" / "0000"
    write_views(frame / "left" / "0006.png", frame / "right" / "0006.png", pair)
    write_ground_truth_pfm(root / "FlyingThings3D" / "disparity" / "TEST" / "A" / "0000" / "left" / "0006.pfm", pair["disparity"])
    summary = evaluate_cli(tmp_path, checkpoint, "sceneflow", root)
    left, right = read_views(frame / "left" / "0006.png", frame / "right" / "0006.png")
    # 72x136 -> the largest multiple of 32 below, taken at the bottom right: 64x128.
    pred = run_model(model, normalised(left[:, 8:, 8:]), normalised(right[:, 8:, 8:]))
    assert_summary(summary, [metrics.standard_tally(pred, pair["disparity"][8:, 8:])], ())
    printed = capsys.readouterr().out
    assert "per-image mean" in printed and "thres3" in printed
    rows = list(csv.DictReader(open(tmp_path / "sceneflow.csv")))
    assert rows[0]["name"] == "flyingthings3d/TEST/A/0000/left/0006"
    assert float(rows[0]["epe"]) == pytest.approx(summary["epe"], rel=1e-6)


def test_kitti2015_pads_top_right_to_384x1248_and_scores_foreground(tmp_path, model_and_checkpoint):
    model, checkpoint = model_and_checkpoint
    root, frame = tmp_path / "kitti15", "000001_10.png"
    pair = synthetic_pair(1, (48, 96))
    training = root / "training"
    sparse = np.where(np.arange(96)[None, :] % 3 == 0, 0.0, pair["disparity"]).astype(np.float32)
    write_kitti_frame(training, ("image_2", "image_3", "disp_occ_0", "disp_noc_0"), frame, pair, sparse)
    obj = np.zeros((48, 96), np.uint8)
    obj[:, 40:] = 3
    (training / "obj_map").mkdir()
    from PIL import Image

    Image.fromarray(obj).save(training / "obj_map" / frame)
    summary = evaluate_cli(tmp_path, checkpoint, "kitti2015", root, "--save-dir", str(tmp_path / "pred"))
    left, right = read_views(training / "image_2" / frame, training / "image_3" / frame)
    pred = run_model(model, *kitti_pad_inputs(left, right, (384, 1248)))[384 - 48:, :96]
    gt, _ = read_kitti_disparity(training / "disp_occ_0" / frame)
    gt_noc, _ = read_kitti_disparity(training / "disp_noc_0" / frame)
    tally = metrics.standard_tally(pred, gt).merge(metrics.kitti2015_tally(pred, gt, obj, gt_noc=gt_noc))
    assert_summary(summary, [tally], ("d1_bg", "d1_fg", "d1_all", "d1_bg_noc", "d1_fg_noc", "d1_all_noc"))
    saved, _ = read_kitti_disparity(tmp_path / "pred" / "disp_0" / frame)
    assert np.abs(saved - np.clip(pred, 0, None)).max() <= 1 / 512 + 1e-6


def test_kitti2012_noc_and_all_and_test_split_submission(tmp_path, model_and_checkpoint):
    model, _ = model_and_checkpoint
    root, training, frame, pair = kitti2012_tree(tmp_path)
    # min_size (0, 0): pad to the next multiple only (64x128 already is one) to keep the test fast.
    result = evaluate(model, "kitti2012", root, min_size=(0, 0), progress=False)
    left, right = read_views(training / "colored_0" / frame, training / "colored_1" / frame)
    pred = run_model(model, normalised(left), normalised(right))
    gt_all, _ = read_kitti_disparity(training / "disp_occ" / frame)
    gt_noc, _ = read_kitti_disparity(training / "disp_noc" / frame)
    tally = metrics.standard_tally(pred, gt_all).merge(metrics.kitti2012_tally(pred, gt_noc, gt_all))
    assert_summary(result.summary(), [tally], ("bad2_noc", "bad3_all", "epe_noc", "epe_all"))
    assert result.summary()["bad3_noc"] <= 100 and "bad5_all" in result.table()

    testing = root / "testing"
    write_views(testing / "colored_0" / "000000_10.png", testing / "colored_1" / "000000_10.png", pair)
    submission = evaluate(model, "kitti2012", root, "test", min_size=(0, 0), save_dir=tmp_path / "sub", progress=False)
    saved, _ = read_kitti_disparity(tmp_path / "sub" / "disp_0" / "000000_10.png")
    assert saved.shape == (64, 128) and submission.summary()["n_images"] == 0
    assert submission.rows == [{"name": "000000_10", "counted": False, "valid_fraction": 0.0}]
    with pytest.raises(InputError, match="already exist"):
        evaluate(model, "kitti2012", root, "test", min_size=(0, 0), save_dir=tmp_path / "sub", progress=False)


def _pad_top_left_prediction(model, scene: Path, size: tuple[int, int]) -> np.ndarray:
    left, right = read_views(scene / "im0.png", scene / "im1.png")
    height, width = left.shape[-2:]
    top, start = size[0] - height, size[1] - width
    pad = (start, 0, top, 0)  # black pixels, before normalising
    pred = run_model(model, normalised(F.pad(left, pad)), normalised(F.pad(right, pad)))
    return pred[top:, start:]


def test_middlebury_pads_top_left_and_scores_nonoccluded(tmp_path, model_and_checkpoint):
    model, checkpoint = model_and_checkpoint
    root = tmp_path / "mb"
    scene = root / "MiddEval3" / "trainingH" / "Piano"
    pair = synthetic_pair(3, (50, 100))
    nocc = middlebury_style_scene(scene, scene, pair)
    summary = evaluate_cli(tmp_path, checkpoint, "middlebury", root)
    pred = _pad_top_left_prediction(model, scene, (64, 128))
    gt = np.where(np.isfinite(read_pfm(scene / "disp0GT.pfm")), read_pfm(scene / "disp0GT.pfm"), 0)
    tally = metrics.standard_tally(pred, gt, nocc).merge(metrics.middlebury_tally(pred, gt, nocc))
    assert_summary(summary, [tally], ("bad2",))
    assert summary["bad2"] == pytest.approx(summary["thres2"])


def test_middlebury_quarter_resolution(tmp_path, model_and_checkpoint, capsys):
    model, checkpoint = model_and_checkpoint
    root = tmp_path / "mb"
    scene = root / "MiddEval3" / "trainingQ" / "Motorcycle"
    nocc = middlebury_style_scene(scene, scene, synthetic_pair(5, (40, 60)))
    base = ["evaluate", "--dataset", "middlebury", "--root", str(root), "--checkpoint", str(checkpoint)]
    assert main(base) == 2
    assert "found trainingQ/ — pass --resolution Q" in capsys.readouterr().err
    summary = evaluate_cli(tmp_path, checkpoint, "middlebury", root, "--resolution", "Q")
    pred = _pad_top_left_prediction(model, scene, (64, 64))
    gt = read_pfm(scene / "disp0GT.pfm")
    gt = np.where(np.isfinite(gt), gt, 0)
    assert_summary(summary, [metrics.standard_tally(pred, gt, nocc).merge(metrics.middlebury_tally(pred, gt, nocc))],
                    ("bad2",))
    assert summary["resolution"] == "Q"


def test_bundled_weights_by_default_and_a_clear_error_without_them(tmp_path, capsys):
    from acvstereo.checkpoint import bundled_checkpoint

    root = tmp_path / "synth"
    assert main(["synth", "--out", str(root), "--n", "1", "--size", "32x64", "--max-disp", "24"]) == 0
    out = tmp_path / "bundled.json"
    assert main(["evaluate", "--dataset", "folder", "--root", str(root), "--json", str(out), "--threads", "1"]) == 0
    summary = json.loads(out.read_text())
    assert summary["model"] == "fast_acvnet" and summary["checkpoint"] == str(bundled_checkpoint("fast_acvnet"))
    capsys.readouterr()
    assert main(["evaluate", "--dataset", "folder", "--root", str(root), "--model", "acvnet"]) == 2
    assert "no weights are bundled for 'acvnet' (bundled: fast_acvnet); pass --checkpoint" in capsys.readouterr().err


def test_eth3d_layout(tmp_path, model_and_checkpoint):
    model, checkpoint = model_and_checkpoint
    root = tmp_path / "eth3d"
    pair = synthetic_pair(4, (40, 70))
    scene = root / "two_view_training" / "delivery_area_1l"
    middlebury_style_scene(scene, root / "two_view_training_gt" / "delivery_area_1l", pair)
    summary = evaluate_cli(tmp_path, checkpoint, "eth3d", root)
    pred = _pad_top_left_prediction(model, scene, (64, 96))
    gt = read_pfm(root / "two_view_training_gt" / "delivery_area_1l" / "disp0GT.pfm")
    gt = np.where(np.isfinite(gt), gt, 0)
    tally = metrics.standard_tally(pred, gt).merge(metrics.eth3d_tally(pred, gt))
    assert_summary(summary, [tally], ("bad1", "bad2"))


def test_folder_from_synth_with_limit_and_list_file(tmp_path, model_and_checkpoint):
    model, checkpoint = model_and_checkpoint
    root = tmp_path / "synth"
    assert main(["synth", "--out", str(root), "--n", "3", "--size", "32x64", "--max-disp", "24"]) == 0
    summary = evaluate_cli(tmp_path, checkpoint, "folder", root, "--limit", "2", "--save-dir", str(tmp_path / "p"))
    tallies = []
    for name in ("000000", "000001"):
        pred = _folder_prediction(model, root, name)
        tallies.append(metrics.standard_tally(pred, read_pfm(root / "disp" / f"{name}.pfm")))
        np.testing.assert_allclose(read_pfm(tmp_path / "p" / f"{name}.pfm"), pred, atol=1e-5)
    assert_summary(summary, tallies, ())
    assert summary["benchmark"] == "folder" and summary["model"] == "fast_acvnet"
    from_list = evaluate(model, "folder", root / "list.txt", limit=2, progress=False).summary()
    assert from_list["epe"] == pytest.approx(summary["epe"], abs=1e-6)


def _folder_prediction(model, root: Path, name: str) -> np.ndarray:
    """32x64 is a multiple of 32 already: no padding."""
    left, right = read_views(root / "left" / f"{name}.png", root / "right" / f"{name}.png")
    return run_model(model, normalised(left), normalised(right))


def test_prepare_inputs_conventions():
    left = torch.rand(3, 40, 70)
    right, disparity, valid = torch.rand(3, 40, 70), torch.rand(40, 70), torch.ones(40, 70, dtype=torch.bool)
    l, r, gt, v, restore = prepare_inputs(left, right, disparity, valid, PROTOCOLS["kitti2015"], 32)
    assert l.shape == (3, 384, 1248) and torch.equal(gt, disparity)
    assert (l[:, :344] == 0).all() and (l[:, :, 70:] == 0).all()
    torch.testing.assert_close(l[:, 344:, :70], normalised(left))
    assert restore(torch.arange(384 * 1248.0).view(384, 1248)).shape == (40, 70)
    l, _, _, _, restore = prepare_inputs(left, right, disparity, valid, PROTOCOLS["middlebury"], 32)
    assert l.shape == (3, 64, 96)
    torch.testing.assert_close(l[:, :24, :26], normalised(torch.zeros(3, 24, 26)))
    padded = torch.zeros(64, 96)
    padded[24:, 26:] = 7
    assert (restore(padded) == 7).all()
    l, _, gt, v, restore = prepare_inputs(left, right, disparity, valid, PROTOCOLS["sceneflow"], 16)
    assert l.shape == (3, 32, 64) and torch.equal(gt, disparity[8:, 6:]) and v.shape == (32, 64)
    with pytest.raises(InputError, match="multiple"):
        prepare_inputs(left[:, :8], right[:, :8], disparity[:8], valid[:8], PROTOCOLS["sceneflow"], 16)


def test_predict_disparity_image_tally_and_prediction_path(model_and_checkpoint, tmp_path):
    model, _ = model_and_checkpoint
    left = normalised(torch.rand(3, 32, 64))
    pred = predict_disparity(model, left, left)
    assert pred.shape == (32, 64) and pred.dtype == torch.float32
    gt = np.full((32, 64), 5.0)
    info = {"name": "x", "nonoccluded": np.ones((32, 64), bool)}
    values = image_tally(pred.numpy(), gt, info, PROTOCOLS["middlebury"], 192).values()
    assert values["bad2"] == pytest.approx(metrics.bad_x(pred, gt, 2))
    with pytest.raises(InputError, match="mask0nocc"):
        image_tally(pred.numpy(), gt, {"name": "x"}, PROTOCOLS["middlebury"], 192)
    assert prediction_path(tmp_path, PROTOCOLS["kitti2015"], "000001_10") == tmp_path / "disp_0" / "000001_10.png"
    assert prediction_path(tmp_path, PROTOCOLS["sceneflow"], "a/b") == tmp_path / "a" / "b.pfm"


def test_cli_errors_are_one_line(tmp_path, model_and_checkpoint, capsys):
    _, checkpoint = model_and_checkpoint
    existing = tmp_path / "out.json"
    existing.write_text("{}")
    base = ["evaluate", "--dataset", "folder", "--root", str(tmp_path), "--model", "fast_acvnet",
            "--checkpoint", str(checkpoint)]
    for extra, message in ((["--json", str(existing)], "already exists"), ([], "found no pairs"),
                           (["--limit", "0"], "--limit"),
                           (["--resolution", "Q"], "--resolution is for --dataset middlebury only")):
        assert main(base + extra) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1
    assert existing.read_text() == "{}"
    with pytest.raises(InputError, match="unknown benchmark"):
        evaluate(None, "kitti", tmp_path)
