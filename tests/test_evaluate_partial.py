"""``acvstereo evaluate`` on incomplete benchmark trees: a KITTI tree scores the columns its files
allow and says once which are not available; files a protocol requires are checked before any inference."""
from __future__ import annotations

import pytest

from acvstereo import metrics
from acvstereo.cli import main
from acvstereo.errors import InputError
from acvstereo.evaluation import PROTOCOLS, evaluate
from acvstereo.io import read_kitti_disparity
from evaluate_fixtures import (  # noqa: F401  (model_and_checkpoint: a module fixture)
    NoInference, assert_summary, evaluate_cli, kitti2012_tree, kitti2015_tree, kitti_pad_inputs,
    middlebury_style_scene, model_and_checkpoint, normalised, read_views, run_model, synthetic_pair)
from predict_fixtures import one_thread  # noqa: F401  (autouse fixture: one torch thread)


@pytest.mark.parametrize("optional,unavailable,because", [
    # One frame with obj_map, one without: no frame's foreground counts.
    (("disp_noc_0", "obj_map"), ("d1_bg", "d1_fg", "d1_bg_noc", "d1_fg_noc"), ("obj_map is missing for 1 of 2",)),
    ((), ("d1_bg", "d1_fg", "d1_bg_noc", "d1_fg_noc", "d1_all_noc"),
     ("obj_map is missing for 2 of 2", "disp_noc ground truth is missing for 2 of 2")),
], ids=["without-obj-map", "images-and-disp-occ-only"])
def test_kitti2015_partial_tree_scores_what_its_files_allow(tmp_path, model_and_checkpoint, optional, unavailable,
                                                             because):
    model, _ = model_and_checkpoint
    frames = {"000001_10.png": optional, "000006_10.png": ("disp_noc_0",) if optional else ()}
    root = kitti2015_tree(tmp_path / "kitti15", frames)
    result = evaluate(model, "kitti2015", root, min_size=(0, 0), progress=False)
    tallies = []
    for frame in frames:
        training = root / "training"
        left, right = read_views(training / "image_2" / frame, training / "image_3" / frame)
        pred = run_model(model, *kitti_pad_inputs(left, right, (64, 96)))[64 - 48:, :96]
        gt, _ = read_kitti_disparity(training / "disp_occ_0" / frame)
        gt_noc = read_kitti_disparity(training / "disp_noc_0" / frame)[0] if "disp_noc_0" in optional else None
        tallies.append(metrics.standard_tally(pred, gt).merge(metrics.kitti2015_tally(pred, gt, gt_noc=gt_noc)))
    summary = result.summary()
    assert_summary(summary, tallies, ("d1_all",))
    assert summary["d1_all"] == pytest.approx(summary["d1"])
    assert all(summary[c] is None for c in unavailable) and result.not_available == list(unavailable)
    available = [c for c in PROTOCOLS["kitti2015"].columns if c not in unavailable]
    assert all(summary[c] is not None for c in available)
    notes = [line for line in result.table().splitlines() if line.startswith("n/a:")]
    assert len(notes) == 1 and all(text in notes[0] for text in because)
    assert result.table().count("n/a") == 1 + 2 * len(unavailable)


def test_kitti2012_without_disp_noc_scores_the_all_pixel_columns(tmp_path, model_and_checkpoint):
    model, _ = model_and_checkpoint
    root, training, frame, pair = kitti2012_tree(tmp_path)
    (training / "disp_noc" / frame).unlink()
    result = evaluate(model, "kitti2012", root, min_size=(0, 0), progress=False)
    left, right = read_views(training / "colored_0" / frame, training / "colored_1" / frame)
    pred = run_model(model, normalised(left), normalised(right))
    gt_all, _ = read_kitti_disparity(training / "disp_occ" / frame)
    tally = metrics.standard_tally(pred, gt_all).merge(metrics.kitti2012_tally(pred, None, gt_all))
    assert_summary(result.summary(), [tally], ("bad2_all", "bad3_all", "epe_all"))
    assert result.not_available == ["bad2_noc", "bad3_noc", "bad4_noc", "bad5_noc", "epe_noc"]


def test_kitti2015_cli_says_once_which_columns_are_not_available(tmp_path, model_and_checkpoint, capsys):
    _, checkpoint = model_and_checkpoint
    root = kitti2015_tree(tmp_path / "kitti15", {"000001_10.png": ("disp_noc_0",)})
    summary = evaluate_cli(tmp_path, checkpoint, "kitti2015", root)
    printed = capsys.readouterr()
    assert printed.out.count("obj_map is missing") == 1 and "obj_map" not in printed.err
    assert summary["d1_fg"] is None and summary["d1_all"] is not None
    assert summary["not_available"]["columns"] == ["d1_bg", "d1_fg", "d1_bg_noc", "d1_fg_noc"]


def test_required_files_are_checked_before_any_inference(tmp_path, capsys, model_and_checkpoint):
    root = tmp_path / "mb"
    scene = root / "MiddEval3" / "trainingH" / "Piano"
    middlebury_style_scene(scene, scene, synthetic_pair(3, (50, 100)))
    (scene / "mask0nocc.png").unlink()
    with pytest.raises(InputError, match=r"mask0nocc.png is missing for 1 of 1 frames \(e.g. Piano\); the middlebury"):
        evaluate(NoInference(), "middlebury", root, progress=False)
    assert main(["evaluate", "--dataset", "middlebury", "--root", str(root), "--checkpoint",
                 str(model_and_checkpoint[1])]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    # A partial KITTI tree is scanned, not refused: the model is reached.
    kitti = kitti2015_tree(tmp_path / "kitti15", {"000001_10.png": ()})
    with pytest.raises(AssertionError, match="the model ran"):
        evaluate(NoInference(), "kitti2015", kitti, progress=False)
