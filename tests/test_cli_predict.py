"""``acvstereo predict`` / ``list-models`` / ``info`` end to end on tiny generated files."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

import acvstereo
from acvstereo import cli
from acvstereo.checkpoint import save_checkpoint
from acvstereo.geometry import read_ply
from acvstereo.io import read_image, read_kitti_disparity, read_pfm
from acvstereo.pairs import VideoPairs, pairs_from_folders, pairs_from_globs, pairs_from_list, split_side_by_side
from acvstereo.predict import StereoMatcher

from predict_fixtures import EPOCH, MODEL, checkpoint, one_thread  # noqa: F401  (fixtures)

HEIGHT, WIDTH = 32, 48


def stereo_images(seed: int = 0, height: int = HEIGHT, width: int = WIDTH) -> tuple[np.ndarray, np.ndarray]:
    left = np.random.default_rng(seed).integers(0, 256, (height, width + 4, 3), dtype=np.uint8)
    return left[:, 4:].copy(), left[:, :-4].copy()  # the right view is the left shifted by 4 px


def write_pair(folder, name: str = "scene", seed: int = 0, suffix: str = ".png"):
    folder.mkdir(parents=True, exist_ok=True)
    left, right = stereo_images(seed)
    paths = folder / f"{name}_left{suffix}", folder / f"{name}_right{suffix}"
    Image.fromarray(left).save(paths[0])
    Image.fromarray(right).save(paths[1])
    return paths


def write_folders(root, names=("a", "b")):
    for side in ("left", "right"):
        (root / side).mkdir(parents=True, exist_ok=True)
    for seed, name in enumerate(names):
        left, right = stereo_images(seed)
        Image.fromarray(left).save(root / "left" / f"{name}.png")
        Image.fromarray(right).save(root / "right" / f"{name}.png")
    return root / "left", root / "right"


def write_video(path, frames):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 5, frames[0].shape[1::-1])
    assert writer.isOpened()
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def run_cli(capsys, *args) -> tuple[int, str, str]:
    code = cli.main([str(arg) for arg in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def predict(capsys, checkpoint, *args):
    return run_cli(capsys, "predict", "--model", MODEL, "--checkpoint", checkpoint, *args)


# ----------------------------------------------------------------------------- one pair, every output

def test_single_pair_default_outputs_match_the_api(capsys, tmp_path, checkpoint):
    left, right = write_pair(tmp_path / "in")
    code, out, _ = predict(capsys, checkpoint, left, right, "-o", tmp_path / "out")
    assert code == 0 and "wrote 1 pair" in out
    written = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert written == ["scene_left.pfm", "scene_left_color.png"]
    expected = StereoMatcher(MODEL, checkpoint=checkpoint).predict(left, right).disparity
    np.testing.assert_allclose(read_pfm(tmp_path / "out" / "scene_left.pfm"), expected, atol=1e-4)
    colour = read_image(tmp_path / "out" / "scene_left_color.png")
    assert colour.shape == (HEIGHT, WIDTH, 3) and colour.dtype == np.uint8


def test_every_output_format_reads_back(capsys, tmp_path, checkpoint):
    left, right = write_pair(tmp_path / "in")
    out = tmp_path / "out"
    code, _, _ = predict(capsys, checkpoint, left, right, "-o", out, "--pfm", "--png16", "--npy", "--color",
                         "--confidence", "--depth", "--ply", "--focal", 50, "--baseline", 0.1)
    assert code == 0
    disparity = read_pfm(out / "scene_left.pfm")
    assert disparity.shape == (HEIGHT, WIDTH)
    np.testing.assert_array_equal(np.load(out / "scene_left.npy"), disparity)
    kitti, valid = read_kitti_disparity(out / "scene_left.png")
    np.testing.assert_allclose(kitti[valid], disparity[valid], atol=0.5 / 256 + 1e-6)
    confidence = read_image(out / "scene_left_confidence.png")
    assert confidence.shape == (HEIGHT, WIDTH, 3) and confidence.dtype == np.uint8
    assert read_image(out / "scene_left_color.png").shape == (HEIGHT, WIDTH, 3)
    positive = disparity > 0
    depth = read_pfm(out / "scene_left_depth.pfm")
    np.testing.assert_allclose(depth[positive], 50 * 0.1 / disparity[positive], rtol=1e-5)
    np.testing.assert_array_equal(np.load(out / "scene_left_depth.npy"), depth)
    points = read_ply(out / "scene_left.ply")
    assert points.shape == (positive.sum(), 6)
    rows, cols = np.nonzero(positive)
    np.testing.assert_allclose(points[:, 2], depth[rows, cols], rtol=1e-5)
    np.testing.assert_allclose(points[:, 0], (cols - (WIDTH - 1) / 2) * points[:, 2] / 50, rtol=1e-4, atol=1e-6)
    np.testing.assert_array_equal(points[:, 3:], read_image(left)[rows, cols])


def test_depth_from_a_middlebury_calib_file(capsys, tmp_path, checkpoint):
    left, right = write_pair(tmp_path / "in")
    calib = tmp_path / "calib.txt"
    calib.write_text("cam0=[100 0 20; 0 100 15; 0 0 1]\ncam1=[100 0 22; 0 100 15; 0 0 1]\n"
                     "doffs=2\nbaseline=150.5\nwidth=48\nheight=32\nndisp=64\n")
    code, _, _ = predict(capsys, checkpoint, left, right, "-o", tmp_path / "out", "--depth", "--ply",
                         "--calib", calib)
    assert code == 0
    disparity = StereoMatcher(MODEL, checkpoint=checkpoint).predict(left, right).disparity
    depth = read_pfm(tmp_path / "out" / "scene_left_depth.pfm")
    valid = disparity > 0
    np.testing.assert_allclose(depth[valid], 100 * 150.5 / (disparity[valid] + 2), rtol=1e-4)
    points = read_ply(tmp_path / "out" / "scene_left.ply")
    rows, cols = np.nonzero(valid)
    np.testing.assert_allclose(points[:, 1], (rows - 15) * points[:, 2] / 100, rtol=1e-4, atol=1e-4)


def test_depth_from_a_kitti_calib_file(capsys, tmp_path, checkpoint):
    left, right = write_pair(tmp_path / "in")
    calib = tmp_path / "000000.txt"
    calib.write_text("P0: 700 0 24 0 0 700 16 0 0 0 1 0\nP1: 700 0 24 -378 0 700 16 0 0 0 1 0\n"
                     "P2: 700 0 24 42 0 700 16 0.2 0 0 1 0.003\nP3: 700 0 24 -336 0 700 16 0 0 0 1 0\n")
    code, _, _ = predict(capsys, checkpoint, left, right, "-o", tmp_path / "out", "--depth", "--calib", calib)
    assert code == 0
    disparity = StereoMatcher(MODEL, checkpoint=checkpoint).predict(left, right).disparity
    depth = read_pfm(tmp_path / "out" / "scene_left_depth.pfm")
    valid = disparity > 0
    np.testing.assert_allclose(depth[valid], 700 * 0.54 / disparity[valid], rtol=1e-4)


def test_scale_keeps_the_input_size(capsys, tmp_path, checkpoint):
    left, right = write_pair(tmp_path / "in")
    code, _, _ = predict(capsys, checkpoint, left, right, "-o", tmp_path / "out", "--npy", "--scale", 0.75)
    assert code == 0 and np.load(tmp_path / "out" / "scene_left.npy").shape == (HEIGHT, WIDTH)


def test_existing_outputs_are_kept_without_overwrite(capsys, tmp_path, checkpoint, monkeypatch):
    left, right = write_pair(tmp_path / "in")
    out = tmp_path / "out"
    out.mkdir()
    (out / "scene_left.npy").write_bytes(b"user data")
    import acvstereo.predict

    def no_network(*args, **kwargs):
        raise AssertionError("the network must not run when outputs exist")

    with monkeypatch.context() as patch:
        patch.setattr(acvstereo.predict, "StereoMatcher", no_network)
        code, _, err = predict(capsys, checkpoint, left, right, "-o", out, "--npy")
    assert code == 2 and "already exist" in err and "--overwrite" in err
    assert (out / "scene_left.npy").read_bytes() == b"user data"
    code, _, _ = predict(capsys, checkpoint, left, right, "-o", out, "--npy", "--overwrite")
    assert code == 0 and np.load(out / "scene_left.npy").shape == (HEIGHT, WIDTH)


# ----------------------------------------------------------------------------- batch sources

def test_two_folders_to_kitti_pngs(capsys, tmp_path, checkpoint):
    left_dir, right_dir = write_folders(tmp_path / "in", ("000000_10", "000001_10"))
    code, out, _ = predict(capsys, checkpoint, left_dir, right_dir, "-o", tmp_path / "out", "--png16")
    assert code == 0 and "wrote 2 pair" in out
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["000000_10.png", "000001_10.png"]
    disparity, _ = read_kitti_disparity(tmp_path / "out" / "000001_10.png")
    assert disparity.shape == (HEIGHT, WIDTH)


def test_globs_and_list_file(capsys, tmp_path, checkpoint):
    left_dir, right_dir = write_folders(tmp_path / "in", ("x", "y"))
    code, _, _ = predict(capsys, checkpoint, "--left-glob", left_dir / "*.png", "--right-glob",
                         right_dir / "*.png", "-o", tmp_path / "globbed", "--npy")
    assert code == 0 and sorted(p.name for p in (tmp_path / "globbed").iterdir()) == ["x.npy", "y.npy"]
    listing = tmp_path / "in" / "pairs.txt"
    listing.write_text("# left right gt\nleft/x.png right/x.png ignored/gt.pfm\n\n'left/y.png' right/y.png\n")
    code, _, _ = predict(capsys, checkpoint, "--list", listing, "-o", tmp_path / "listed", "--npy")
    assert code == 0
    for name in ("x", "y"):
        np.testing.assert_array_equal(np.load(tmp_path / "listed" / f"{name}.npy"),
                                      np.load(tmp_path / "globbed" / f"{name}.npy"))


def test_side_by_side_image(capsys, tmp_path, checkpoint):
    left, right = stereo_images()
    Image.fromarray(np.concatenate([left, right], 1)).save(tmp_path / "sbs.png")
    code, _, _ = predict(capsys, checkpoint, "--sbs", tmp_path / "sbs.png", "-o", tmp_path / "out", "--npy")
    assert code == 0
    expected = StereoMatcher(MODEL, checkpoint=checkpoint).predict(left, right).disparity
    np.testing.assert_allclose(np.load(tmp_path / "out" / "sbs.npy"), expected, atol=1e-4)


def test_stereo_videos_two_files_and_side_by_side(capsys, tmp_path, checkpoint):
    pairs = [stereo_images(seed) for seed in range(2)]
    left_video = write_video(tmp_path / "left.avi", [l for l, _ in pairs])
    right_video = write_video(tmp_path / "right.avi", [r for _, r in pairs])
    sbs_video = write_video(tmp_path / "sbs.avi", [np.concatenate(pair, 1) for pair in pairs])
    code, out, _ = predict(capsys, checkpoint, "--video", left_video, right_video, "-o", tmp_path / "two", "--npy")
    assert code == 0 and "wrote 2 pair" in out
    assert sorted(p.name for p in (tmp_path / "two").iterdir()) == ["left_000000.npy", "left_000001.npy"]
    code, _, _ = predict(capsys, checkpoint, "--video-sbs", sbs_video, "-o", tmp_path / "sbs", "--npy")
    assert code == 0
    frames = sorted((tmp_path / "sbs").iterdir())
    assert [p.name for p in frames] == ["sbs_000000.npy", "sbs_000001.npy"]
    assert np.load(frames[1]).shape == (HEIGHT, WIDTH)


def test_pair_resolvers_directly(tmp_path):
    left_dir, right_dir = write_folders(tmp_path, ("b", "a"))
    assert [p.name for p in pairs_from_folders(left_dir, right_dir)] == ["a", "b"]
    globbed = pairs_from_globs(str(left_dir / "*.png"), str(right_dir / "*.png"))
    assert [(p.name, p.right.name) for p in globbed] == [("a", "a.png"), ("b", "b.png")]
    listing = tmp_path / "list.txt"
    listing.write_text("left/a.png right/a.png\n")
    (pair,) = pairs_from_list(listing)
    assert pair.left == tmp_path / "left" / "a.png" and pair.right == tmp_path / "right" / "a.png"
    halves = split_side_by_side(np.arange(8).reshape(2, 4))
    np.testing.assert_array_equal(halves[0], [[0, 1], [4, 5]])
    np.testing.assert_array_equal(halves[1], [[2, 3], [6, 7]])
    video = write_video(tmp_path / "v.avi", [np.zeros((16, 32, 3), np.uint8)] * 3)
    frames = VideoPairs([video])
    assert len(frames) == 3 and frames.names()[-1] == "v_000002"
    assert [pair.left.shape for pair in frames] == [(16, 16, 3)] * 3


# ----------------------------------------------------------------------------- list-models and info

def test_list_models(capsys):
    code, out, _ = run_cli(capsys, "list-models")
    assert code == 0
    for name in acvstereo.list_models():
        assert name in out
    code, out, _ = run_cli(capsys, "list-models", "fast*")
    assert "fast_acvnet_plus" in out and "acvnet_small" not in out


def test_info_detects_architecture_parameters_and_epoch(capsys, checkpoint):
    code, out, _ = run_cli(capsys, "info", checkpoint)
    assert code == 0
    parameters = sum(p.numel() for p in acvstereo.create_model(MODEL).parameters())
    assert parameters == 7_173_488
    assert "architecture:  acvnet\n" in out and f"parameters:    {parameters:,}" in out
    assert f"epoch:         {EPOCH}" in out


def test_info_on_a_released_format_checkpoint(capsys, tmp_path):
    state = {f"module.{k}": v for k, v in acvstereo.create_model("acvnet_small").state_dict().items()}
    torch.save({"epoch": 63, "model": state, "optimizer": {}}, tmp_path / "released.ckpt")
    code, out, _ = run_cli(capsys, "info", tmp_path / "released.ckpt")
    assert code == 0 and "architecture:  acvnet_small" in out and "6,230,944" in out
    assert "epoch:         63" in out and "other entries: optimizer" in out


# ----------------------------------------------------------------------------- bad input: one line, exit 2

def _bad_cases(tmp_path, checkpoint):
    """(label, argv after 'predict', expected message fragment) for every user error."""
    left, right = write_pair(tmp_path / "in")
    out = str(tmp_path / "out")
    corrupt = tmp_path / "corrupt.png"
    corrupt.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    empty = tmp_path / "empty.png"
    empty.touch()
    wide = tmp_path / "wide.png"
    Image.fromarray(np.zeros((HEIGHT, WIDTH + 2, 3), np.uint8)).save(wide)
    dot = tmp_path / "dot.png"
    Image.fromarray(np.zeros((1, 1, 3), np.uint8)).save(dot)
    odd = tmp_path / "odd.png"
    Image.fromarray(np.zeros((HEIGHT, 33, 3), np.uint8)).save(odd)
    regular = tmp_path / "regular_file"
    regular.write_text("x")
    (tmp_path / "empty_l").mkdir()
    (tmp_path / "empty_r").mkdir()
    unmatched_l, unmatched_r = write_folders(tmp_path / "unmatched", ("a",))
    Image.open(left).save(unmatched_r / "zzz.png")
    garbage_video = tmp_path / "broken.avi"
    garbage_video.write_bytes(b"RIFF0000AVI not a video at all" * 10)
    small_ckpt = save_checkpoint(tmp_path / "small.ckpt", acvstereo.create_model("acvnet_small"))
    truncated_ckpt = tmp_path / "truncated.ckpt"
    truncated_ckpt.write_bytes(checkpoint.read_bytes()[:1000])
    bad_list = tmp_path / "bad.txt"
    bad_list.write_text("only_one_column.png\n")
    model = ["--model", MODEL, "--checkpoint", checkpoint]
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "scene_left.pfm").write_text("keep me")
    return [
        ("missing file", [*model, tmp_path / "nope.png", right, "-o", out], "no such file"),
        ("corrupt PNG", [*model, corrupt, corrupt, "-o", out], "cannot decode"),
        ("empty file", [*model, empty, empty, "-o", out], "empty file"),
        ("mismatched sizes", [*model, left, wide, "-o", out], "differ in size"),
        ("1-pixel image", [*model, dot, dot, "-o", out], "too small"),
        ("unknown model", ["--model", "acvnet_huge", left, right, "-o", out], "unknown model"),
        ("wrong architecture", ["--model", MODEL, "--checkpoint", small_ckpt, left, right, "-o", out],
         "it is a 'acvnet_small' checkpoint"),
        ("truncated checkpoint", ["--model", MODEL, "--checkpoint", truncated_ckpt, left, right, "-o", out],
         "is a truncated or corrupt PyTorch zip file"),
        ("no checkpoint, none bundled", ["--model", MODEL, left, right, "-o", out], "a checkpoint is required"),
        ("output under a regular file", [*model, left, right, "-o", regular / "sub"], "cannot create the output folder"),
        ("existing output", [*model, left, right, "-o", existing], "already exist"),
        ("scale not a number", [*model, left, right, "-o", out, "--scale", "big"], "--scale must be a number"),
        ("scale zero", [*model, left, right, "-o", out, "--scale", "0"], "--scale must be positive"),
        ("max-disp not whole", [*model, left, right, "-o", out, "--max-disp", "1.5"], "--max-disp must be a whole"),
        ("depth without focal", [*model, left, right, "-o", out, "--depth", "--baseline", "0.5"], "give --focal"),
        ("missing calib", [*model, left, right, "-o", out, "--ply", "--calib", tmp_path / "nocalib.txt"],
         "calibration file not found"),
        ("empty folder", [*model, tmp_path / "empty_l", tmp_path / "empty_r", "-o", out], "no images"),
        ("unmatched names", [*model, unmatched_l, unmatched_r, "-o", out], "in only one of"),
        ("folder and file", [*model, unmatched_l, right, "-o", out], "not one of each"),
        ("unreadable video", [*model, "--video-sbs", garbage_video, "-o", out], "cannot read video"),
        ("missing video", [*model, "--video", tmp_path / "a.avi", tmp_path / "b.avi", "-o", out], "video not found"),
        ("odd side-by-side", [*model, "--sbs", odd, "-o", out], "even width"),
        ("one glob only", [*model, "--left-glob", "*.png", "-o", out], "go together"),
        ("glob matches nothing", [*model, "--left-glob", tmp_path / "*.jpg", "--right-glob", tmp_path / "*.png",
                                  "-o", out], "matches no files"),
        ("bad list line", [*model, "--list", bad_list, "-o", out], "expected 'LEFT RIGHT'"),
        ("two sources", [*model, left, right, "--sbs", odd, "-o", out], "exactly one input"),
        ("three inputs", [*model, left, right, left, "-o", out], "two inputs"),
        ("bad precision", [*model, left, right, "-o", out, "--precision", "fp8"], "precision must be one of"),
        ("bad device", [*model, left, right, "-o", out, "--device", "tpu-ish"], "unknown device"),
        ("onnxruntime without a graph", ["--backend", "onnxruntime", left, right, "-o", out], "needs --onnx FILE"),
        ("graph without onnxruntime", ["--onnx", tmp_path / "g.onnx", left, right, "-o", out],
         "--onnx runs with --backend onnxruntime only"),
        ("checkpoint with onnxruntime", [*model, "--backend", "onnxruntime", "--onnx", tmp_path / "g.onnx", left,
                                         right, "-o", out], "--checkpoint is not read with --backend onnxruntime"),
        ("missing graph", ["--backend", "onnxruntime", "--onnx", tmp_path / "g.onnx", left, right, "-o", out],
         "ONNX file not found"),
    ]


def test_bad_inputs_give_one_line_and_exit_2(capsys, tmp_path, checkpoint):
    cases = _bad_cases(tmp_path, checkpoint)
    assert len(cases) >= 15
    for label, argv, message in cases:
        code, out, err = run_cli(capsys, "predict", *argv)
        assert code == 2, f"{label}: exit {code}, stderr {err!r}"
        assert err.count("\n") == 1 and err.startswith("acvstereo predict: error: "), f"{label}: {err!r}"
        assert message in err, f"{label}: {err!r}"
        assert "Traceback" not in err and out == "", label
    assert (tmp_path / "existing" / "scene_left.pfm").read_text() == "keep me"
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_info_on_a_bad_file_is_one_line(capsys, tmp_path):
    (tmp_path / "bad.ckpt").write_bytes(b"garbage")
    code, _, err = run_cli(capsys, "info", tmp_path / "bad.ckpt")
    assert code == 2 and err.count("\n") == 1 and "bad.ckpt is not a" in err
