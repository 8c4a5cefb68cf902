"""acvstereo.outputs: the camera of depth and point clouds, and the files one prediction is written as."""
from __future__ import annotations

import math

import numpy as np
import pytest

from acvstereo.errors import InputError
from acvstereo.geometry import read_ply
from acvstereo.io import read_image, read_kitti_disparity, read_pfm
from acvstereo.outputs import (CAMERA_SUFFIXES, DISPARITY_SUFFIXES, Camera, positive_number, prediction_points,
                               read_calib, resolve_camera, write_outputs)
from acvstereo.predict import Prediction
from acvstereo.visualize import colorize

MIDDLEBURY = ("cam0=[100 0 20; 0 100 15; 0 0 1]\ncam1=[100 0 22; 0 100 15; 0 0 1]\n"
              "doffs=2\nbaseline=150.5\nwidth=48\nheight=32\nndisp=64\n")
KITTI = ("P0: 700 0 24 0 0 700 16 0 0 0 1 0\nP1: 700 0 24 -378 0 700 16 0 0 0 1 0\n"
         "P2: 700 0 24 42 0 700 16 0.2 0 0 1 0.003\nP3: 700 0 24 -336 0 700 16 0 0 0 1 0\n")


@pytest.fixture
def middlebury(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(MIDDLEBURY)
    return path


@pytest.fixture
def prediction():
    """A 3×4 prediction with one invalid (zero) disparity and a distinct colour per pixel."""
    disparity = np.array([[2.0, 4.0, 8.0, 1.5], [0.0, 5.0, 10.0, 2.5], [3.0, 6.0, 12.0, 0.25]], np.float32)
    confidence = np.linspace(-0.2, 1.2, disparity.size, dtype=np.float32).reshape(disparity.shape)
    image = np.random.default_rng(0).random((*disparity.shape, 3)).astype(np.float32)
    return Prediction(disparity, confidence, image)


# ----------------------------------------------------------------------------- numbers and cameras

def test_positive_number_takes_text_and_numbers_and_names_the_option_when_wrong():
    assert positive_number("2.5", "--focal") == 2.5
    assert positive_number(7.0, "--focal") == 7.0
    assert positive_number("192", "--max-disp", int) == 192
    assert positive_number(None, "--focal") is None
    for value, message in [("x", "--focal must be a number, got 'x'"), ("0", "--focal must be positive, got '0'"),
                           (-1.0, "--focal must be positive, got -1.0"), ("inf", "--focal must be positive"),
                           ("nan", "--focal must be positive")]:
        with pytest.raises(InputError, match=message):
            positive_number(value, "--focal")
    with pytest.raises(InputError, match="--max-disp must be a whole number, got '1.5'"):
        positive_number("1.5", "--max-disp", int)


def test_read_calib_tells_middlebury_from_kitti(middlebury, tmp_path):
    calib = read_calib(middlebury)
    assert (calib["focal"], calib["cx"], calib["cy"], calib["doffs"], calib["baseline"]) == (100, 20, 15, 2, 150.5)
    kitti = tmp_path / "000000.txt"
    kitti.write_text(KITTI)
    calib = read_calib(kitti)
    assert calib["focal"] == 700 and calib["baseline"] == pytest.approx(0.54)
    assert (calib["cx"], calib["cy"]) == (24, 16)
    with pytest.raises(InputError, match="calibration file not found: .*nope.txt"):
        read_calib(tmp_path / "nope.txt")


def test_resolve_camera_from_a_middlebury_calib_file(middlebury):
    assert resolve_camera(middlebury) == Camera(100.0, 150.5, 20.0, 15.0, 2.0)


def test_focal_and_baseline_override_the_calib_file(middlebury):
    assert resolve_camera(middlebury, focal="80") == Camera(80.0, 150.5, 20.0, 15.0, 2.0)
    assert resolve_camera(middlebury, baseline=0.3) == Camera(100.0, 0.3, 20.0, 15.0, 2.0)


def test_resolve_camera_from_focal_and_baseline_alone():
    camera = resolve_camera(focal="50", baseline=0.1)
    assert camera == Camera(50.0, 0.1) and camera.cx is None and camera.cy is None and camera.doffs == 0.0


@pytest.mark.parametrize("kwargs,message", [
    ({}, "--depth/--ply need the camera: give --focal and --baseline, or --calib FILE"),
    ({"baseline": "0.5"}, "--depth/--ply need the camera: give --focal, or --calib FILE"),
    ({"focal": 100.0}, "--depth/--ply need the camera: give --baseline, or --calib FILE"),
    ({"focal": "wide", "baseline": "1"}, "--focal must be a number, got 'wide'"),
    ({"focal": "3", "baseline": "-1"}, "--baseline must be positive, got '-1'"),
    ({"calib": "no/such/calib.txt"}, "calibration file not found: no/such/calib.txt"),
])
def test_resolve_camera_refuses_bad_or_missing_values(kwargs, message):
    with pytest.raises(InputError) as raised:
        resolve_camera(**kwargs)
    assert str(raised.value) == message


# ----------------------------------------------------------------------------- point cloud

def test_prediction_points_use_the_camera_principal_point_else_the_image_centre(prediction):
    disparity = prediction.disparity
    rows, cols = np.nonzero(disparity > 0)
    for camera, (cx, cy) in [(Camera(100.0, 0.5, cx=1.0, cy=2.0, doffs=0.5), (1.0, 2.0)),
                             (Camera(100.0, 0.5, doffs=0.5), (1.5, 1.0))]:
        points = prediction_points(prediction, camera)
        assert points.shape == (disparity.size - 1, 6)
        z = 100.0 * 0.5 / (disparity[rows, cols] + 0.5)
        np.testing.assert_allclose(points[:, 2], z, rtol=1e-6)
        np.testing.assert_allclose(points[:, 0], (cols - cx) * z / 100.0, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(points[:, 1], (rows - cy) * z / 100.0, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(points[:, 3:], prediction.image[rows, cols] * 255.0, rtol=1e-5)


# ----------------------------------------------------------------------------- files

def test_every_output_reads_back_as_the_prediction(prediction, tmp_path):
    camera = Camera(100.0, 0.5, cx=1.0, cy=2.0, doffs=0.5)
    stem = tmp_path / "pair"
    paths = write_outputs(prediction, stem, DISPARITY_SUFFIXES + CAMERA_SUFFIXES, camera)
    assert paths == {suffix: tmp_path / f"pair{suffix}" for suffix in DISPARITY_SUFFIXES + CAMERA_SUFFIXES}
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths.values())
    disparity = prediction.disparity
    np.testing.assert_array_equal(read_pfm(paths[".pfm"]), disparity)
    np.testing.assert_array_equal(np.load(paths[".npy"]), disparity)
    kitti, valid = read_kitti_disparity(paths[".png"])
    np.testing.assert_array_equal(valid, disparity > 0)
    np.testing.assert_allclose(kitti[valid], disparity[valid], atol=0.5 / 256)
    np.testing.assert_array_equal(read_image(paths["_color.png"]), colorize(disparity))
    gray = np.rint(np.clip(prediction.confidence, 0.0, 1.0) * 255).astype(np.uint8)
    np.testing.assert_array_equal(read_image(paths["_confidence.png"]), np.repeat(gray[..., None], 3, axis=2))
    depth = read_pfm(paths["_depth.pfm"])
    np.testing.assert_array_equal(depth, prediction.depth(100.0, 0.5, 0.5))
    assert depth[1, 0] == 0.0 and math.isclose(depth[0, 0], 100 * 0.5 / 2.5, rel_tol=1e-6)
    np.testing.assert_array_equal(np.load(paths["_depth.npy"]), depth)
    cloud = prediction_points(prediction, camera)
    ply = read_ply(paths[".ply"])
    np.testing.assert_array_equal(ply[:, :3], cloud[:, :3])
    np.testing.assert_array_equal(ply[:, 3:], np.rint(cloud[:, 3:]))


def test_outputs_replace_existing_files_and_write_only_what_is_asked(prediction, tmp_path):
    (tmp_path / "pair.pfm").write_text("old")
    (tmp_path / "pair.ply").write_text("old")
    paths = write_outputs(prediction, tmp_path / "pair", [".pfm", ".ply"], Camera(50.0, 1.0))
    np.testing.assert_array_equal(read_pfm(paths[".pfm"]), prediction.disparity)
    assert read_ply(paths[".ply"]).shape == (prediction.disparity.size - 1, 6)
    assert write_outputs(prediction, tmp_path / "none", []) == {}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pair.pfm", "pair.ply"]


@pytest.mark.parametrize("suffixes,camera,message", [
    ([".pfm", ".tiff"], Camera(50.0, 1.0), "unknown output suffix '.tiff'"),
    ([".pfm", "_depth.pfm"], None, "need a camera"),
])
def test_bad_suffixes_are_refused_before_anything_is_written(prediction, tmp_path, suffixes, camera, message):
    with pytest.raises(ValueError, match=message):
        write_outputs(prediction, tmp_path / "pair", suffixes, camera)
    assert not any(tmp_path.iterdir())
