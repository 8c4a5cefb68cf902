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
from PIL import Image

from acvstereo import create_model, metrics, save_checkpoint
from acvstereo.cli import main
from acvstereo.data.synthetic import generate_pair
from acvstereo.evaluation import PROTOCOLS, evaluate, image_tally, predict_disparity, prediction_path, prepare_inputs
from acvstereo.errors import InputError
from acvstereo.io import read_kitti_disparity, read_pfm, write_kitti_disparity, write_pfm, write_png_rgb
from predict_fixtures import one_thread  # noqa: F401  (autouse fixture: one torch thread)

MEAN = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)


@pytest.fixture(scope="module")
def model_and_checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    model = create_model("fast_acvnet").eval()
    path = tmp_path_factory.mktemp("ckpt") / "random.ckpt"
    save_checkpoint(path, model)
    return model, path


def _pair(seed: int, size: tuple[int, int]) -> dict:
    return generate_pair(np.random.default_rng(seed), size, max_disp=48)


def _write_views(left_path: Path, right_path: Path, pair: dict) -> None:
    for path, key in ((left_path, "left"), (right_path, "right")):
        path.parent.mkdir(parents=True, exist_ok=True)
        write_png_rgb(path, pair[key])


def _write_pfm(path: Path, disparity: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_pfm(path, disparity)


def _write_kitti_frame(folder: Path, names: tuple[str, str, str, str], frame: str, pair: dict,
                       disparity: np.ndarray) -> None:
    """Views and ``occ``/``noc`` ground truth (``noc``: occluded pixels dropped) of one KITTI frame."""
    left, right, occ, noc = (folder / name / frame for name in names)
    _write_views(left, right, pair)
    for path, values in ((occ, disparity), (noc, np.where(pair["occlusion"], 0.0, disparity))):
        path.parent.mkdir(parents=True, exist_ok=True)
        write_kitti_disparity(path, values)


def _read_views(left_path: Path, right_path: Path) -> tuple[torch.Tensor, torch.Tensor]:
    from acvstereo.io import to_float_rgb

    return tuple(torch.from_numpy(to_float_rgb(p)).permute(2, 0, 1) for p in (left_path, right_path))


def _normalised(image: torch.Tensor) -> torch.Tensor:
    return (image - MEAN) / STD


def _run(model, left: torch.Tensor, right: torch.Tensor) -> np.ndarray:
    with torch.no_grad():
        return model(left[None], right[None])[-1][0].numpy()


def _evaluate_cli(tmp_path: Path, checkpoint: Path, dataset: str, root: Path, *extra: str) -> dict:
    out = tmp_path / f"{dataset}.json"
    args = ["evaluate", "--dataset", dataset, "--root", str(root), "--model", "fast_acvnet",
            "--checkpoint", str(checkpoint), "--json", str(out), "--csv", str(tmp_path / f"{dataset}.csv"),
            "--threads", "1", *extra]
    assert main(args) == 0
    return json.loads(out.read_text())


def _assert_summary(summary: dict, tallies: list[metrics.ErrorTally], keys: tuple[str, ...]) -> None:
    acc = metrics.MetricAccumulator()
    for tally in tallies:
        acc.add(tally)
    expected = acc.per_image_mean()
    assert summary["n_images"] == len(tallies)
    for key in ("epe", "d1", "thres1", "thres2", "thres3", *keys):
        assert summary[key] == pytest.approx(expected[key], abs=1e-6), key
    assert summary["pixel_weighted"]["epe"] == pytest.approx(acc.pixel_weighted()["epe"], abs=1e-6)


def test_sceneflow_bottom_right_crop(tmp_path, model_and_checkpoint, capsys):
    model, checkpoint = model_and_checkpoint
    root = tmp_path / "sf"
    pair = _pair(0, (72, 136))
    frame = root / "FlyingThings3D" / "frames_finalpass" / "TEST" / "A" / "0000"
    _write_views(frame / "left" / "0006.png", frame / "right" / "0006.png", pair)
    _write_pfm(root / "FlyingThings3D" / "disparity" / "TEST" / "A" / "0000" / "left" / "0006.pfm", pair["disparity"])
    summary = _evaluate_cli(tmp_path, checkpoint, "sceneflow", root)
    left, right = _read_views(frame / "left" / "0006.png", frame / "right" / "0006.png")
    # 72x136 -> the largest multiple of 32 below, taken at the bottom right: 64x128.
    pred = _run(model, _normalised(left[:, 8:, 8:]), _normalised(right[:, 8:, 8:]))
    _assert_summary(summary, [metrics.standard_tally(pred, pair["disparity"][8:, 8:])], ())
    printed = capsys.readouterr().out
    assert "per-image mean" in printed and "thres3" in printed
    rows = list(csv.DictReader(open(tmp_path / "sceneflow.csv")))
    assert rows[0]["name"] == "flyingthings3d/TEST/A/0000/left/0006"
    assert float(rows[0]["epe"]) == pytest.approx(summary["epe"], rel=1e-6)


def _kitti_pad_inputs(left: torch.Tensor, right: torch.Tensor, size: tuple[int, int]) -> tuple[torch.Tensor, ...]:
    height, width = left.shape[-2:]
    pad = (0, size[1] - width, size[0] - height, 0)  # right, then top; zeros after normalising
    return F.pad(_normalised(left), pad), F.pad(_normalised(right), pad)


def test_kitti2015_pads_top_right_to_384x1248_and_scores_foreground(tmp_path, model_and_checkpoint):
    model, checkpoint = model_and_checkpoint
    root, frame = tmp_path / "kitti15", "000001_10.png"
    pair = _pair(1, (48, 96))
    training = root / "training"
    sparse = np.where(np.arange(96)[None, :] % 3 == 0, 0.0, pair["disparity"]).astype(np.float32)
    _write_kitti_frame(training, ("image_2", "image_3", "disp_occ_0", "disp_noc_0"), frame, pair, sparse)
    obj = np.zeros((48, 96), np.uint8)
    obj[:, 40:] = 3
    (training / "obj_map").mkdir()
    from PIL import Image

    Image.fromarray(obj).save(training / "obj_map" / frame)
    summary = _evaluate_cli(tmp_path, checkpoint, "kitti2015", root, "--save-dir", str(tmp_path / "pred"))
    left, right = _read_views(training / "image_2" / frame, training / "image_3" / frame)
    pred = _run(model, *_kitti_pad_inputs(left, right, (384, 1248)))[384 - 48:, :96]
    gt, _ = read_kitti_disparity(training / "disp_occ_0" / frame)
    gt_noc, _ = read_kitti_disparity(training / "disp_noc_0" / frame)
    tally = metrics.standard_tally(pred, gt).merge(metrics.kitti2015_tally(pred, gt, obj, gt_noc=gt_noc))
    _assert_summary(summary, [tally], ("d1_bg", "d1_fg", "d1_all", "d1_bg_noc", "d1_fg_noc", "d1_all_noc"))
    saved, _ = read_kitti_disparity(tmp_path / "pred" / "disp_0" / frame)
    assert np.abs(saved - np.clip(pred, 0, None)).max() <= 1 / 512 + 1e-6


def _kitti2012_tree(tmp_path):
    """A one-frame KITTI 2012 training tree (colour views, disp_occ, disp_noc): root, training, frame, pair."""
    root, frame = tmp_path / "kitti12", "000180_10.png"
    pair = _pair(2, (64, 128))
    training = root / "training"
    _write_kitti_frame(training, ("colored_0", "colored_1", "disp_occ", "disp_noc"), frame, pair, pair["disparity"])
    return root, training, frame, pair


def test_kitti2012_noc_and_all_and_test_split_submission(tmp_path, model_and_checkpoint):
    model, _ = model_and_checkpoint
    root, training, frame, pair = _kitti2012_tree(tmp_path)
    # min_size (0, 0): pad to the next multiple only (64x128 already is one) to keep the test fast.
    result = evaluate(model, "kitti2012", root, min_size=(0, 0), progress=False)
    left, right = _read_views(training / "colored_0" / frame, training / "colored_1" / frame)
    pred = _run(model, _normalised(left), _normalised(right))
    gt_all, _ = read_kitti_disparity(training / "disp_occ" / frame)
    gt_noc, _ = read_kitti_disparity(training / "disp_noc" / frame)
    tally = metrics.standard_tally(pred, gt_all).merge(metrics.kitti2012_tally(pred, gt_noc, gt_all))
    _assert_summary(result.summary(), [tally], ("bad2_noc", "bad3_all", "epe_noc", "epe_all"))
    assert result.summary()["bad3_noc"] <= 100 and "bad5_all" in result.table()

    testing = root / "testing"
    _write_views(testing / "colored_0" / "000000_10.png", testing / "colored_1" / "000000_10.png", pair)
    submission = evaluate(model, "kitti2012", root, "test", min_size=(0, 0), save_dir=tmp_path / "sub", progress=False)
    saved, _ = read_kitti_disparity(tmp_path / "sub" / "disp_0" / "000000_10.png")
    assert saved.shape == (64, 128) and submission.summary()["n_images"] == 0
    assert submission.rows == [{"name": "000000_10", "counted": False, "valid_fraction": 0.0}]
    with pytest.raises(InputError, match="already exist"):
        evaluate(model, "kitti2012", root, "test", min_size=(0, 0), save_dir=tmp_path / "sub", progress=False)


def _middlebury_style_scene(scene: Path, gt_dir: Path, pair: dict) -> np.ndarray:
    _write_views(scene / "im0.png", scene / "im1.png", pair)
    gt = pair["disparity"].copy()
    gt[:5, :5] = np.inf  # missing ground truth
    _write_pfm(gt_dir / "disp0GT.pfm", gt)
    nocc = np.where(pair["occlusion"], 128, 255).astype(np.uint8)
    write_png_rgb(gt_dir / "mask0nocc.png", nocc)
    return nocc == 255


def _pad_top_left_prediction(model, scene: Path, size: tuple[int, int]) -> np.ndarray:
    left, right = _read_views(scene / "im0.png", scene / "im1.png")
    height, width = left.shape[-2:]
    top, start = size[0] - height, size[1] - width
    pad = (start, 0, top, 0)  # black pixels, before normalising
    pred = _run(model, _normalised(F.pad(left, pad)), _normalised(F.pad(right, pad)))
    return pred[top:, start:]


def test_middlebury_pads_top_left_and_scores_nonoccluded(tmp_path, model_and_checkpoint):
    model, checkpoint = model_and_checkpoint
    root = tmp_path / "mb"
    scene = root / "MiddEval3" / "trainingH" / "Piano"
    pair = _pair(3, (50, 100))
    nocc = _middlebury_style_scene(scene, scene, pair)
    summary = _evaluate_cli(tmp_path, checkpoint, "middlebury", root)
    pred = _pad_top_left_prediction(model, scene, (64, 128))
    gt = np.where(np.isfinite(read_pfm(scene / "disp0GT.pfm")), read_pfm(scene / "disp0GT.pfm"), 0)
    tally = metrics.standard_tally(pred, gt, nocc).merge(metrics.middlebury_tally(pred, gt, nocc))
    _assert_summary(summary, [tally], ("bad2",))
    assert summary["bad2"] == pytest.approx(summary["thres2"])


def test_middlebury_quarter_resolution(tmp_path, model_and_checkpoint, capsys):
    model, checkpoint = model_and_checkpoint
    root = tmp_path / "mb"
    scene = root / "MiddEval3" / "trainingQ" / "Motorcycle"
    nocc = _middlebury_style_scene(scene, scene, _pair(5, (40, 60)))
    base = ["evaluate", "--dataset", "middlebury", "--root", str(root), "--checkpoint", str(checkpoint)]
    assert main(base) == 2
    assert "found trainingQ/ — pass --resolution Q" in capsys.readouterr().err
    summary = _evaluate_cli(tmp_path, checkpoint, "middlebury", root, "--resolution", "Q")
    pred = _pad_top_left_prediction(model, scene, (64, 64))
    gt = read_pfm(scene / "disp0GT.pfm")
    gt = np.where(np.isfinite(gt), gt, 0)
    _assert_summary(summary, [metrics.standard_tally(pred, gt, nocc).merge(metrics.middlebury_tally(pred, gt, nocc))],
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
    pair = _pair(4, (40, 70))
    scene = root / "two_view_training" / "delivery_area_1l"
    _middlebury_style_scene(scene, root / "two_view_training_gt" / "delivery_area_1l", pair)
    summary = _evaluate_cli(tmp_path, checkpoint, "eth3d", root)
    pred = _pad_top_left_prediction(model, scene, (64, 96))
    gt = read_pfm(root / "two_view_training_gt" / "delivery_area_1l" / "disp0GT.pfm")
    gt = np.where(np.isfinite(gt), gt, 0)
    tally = metrics.standard_tally(pred, gt).merge(metrics.eth3d_tally(pred, gt))
    _assert_summary(summary, [tally], ("bad1", "bad2"))


def test_folder_from_synth_with_limit_and_list_file(tmp_path, model_and_checkpoint):
    model, checkpoint = model_and_checkpoint
    root = tmp_path / "synth"
    assert main(["synth", "--out", str(root), "--n", "3", "--size", "32x64", "--max-disp", "24"]) == 0
    summary = _evaluate_cli(tmp_path, checkpoint, "folder", root, "--limit", "2", "--save-dir", str(tmp_path / "p"))
    tallies = []
    for name in ("000000", "000001"):
        pred = _folder_prediction(model, root, name)
        tallies.append(metrics.standard_tally(pred, read_pfm(root / "disp" / f"{name}.pfm")))
        np.testing.assert_allclose(read_pfm(tmp_path / "p" / f"{name}.pfm"), pred, atol=1e-5)
    _assert_summary(summary, tallies, ())
    assert summary["benchmark"] == "folder" and summary["model"] == "fast_acvnet"
    from_list = evaluate(model, "folder", root / "list.txt", limit=2, progress=False).summary()
    assert from_list["epe"] == pytest.approx(summary["epe"], abs=1e-6)


def _folder_prediction(model, root: Path, name: str) -> np.ndarray:
    """32x64 is a multiple of 32 already: no padding."""
    left, right = _read_views(root / "left" / f"{name}.png", root / "right" / f"{name}.png")
    return _run(model, _normalised(left), _normalised(right))


def test_prepare_inputs_conventions():
    left = torch.rand(3, 40, 70)
    right, disparity, valid = torch.rand(3, 40, 70), torch.rand(40, 70), torch.ones(40, 70, dtype=torch.bool)
    l, r, gt, v, restore = prepare_inputs(left, right, disparity, valid, PROTOCOLS["kitti2015"], 32)
    assert l.shape == (3, 384, 1248) and torch.equal(gt, disparity)
    assert (l[:, :344] == 0).all() and (l[:, :, 70:] == 0).all()
    torch.testing.assert_close(l[:, 344:, :70], _normalised(left))
    assert restore(torch.arange(384 * 1248.0).view(384, 1248)).shape == (40, 70)
    l, _, _, _, restore = prepare_inputs(left, right, disparity, valid, PROTOCOLS["middlebury"], 32)
    assert l.shape == (3, 64, 96)
    torch.testing.assert_close(l[:, :24, :26], _normalised(torch.zeros(3, 24, 26)))
    padded = torch.zeros(64, 96)
    padded[24:, 26:] = 7
    assert (restore(padded) == 7).all()
    l, _, gt, v, restore = prepare_inputs(left, right, disparity, valid, PROTOCOLS["sceneflow"], 16)
    assert l.shape == (3, 32, 64) and torch.equal(gt, disparity[8:, 6:]) and v.shape == (32, 64)
    with pytest.raises(InputError, match="multiple"):
        prepare_inputs(left[:, :8], right[:, :8], disparity[:8], valid[:8], PROTOCOLS["sceneflow"], 16)


def test_predict_disparity_image_tally_and_prediction_path(model_and_checkpoint, tmp_path):
    model, _ = model_and_checkpoint
    left = _normalised(torch.rand(3, 32, 64))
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


class _NoInference(torch.nn.Module):
    """A model that must not run: the files are checked before any inference."""

    input_multiple = 32

    def __init__(self) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1))

    def forward(self, left, right):
        raise AssertionError("the model ran before the dataset's files were checked")


def _kitti2015_tree(root: Path, frames: dict[str, tuple[str, ...]]) -> Path:
    """KITTI 2015 training frames (name -> the optional folders it has: disp_noc_0, obj_map)."""
    training = root / "training"
    for seed, (frame, optional) in enumerate(frames.items()):
        pair = _pair(10 + seed, (48, 96))
        _write_kitti_frame(training, ("image_2", "image_3", "disp_occ_0", "disp_noc_0"), frame, pair, pair["disparity"])
        if "disp_noc_0" not in optional:
            (training / "disp_noc_0" / frame).unlink()
        if "obj_map" in optional:
            (training / "obj_map").mkdir(exist_ok=True)
            obj = np.zeros((48, 96), np.uint8)
            obj[:, 40:] = 1
            Image.fromarray(obj).save(training / "obj_map" / frame)
    return root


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
    root = _kitti2015_tree(tmp_path / "kitti15", frames)
    result = evaluate(model, "kitti2015", root, min_size=(0, 0), progress=False)
    tallies = []
    for frame in frames:
        training = root / "training"
        left, right = _read_views(training / "image_2" / frame, training / "image_3" / frame)
        pred = _run(model, *_kitti_pad_inputs(left, right, (64, 96)))[64 - 48:, :96]
        gt, _ = read_kitti_disparity(training / "disp_occ_0" / frame)
        gt_noc = read_kitti_disparity(training / "disp_noc_0" / frame)[0] if "disp_noc_0" in optional else None
        tallies.append(metrics.standard_tally(pred, gt).merge(metrics.kitti2015_tally(pred, gt, gt_noc=gt_noc)))
    summary = result.summary()
    _assert_summary(summary, tallies, ("d1_all",))
    assert summary["d1_all"] == pytest.approx(summary["d1"])
    assert all(summary[c] is None for c in unavailable) and result.not_available == list(unavailable)
    available = [c for c in PROTOCOLS["kitti2015"].columns if c not in unavailable]
    assert all(summary[c] is not None for c in available)
    notes = [line for line in result.table().splitlines() if line.startswith("n/a:")]
    assert len(notes) == 1 and all(text in notes[0] for text in because)
    assert result.table().count("n/a") == 1 + 2 * len(unavailable)


def test_kitti2012_without_disp_noc_scores_the_all_pixel_columns(tmp_path, model_and_checkpoint):
    model, _ = model_and_checkpoint
    root, training, frame, pair = _kitti2012_tree(tmp_path)
    (training / "disp_noc" / frame).unlink()
    result = evaluate(model, "kitti2012", root, min_size=(0, 0), progress=False)
    left, right = _read_views(training / "colored_0" / frame, training / "colored_1" / frame)
    pred = _run(model, _normalised(left), _normalised(right))
    gt_all, _ = read_kitti_disparity(training / "disp_occ" / frame)
    tally = metrics.standard_tally(pred, gt_all).merge(metrics.kitti2012_tally(pred, None, gt_all))
    _assert_summary(result.summary(), [tally], ("bad2_all", "bad3_all", "epe_all"))
    assert result.not_available == ["bad2_noc", "bad3_noc", "bad4_noc", "bad5_noc", "epe_noc"]


def test_kitti2015_cli_says_once_which_columns_are_not_available(tmp_path, model_and_checkpoint, capsys):
    _, checkpoint = model_and_checkpoint
    root = _kitti2015_tree(tmp_path / "kitti15", {"000001_10.png": ("disp_noc_0",)})
    summary = _evaluate_cli(tmp_path, checkpoint, "kitti2015", root)
    printed = capsys.readouterr()
    assert printed.out.count("obj_map is missing") == 1 and "obj_map" not in printed.err
    assert summary["d1_fg"] is None and summary["d1_all"] is not None
    assert summary["not_available"]["columns"] == ["d1_bg", "d1_fg", "d1_bg_noc", "d1_fg_noc"]


def test_required_files_are_checked_before_any_inference(tmp_path, capsys, model_and_checkpoint):
    root = tmp_path / "mb"
    scene = root / "MiddEval3" / "trainingH" / "Piano"
    _middlebury_style_scene(scene, scene, _pair(3, (50, 100)))
    (scene / "mask0nocc.png").unlink()
    with pytest.raises(InputError, match=r"mask0nocc.png is missing for 1 of 1 frames \(e.g. Piano\); the middlebury"):
        evaluate(_NoInference(), "middlebury", root, progress=False)
    assert main(["evaluate", "--dataset", "middlebury", "--root", str(root), "--checkpoint",
                 str(model_and_checkpoint[1])]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    # A partial KITTI tree is scanned, not refused: the model is reached.
    kitti = _kitti2015_tree(tmp_path / "kitti15", {"000001_10.png": ()})
    with pytest.raises(AssertionError, match="the model ran"):
        evaluate(_NoInference(), "kitti2015", kitti, progress=False)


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
    torch.testing.assert_close(l[:, 12:, 29:], _normalised(F.interpolate(left[None], size=(20, 35), mode="bilinear",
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
        evaluate(_NoInference(), "sceneflow", root, scale=2.0)
    for bad in (0, -1.0, float("nan"), "2"):
        with pytest.raises(InputError, match="positive number"):
            evaluate(_NoInference(), "folder", root, scale=bad)
    assert main(["evaluate", "--dataset", "folder", "--root", str(root), "--scale", "zero"]) == 2
    assert "--scale must be a number" in capsys.readouterr().err
