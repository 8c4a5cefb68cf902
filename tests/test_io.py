"""Tests of acvstereo.io: PFM, KITTI PNG, disparity dispatch, masks, calibration and images."""
from __future__ import annotations

import struct

import numpy as np
import pytest
from PIL import Image

from acvstereo import io
from acvstereo.errors import InputError


# ----------------------------------------------------------------------------- PFM

@pytest.mark.parametrize("shape", [(4, 5), (3, 2, 3)])
def test_pfm_round_trip(tmp_path, shape):
    array = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    io.write_pfm(tmp_path / "a.pfm", array)
    back = io.read_pfm(tmp_path / "a.pfm")
    assert back.dtype == np.float32 and back.shape == shape
    np.testing.assert_array_equal(back, array)


def test_write_pfm_is_little_endian_bottom_row_first(tmp_path):
    io.write_pfm(tmp_path / "a.pfm", np.array([[1, 2], [3, 4]], np.float32))
    assert (tmp_path / "a.pfm").read_bytes() == b"Pf\n2 2\n-1.0\n" + struct.pack("<4f", 3, 4, 1, 2)


@pytest.mark.parametrize("endian, scale", [(">", b"1.0"), ("<", b"-1.0")])
def test_read_hand_made_pfm(tmp_path, endian, scale):
    # Rows are stored bottom-up: the file's first row is the image's last row.
    body = struct.pack(f"{endian}6f", 4, 5, 6, 1, 2, 3)
    (tmp_path / "x.pfm").write_bytes(b"Pf\n3 2\n" + scale + b"\n" + body)
    np.testing.assert_array_equal(io.read_pfm(tmp_path / "x.pfm"), [[1, 2, 3], [4, 5, 6]])


def test_read_hand_made_colour_pfm(tmp_path):
    body = struct.pack(">6f", 1, 2, 3, 4, 5, 6)
    (tmp_path / "c.pfm").write_bytes(b"PF\n2 1\n1\n" + body)
    np.testing.assert_array_equal(io.read_pfm(tmp_path / "c.pfm"), [[[1, 2, 3], [4, 5, 6]]])


@pytest.mark.parametrize("content, message", [
    (b"P6\n2 2\n-1\n" + bytes(16), "malformed PFM header"),
    (b"Pf\n2 x\n-1\n" + bytes(16), "malformed PFM header"),
    (b"Pf\n2 2\n0\n" + bytes(16), "non-zero scale"),
    (b"Pf\n2 2\n-1\n" + bytes(12), "truncated PFM"),
])
def test_read_pfm_rejects_bad_files(tmp_path, content, message):
    (tmp_path / "bad.pfm").write_bytes(content)
    with pytest.raises(InputError, match=message):
        io.read_pfm(tmp_path / "bad.pfm")


def test_write_pfm_rejects_bad_shape(tmp_path):
    with pytest.raises(InputError, match="H×W or H×W×3"):
        io.write_pfm(tmp_path / "a.pfm", np.zeros((2, 2, 2), np.float32))


# ----------------------------------------------------------------------------- KITTI disparity

def test_write_kitti_disparity_encoding(tmp_path):
    disparity = np.array([[0.0, 1.5, np.nan], [300.0, -1.0, 2.001]], np.float32)
    io.write_kitti_disparity(tmp_path / "d.png", disparity)
    raw = np.asarray(Image.open(tmp_path / "d.png"))
    assert raw.dtype == np.uint16
    np.testing.assert_array_equal(raw, [[0, 384, 0], [65535, 0, 512]])


def test_read_kitti_disparity_values(tmp_path):
    Image.fromarray(np.array([[0, 256, 1000]], np.uint16)).save(tmp_path / "d.png")
    disparity, valid = io.read_kitti_disparity(tmp_path / "d.png")
    assert disparity.dtype == np.float32
    np.testing.assert_allclose(disparity, [[0, 1, 1000 / 256]])
    np.testing.assert_array_equal(valid, [[False, True, True]])


def test_read_kitti_disparity_rejects_8_bit(tmp_path):
    Image.fromarray(np.zeros((2, 2), np.uint8)).save(tmp_path / "d.png")
    with pytest.raises(InputError, match="16-bit"):
        io.read_kitti_disparity(tmp_path / "d.png")


# ----------------------------------------------------------------------------- disparity dispatch

def test_read_disparity_pfm_inf_is_invalid(tmp_path):
    io.write_pfm(tmp_path / "d.pfm", np.array([[1.0, np.inf], [np.nan, 4.0]], np.float32))
    disparity, valid = io.read_disparity(tmp_path / "d.pfm")
    np.testing.assert_array_equal(disparity, [[1, 0], [0, 4]])
    np.testing.assert_array_equal(valid, [[True, False], [False, True]])


@pytest.mark.parametrize("suffix", [".pfm", ".png", ".npy"])
def test_write_then_read_disparity(tmp_path, suffix):
    disparity = np.array([[0.5, 2.25], [10.0, 191.75]], np.float32)
    io.write_disparity(tmp_path / f"d{suffix}", disparity)
    back, valid = io.read_disparity(tmp_path / f"d{suffix}")
    np.testing.assert_allclose(back, disparity)
    assert valid.all()


def test_read_disparity_errors(tmp_path):
    with pytest.raises(InputError, match="unsupported disparity file"):
        io.read_disparity(tmp_path / "d.tif")
    with pytest.raises(InputError, match="unsupported disparity file"):
        io.write_disparity(tmp_path / "d.tif", np.zeros((2, 2)))
    io.write_pfm(tmp_path / "c.pfm", np.zeros((2, 2, 3), np.float32))
    with pytest.raises(InputError, match="H×W"):
        io.read_disparity(tmp_path / "c.pfm")
    (tmp_path / "bad.npy").write_bytes(b"not numpy")
    with pytest.raises(InputError, match="cannot read"):
        io.read_disparity(tmp_path / "bad.npy")
    with pytest.raises(InputError, match="not found"):
        io.read_disparity(tmp_path / "missing.pfm")


# ----------------------------------------------------------------------------- masks

def test_read_mask_keeps_only_255(tmp_path):
    Image.fromarray(np.array([[0, 128, 255]], np.uint8)).save(tmp_path / "mask0nocc.png")
    np.testing.assert_array_equal(io.read_mask(tmp_path / "mask0nocc.png"), [[False, False, True]])


def test_read_kitti_foreground(tmp_path):
    Image.fromarray(np.array([[0, 1, 7]], np.uint8)).save(tmp_path / "obj.png")
    np.testing.assert_array_equal(io.read_kitti_foreground(tmp_path / "obj.png"), [[False, True, True]])


# ----------------------------------------------------------------------------- calibration

MIDDLEBURY_CALIB = """cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]
cam1=[3997.684 0 1307.839; 0 3997.684 1011.728; 0 0 1]
doffs=131.111
baseline=193.001
width=2964
height=1988
ndisp=280
isint=0
vmin=31
vmax=257
dyavg=0.918
dymax=1.516
"""


def test_read_middlebury_calib(tmp_path):
    (tmp_path / "calib.txt").write_text(MIDDLEBURY_CALIB)
    calib = io.read_middlebury_calib(tmp_path / "calib.txt")
    assert calib["focal"] == pytest.approx(3997.684)
    assert (calib["cx"], calib["cy"]) == pytest.approx((1176.728, 1011.728))
    assert calib["cam1"][0, 2] == pytest.approx(1307.839)
    assert calib["doffs"] == pytest.approx(131.111) and calib["baseline"] == pytest.approx(193.001)
    assert (calib["width"], calib["height"], calib["ndisp"], calib["vmin"], calib["vmax"]) == (2964, 1988, 280, 31, 257)
    assert isinstance(calib["width"], int) and calib["dymax"] == pytest.approx(1.516)


def test_read_middlebury_calib_errors(tmp_path):
    (tmp_path / "a.txt").write_text("doffs=1\n")
    with pytest.raises(InputError, match="cam0"):
        io.read_middlebury_calib(tmp_path / "a.txt")
    (tmp_path / "b.txt").write_text("cam0 [1 0 0; 0 1 0; 0 0 1]\n")
    with pytest.raises(InputError, match="key=value"):
        io.read_middlebury_calib(tmp_path / "b.txt")
    (tmp_path / "c.txt").write_text("cam0=[1 0 0; 0 1 0; 0 0 1]\nndisp=many\n")
    with pytest.raises(InputError, match="cannot parse"):
        io.read_middlebury_calib(tmp_path / "c.txt")


P2 = "7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03"
P3 = "7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0 0 1 2.729905e-03"
KITTI_BASELINE = (44.85728 + 339.5242) / 721.5377


@pytest.mark.parametrize("text", [
    f"calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\nP_rect_02: {P2}\nP_rect_03: {P3}\n",
    f"P0: {P2}\nP1: {P2}\nP2: {P2}\nP3: {P3}\nR0_rect: 1 0 0 0 1 0 0 0 1\n",
])
def test_read_kitti_calib_both_styles(tmp_path, text):
    (tmp_path / "calib.txt").write_text(text)
    calib = io.read_kitti_calib(tmp_path / "calib.txt")
    assert calib["focal"] == pytest.approx(721.5377)
    assert (calib["cx"], calib["cy"]) == pytest.approx((609.5593, 172.854))
    assert calib["baseline"] == pytest.approx(KITTI_BASELINE)
    assert calib["P3"].shape == (3, 4)


def test_read_kitti_calib_errors(tmp_path):
    (tmp_path / "a.txt").write_text(f"P2: {P2}\n")
    with pytest.raises(InputError, match="P_rect_03 or P3"):
        io.read_kitti_calib(tmp_path / "a.txt")
    (tmp_path / "b.txt").write_text(f"P2: {P3}\nP3: {P2}\n")
    with pytest.raises(InputError, match="not to the right"):
        io.read_kitti_calib(tmp_path / "b.txt")


# ----------------------------------------------------------------------------- images

def _save(tmp_path, array, name, mode=None):
    image = Image.fromarray(array)
    (image.convert(mode) if mode else image).save(tmp_path / name)
    return tmp_path / name


def test_read_image_rgb_gray_alpha_palette(tmp_path):
    rgb = np.random.default_rng(1).integers(0, 256, (4, 6, 3), dtype=np.uint8)
    np.testing.assert_array_equal(io.read_image(_save(tmp_path, rgb, "rgb.png")), rgb)
    gray = rgb[..., 0]
    out = io.read_image(_save(tmp_path, gray, "gray.png"))
    assert out.dtype == np.uint8 and out.shape == (4, 6, 3)
    np.testing.assert_array_equal(out, np.repeat(gray[..., None], 3, axis=2))
    rgba = np.concatenate([rgb, np.zeros((4, 6, 1), np.uint8)], axis=2)
    np.testing.assert_array_equal(io.read_image(_save(tmp_path, rgba, "rgba.png")), rgb)
    assert io.read_image(_save(tmp_path, rgb, "pal.png", mode="P")).shape == (4, 6, 3)


def test_read_image_16_bit_is_float(tmp_path):
    path = _save(tmp_path, np.array([[0, 65535, 257]], np.uint16), "ir16.png")
    out = io.read_image(path)
    assert out.dtype == np.float32 and out.shape == (1, 3, 3)
    np.testing.assert_allclose(out[0, :, 1], [0, 1, 1 / 255], rtol=1e-6)


def test_read_image_file_errors(tmp_path):
    with pytest.raises(InputError, match="image not found"):
        io.read_image(tmp_path / "missing.png")
    with pytest.raises(InputError, match="directory"):
        io.read_image(tmp_path)
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(InputError, match="empty file"):
        io.read_image(tmp_path / "empty.png")
    (tmp_path / "corrupt.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(InputError, match="cannot decode"):
        io.read_image(tmp_path / "corrupt.png")
    with pytest.raises(InputError, match="file path or a numpy array"):
        io.read_image(42)


@pytest.mark.parametrize("array, expected", [
    (np.full((2, 3), 255, np.uint8), 1.0),
    (np.full((2, 3, 1), 51, np.uint8), 0.2),
    (np.full((2, 3, 3), 51, np.uint8), 0.2),
    (np.full((2, 3, 4), 51, np.uint8), 0.2),
    (np.full((2, 3, 3), 65535, np.uint16), 1.0),
    (np.full((2, 3), 0.25, np.float32), 0.25),
    (np.full((2, 3, 4), 0.5, np.float64), 0.5),
    (np.full((2, 3), 16, np.uint16), 16 / 65535),
])
def test_to_float_rgb_arrays(array, expected):
    out = io.to_float_rgb(array)
    assert out.dtype == np.float32 and out.shape == (2, 3, 3)
    np.testing.assert_allclose(out, expected, rtol=1e-6)


def test_to_float_rgb_from_file(tmp_path):
    path = _save(tmp_path, np.full((2, 2, 3), 102, np.uint8), "a.png")
    np.testing.assert_allclose(io.to_float_rgb(path), 0.4, rtol=1e-6)


@pytest.mark.parametrize("array, message", [
    (np.zeros((2, 3), np.int32), "dtype int32"),
    (np.zeros((2, 3), bool), "dtype bool"),
    (np.zeros((3, 8, 8), np.uint8), r"shape \(3, 8, 8\)"),
    (np.zeros((2, 3, 2), np.uint8), r"shape \(2, 3, 2\)"),
    (np.zeros((0, 3), np.uint8), r"shape \(0, 3\)"),
    (np.zeros(5, np.uint8), r"shape \(5,\)"),
    (np.full((2, 2), np.nan, np.float32), "NaN or inf"),
    (np.full((2, 2), np.inf, np.float32), "NaN or inf"),
    (np.full((2, 2), 200.0, np.float32), r"values in \[0, 1\]"),
])
def test_to_float_rgb_rejects(array, message):
    with pytest.raises(InputError, match=message):
        io.to_float_rgb(array)


def test_write_png_rgb_round_trip(tmp_path):
    image = np.random.default_rng(2).integers(0, 256, (3, 4, 3), dtype=np.uint8)
    io.write_png_rgb(tmp_path / "a.png", image)
    np.testing.assert_array_equal(io.read_image(tmp_path / "a.png"), image)
    io.write_png_rgb(tmp_path / "f.png", np.full((2, 2), 1.0, np.float32))
    np.testing.assert_array_equal(io.read_image(tmp_path / "f.png"), 255)


def test_write_png_uint16(tmp_path):
    values = np.array([[0, 1, 65535]], np.uint16)
    io.write_png_uint16(tmp_path / "a.png", values)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "a.png")), values)
    with pytest.raises(InputError, match="uint16"):
        io.write_png_uint16(tmp_path / "b.png", values.astype(np.int32))
