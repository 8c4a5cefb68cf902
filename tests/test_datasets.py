"""Tests of acvstereo.data.datasets on tiny fake trees of every supported layout."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from acvstereo.data import datasets as ds
from acvstereo.data.transforms import Normalize
from acvstereo.errors import InputError
from acvstereo.io import write_kitti_disparity, write_pfm

H, W = 4, 6


def _image(path: Path, value: int = 10) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.full((H, W, 3), value, np.uint8)).save(path)
    return path


def _gray(path: Path, array: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(array.astype(np.uint8)).save(path)
    return path


def _pfm(path: Path, value: float = 2.5) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    disparity = np.full((H, W), value, np.float32)
    disparity[0, 0] = np.inf
    write_pfm(path, disparity)
    return path


def _kitti_disp(path: Path, value: float = 3.0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    disparity = np.full((H, W), value, np.float32)
    disparity[1, :] = 0
    write_kitti_disparity(path, disparity)
    return path


# ----------------------------------------------------------------------------- Scene Flow

def _sceneflow_frame(frames: Path, disparity: Path, relative: str) -> None:
    left = frames / relative
    _image(left, 20)
    _image(left.parent.parent / "right" / left.name, 40)
    _pfm((disparity / relative).with_suffix(".pfm"))


def _sceneflow_tree(root: Path, merged: bool = False) -> Path:
    parts = {"FlyingThings3D": ["TRAIN/A/0000/left/0006.png", "TRAIN/B/0001/left/0007.png",
                                "TEST/A/0000/left/0006.png"],
             "Driving": ["35mm_focallength/scene_forwards/fast/left/0001.png"],
             "Monkaa": ["a_rain_of_stones_x2/left/0000.png"]}
    for folder, relatives in parts.items():
        base = root if merged else root / folder
        for relative in relatives:
            _sceneflow_frame(base / "frames_finalpass", base / "disparity", relative)
    return root


@pytest.mark.parametrize("merged", [False, True])
def test_sceneflow_splits(tmp_path, merged):
    root = _sceneflow_tree(tmp_path, merged)
    train = ds.SceneFlow(root, "train")
    assert len(train) == 4
    assert {info.split("/")[0] for info in (s.name for s in train.samples)} == {"flyingthings3d", "driving", "monkaa"}
    test = ds.SceneFlow(root, "test")
    assert [s.name for s in test.samples] == ["flyingthings3d/TEST/A/0000/left/0006"]
    assert len(ds.SceneFlow(root, "train", subsets=["monkaa"])) == 1


def test_sceneflow_sample_contents(tmp_path):
    left, right, disparity, valid = ds.SceneFlow(_sceneflow_tree(tmp_path), "test")[0]
    assert left.shape == (3, H, W) and left.dtype == torch.float32
    assert torch.allclose(left, torch.tensor(20 / 255)) and torch.allclose(right, torch.tensor(40 / 255))
    assert disparity.shape == (H, W) and disparity.dtype == torch.float32 and valid.dtype == torch.bool
    assert disparity[1, 1] == 2.5 and not valid[0, 0] and disparity[0, 0] == 0 and valid.sum() == H * W - 1


def test_sceneflow_skips_incomplete_and_reports_empty(tmp_path):
    root = _sceneflow_tree(tmp_path)
    (root / "Monkaa/frames_finalpass/a_rain_of_stones_x2/right/0000.png").unlink()
    assert len(ds.SceneFlow(root, "train")) == 3
    with pytest.raises(InputError, match="found no pairs under .*frames_cleanpass"):
        ds.SceneFlow(root, "train", pass_="cleanpass")
    with pytest.raises(InputError, match="no test split"):
        ds.SceneFlow(root, "test", subsets=["driving"])
    with pytest.raises(InputError, match="unknown Scene Flow split"):
        ds.SceneFlow(root, "val")
    with pytest.raises(InputError, match="root not found"):
        ds.SceneFlow(tmp_path / "nowhere")


# ----------------------------------------------------------------------------- KITTI

def _kitti_tree(root: Path, frames, left: str, right: str, occ: str, noc: str, obj: str | None) -> Path:
    for frame in frames:
        name = f"{frame:06d}_10.png"
        for split in ("training", "testing"):
            _image(root / split / left / name)
            _image(root / split / left / f"{frame:06d}_11.png")
            _image(root / split / right / name)
        _kitti_disp(root / "training" / occ / name, 3.0)
        _kitti_disp(root / "training" / noc / name, 2.0)
        if obj:
            _gray(root / "training" / obj / name, np.eye(H, W) * 3)
    return root


def test_kitti2015_splits_and_foreground(tmp_path):
    root = _kitti_tree(tmp_path, range(8), "image_2", "image_3", "disp_occ_0", "disp_noc_0", "obj_map")
    assert len(ds.KITTI2015(root, "all")) == 8
    val = ds.KITTI2015(root, "val")
    assert [s.name for s in val.samples] == ["000001_10", "000006_10"]
    assert [s.name for s in ds.KITTI2015(root, "train").samples] == [f"{i:06d}_10" for i in (0, 2, 3, 4, 5, 7)]
    left, right, disparity, valid = val[0]
    assert disparity[0, 0] == 3.0 and not valid[1].any() and valid[0].all()
    info = val.sample_info(0)
    np.testing.assert_array_equal(info["foreground"], np.eye(H, W, dtype=bool))
    assert info["disparity_noc"][0, 0] == 2.0 and info["left"].name == "000001_10.png"
    assert ds.KITTI2015(root, "val", disparity="noc")[0][2][0, 0] == 2.0


def test_kitti_test_split_has_no_ground_truth(tmp_path):
    root = _kitti_tree(tmp_path, range(3), "image_2", "image_3", "disp_occ_0", "disp_noc_0", None)
    test = ds.KITTI2015(root, "test")
    assert len(test) == 3
    _, _, disparity, valid = test[0]
    assert disparity.shape == (H, W) and not valid.any() and test.sample_info(0)["disparity"] is None


def test_kitti2012_val_frames(tmp_path):
    root = _kitti_tree(tmp_path, range(178, 182), "colored_0", "colored_1", "disp_occ", "disp_noc", None)
    _image(root / "training" / "colored_0" / "preview_10.png")  # not a frame: ignored
    assert [s.name for s in ds.KITTI2012(root, "val").samples] == ["000180_10", "000181_10"]
    assert [s.name for s in ds.KITTI2012(root, "train").samples] == ["000178_10", "000179_10"]
    assert "foreground" not in ds.KITTI2012(root, "all").sample_info(0)
    with pytest.raises(InputError, match="found no pairs .*colored_0"):
        ds.KITTI2012(tmp_path / "testing", "all")
    with pytest.raises(InputError, match="unknown KITTI 2012 split"):
        ds.KITTI2012(root, "training")


# ----------------------------------------------------------------------------- Middlebury, ETH3D

def _scene(folder: Path, gt_folder: Path | None, gt_name: str = "disp0GT.pfm") -> None:
    _image(folder / "im0.png", 30)
    _image(folder / "im1.png", 60)
    if gt_folder:
        _pfm(gt_folder / gt_name, 7.0)
        _gray(gt_folder / "mask0nocc.png", np.full((H, W), 255) - np.eye(H, W) * 127)


def test_middlebury2014(tmp_path):
    root = tmp_path / "MiddEval3"
    for scene in ("Adirondack", "Jadeplant"):
        _scene(root / "trainingH" / scene, root / "trainingH" / scene)
        _scene(root / "testH" / scene, None)
    _scene(root / "additionalQ" / "Backpack", root / "additionalQ" / "Backpack", "disp0.pfm")
    training = ds.Middlebury2014(tmp_path)  # the MiddEval3 folder is found below the given root
    assert [s.name for s in training.samples] == ["Adirondack", "Jadeplant"]
    _, _, disparity, valid = training[0]
    assert disparity[1, 1] == 7.0 and not valid[0, 0]
    np.testing.assert_array_equal(training.sample_info(0)["nonoccluded"], ~np.eye(H, W, dtype=bool))
    assert len(ds.Middlebury2014(root, split="test")) == 2
    assert len(ds.Middlebury2014(root, "Q", "additional")) == 1
    with pytest.raises(InputError, match="found no pairs .*trainingF"):
        ds.Middlebury2014(root, "F")


def test_middlebury2014_quarter_resolution_and_the_error_naming_it(tmp_path):
    quarter = tmp_path / "MiddEval3" / "trainingQ"
    for scene in ("Adirondack", "Motorcycle"):
        _scene(quarter / scene, quarter / scene)
    assert [s.name for s in ds.Middlebury2014(tmp_path, resolution="Q").samples] == ["Adirondack", "Motorcycle"]
    from_config = ds.create_dataset("middlebury2014", tmp_path, resolution="Q")  # a config's `options`
    assert from_config.resolution == "Q" and len(from_config) == 2
    with pytest.raises(InputError, match=r"expected trainingH/<scene>/im0.png, im1.png and disp0GT.pfm; "
                                         r"found trainingQ/ — pass --resolution Q \(Python: resolution='Q'\)$"):
        ds.Middlebury2014(tmp_path)
    _scene(tmp_path / "MiddEval3" / "trainingF" / "Piano", tmp_path / "MiddEval3" / "trainingF" / "Piano")
    with pytest.raises(InputError, match="found trainingF/, trainingQ/ — pass --resolution F or Q"):
        ds.Middlebury2014(tmp_path, "H")


def test_eth3d(tmp_path):
    for scene in ("delivery_area_1l", "facade_1s"):
        _scene(tmp_path / "two_view_training" / scene, tmp_path / "two_view_training_gt" / scene)
    _scene(tmp_path / "two_view_test" / "lakeside_1l", None)
    train = ds.ETH3D(tmp_path)
    assert len(train) == 2 and train[1][2][2, 2] == 7.0
    assert train.sample_info(1)["nonoccluded"].sum() == H * W - H
    assert len(ds.ETH3D(tmp_path, "test")) == 1
    with pytest.raises(InputError, match="found no pairs .*two_view_training"):
        ds.ETH3D(tmp_path / "two_view_test")


# ----------------------------------------------------------------------------- users' data

def test_stereo_folder(tmp_path):
    for name in ("a", "b"):
        _image(tmp_path / "left" / f"{name}.png")
        _image(tmp_path / "right" / f"{name}.jpg")
    assert len(ds.StereoFolder(tmp_path)) == 2 and not ds.StereoFolder(tmp_path)[0][3].any()
    _pfm(tmp_path / "disp" / "a.pfm")
    with pytest.raises(InputError, match="1 left image.*no disparity.*b.png"):
        ds.StereoFolder(tmp_path)
    write_kitti_disparity(tmp_path / "disp" / "b.png", np.ones((H, W), np.float32))
    folder = ds.StereoFolder(tmp_path)
    assert folder[0][2][1, 1] == 2.5 and folder[1][2][1, 1] == 1.0
    _image(tmp_path / "left" / "c.png")
    with pytest.raises(InputError, match="no right image"):
        ds.StereoFolder(tmp_path)


def test_stereo_folder_selects_and_excludes_names(tmp_path):
    for name in ("a", "b", "c"):
        _image(tmp_path / "left" / f"{name}.png")
        _image(tmp_path / "right" / f"{name}.png")
    assert [s.name for s in ds.StereoFolder(tmp_path, names=["c", "a"]).samples] == ["a", "c"]
    assert [s.name for s in ds.StereoFolder(tmp_path, exclude=["b"]).samples] == ["a", "c"]
    assert [s.name for s in ds.create_dataset("folder", tmp_path, exclude=["a", "b"]).samples] == ["c"]
    with pytest.raises(InputError, match="1 frame name.*not found.*: d"):
        ds.StereoFolder(tmp_path, exclude=["d"])
    with pytest.raises(InputError, match="found no pairs"):
        ds.StereoFolder(tmp_path, names=["a"], exclude=["a"])


def test_stereo_list(tmp_path):
    _image(tmp_path / "l.png")
    _image(tmp_path / "r.png")
    _pfm(tmp_path / "d.pfm")
    list_file = tmp_path / "pairs.txt"
    list_file.write_text("# left right disparity\nl.png r.png d.pfm\n\nl.png r.png  # no ground truth\n")
    pairs = ds.StereoList(list_file)
    assert len(pairs) == 2 and pairs[0][2][1, 1] == 2.5 and not pairs[1][3].any()
    list_file.write_text("l.png\n")
    with pytest.raises(InputError, match="line 1: expected 'left right"):
        ds.StereoList(list_file)
    list_file.write_text("l.png missing.png\n")
    with pytest.raises(InputError, match="line 1: file not found"):
        ds.StereoList(list_file)
    with pytest.raises(InputError, match="list file not found"):
        ds.StereoList(tmp_path / "none.txt")


def test_disparity_size_mismatch_is_an_input_error(tmp_path):
    _image(tmp_path / "l.png")
    _image(tmp_path / "r.png")
    write_pfm(tmp_path / "d.pfm", np.zeros((2, 2), np.float32))
    (tmp_path / "pairs.txt").write_text("l.png r.png d.pfm\n")
    with pytest.raises(InputError, match="does not match the image size"):
        ds.StereoList(tmp_path / "pairs.txt")[0]


# ----------------------------------------------------------------------------- factory

def test_create_dataset(tmp_path):
    root = _sceneflow_tree(tmp_path)
    assert "kitti2015" in ds.list_datasets() and "sceneflow" in ds.list_datasets()
    test = ds.create_dataset("SceneFlow", root, "test", transform=Normalize())
    assert isinstance(test, ds.SceneFlow) and len(test) == 1
    assert torch.allclose(test[0][0][0], torch.tensor((20 / 255 - 0.485) / 0.229))
    assert len(ds.create_dataset("sceneflow", root)) == 4
    with pytest.raises(InputError, match="unknown dataset 'nope'"):
        ds.create_dataset("nope", root)
    with pytest.raises(InputError, match="does not take resolution"):
        ds.create_dataset("sceneflow", root, resolution="H")
