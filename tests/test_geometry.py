"""Depth, point clouds and PLY files against hand-computed values."""
from __future__ import annotations

import numpy as np
import pytest

from acvstereo.errors import InputError
from acvstereo.geometry import disparity_to_depth, intrinsics_matrix, point_cloud, read_ply, write_ply

DISPARITY = np.array([[10.0, 20.0, 0.0], [-1.0, np.nan, 40.0]], np.float32)


def test_depth_is_focal_times_baseline_over_disparity():
    depth = disparity_to_depth(DISPARITY, focal_px=100.0, baseline=0.2)
    np.testing.assert_allclose(depth, [[2.0, 1.0, 0.0], [0.0, 0.0, 0.5]])
    assert depth.dtype == np.float32


def test_depth_with_middlebury_doffs():
    depth = disparity_to_depth(np.array([[10.0, 30.0]]), focal_px=1000.0, baseline=100.0, doffs=10.0)
    np.testing.assert_allclose(depth, [[5000.0, 2500.0]])


def test_intrinsics_matrix():
    np.testing.assert_array_equal(intrinsics_matrix(5.0, 1.0, 2.0), [[5, 0, 1], [0, 5, 2], [0, 0, 1]])
    assert intrinsics_matrix(5.0, 1.0, 2.0, focal_y_px=6.0)[1, 1] == 6.0


def test_point_cloud_by_hand():
    K = intrinsics_matrix(100.0, 1.0, 0.5)
    points = point_cloud(DISPARITY, K, baseline=0.2)
    # valid pixels in row-major order: (v=0,u=0) d=10, (0,1) d=20, (1,2) d=40
    expected = [[(0 - 1.0) * 2.0 / 100, (0 - 0.5) * 2.0 / 100, 2.0],
                [(1 - 1.0) * 1.0 / 100, (0 - 0.5) * 1.0 / 100, 1.0],
                [(2 - 1.0) * 0.5 / 100, (1 - 0.5) * 0.5 / 100, 0.5]]
    np.testing.assert_allclose(points, expected, rtol=1e-6)


def test_point_cloud_colours_uint8_and_float():
    K = intrinsics_matrix(100.0, 1.0, 0.5)
    colours = np.arange(18, dtype=np.uint8).reshape(2, 3, 3) * 10
    points = point_cloud(DISPARITY, K, 0.2, colors=colours)
    np.testing.assert_array_equal(points[:, 3:], [[0, 10, 20], [30, 40, 50], [150, 160, 170]])
    float_points = point_cloud(DISPARITY, K, 0.2, colors=colours / 255.0)
    np.testing.assert_allclose(float_points, points, atol=1e-4)


@pytest.mark.parametrize("call,message", [
    (lambda: disparity_to_depth(np.zeros((2, 2, 2)), 1.0, 1.0), "2-D"),
    (lambda: disparity_to_depth(DISPARITY, 0.0, 1.0), "focal length must be a positive"),
    (lambda: disparity_to_depth(DISPARITY, 1.0, -2.0), "baseline must be a positive"),
    (lambda: point_cloud(DISPARITY, np.eye(2), 1.0), "3×3"),
    (lambda: point_cloud(DISPARITY, np.eye(3), 1.0, colors=np.zeros((2, 2, 3))), "colors must be"),
    (lambda: write_ply("unused.ply", np.zeros((3, 4))), "N×3 or N×6"),
])
def test_geometry_errors(call, message):
    with pytest.raises(InputError, match=message):
        call()


def test_ply_round_trip_and_header(tmp_path):
    points = np.array([[1.5, -2.0, 3.0, 255, 0, 10], [0.0, 0.25, 9.0, 1, 2, 3]], np.float32)
    path = write_ply(tmp_path / "cloud.ply", points)
    data = path.read_bytes()
    header = data[: data.index(b"end_header\n")].decode().splitlines()
    assert header == ["ply", "format binary_little_endian 1.0", "element vertex 2",
                      "property float x", "property float y", "property float z",
                      "property uchar red", "property uchar green", "property uchar blue"]
    assert len(data) - data.index(b"end_header\n") - len(b"end_header\n") == 2 * (3 * 4 + 3)
    np.testing.assert_array_equal(read_ply(path), points)
    xyz = write_ply(tmp_path / "xyz.ply", points[:, :3])
    np.testing.assert_array_equal(read_ply(xyz), points[:, :3])


def test_ply_is_never_overwritten_by_default(tmp_path):
    path = tmp_path / "cloud.ply"
    path.write_text("mine")
    with pytest.raises(FileExistsError, match="overwrite"):
        write_ply(path, np.zeros((1, 3)))
    assert path.read_text() == "mine"
    write_ply(path, np.ones((1, 3)), overwrite=True)
    np.testing.assert_array_equal(read_ply(path), [[1, 1, 1]])
    assert not list(tmp_path.glob(".*tmp"))


def test_read_ply_rejects_other_files(tmp_path):
    path = tmp_path / "not.ply"
    path.write_bytes(b"hello")
    with pytest.raises(InputError, match="not a PLY file"):
        read_ply(path)
