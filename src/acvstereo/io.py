"""Stereo file formats: images, disparity maps (PFM, KITTI PNG, NPY), masks and calibration files.

This is the one place that decodes and encodes files for the datasets, the predictor and the
synthetic generator. Every reader raises :class:`~acvstereo.errors.InputError` with a one-line
message for a missing, empty, corrupt or malformed file.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

from .errors import InputError

__all__ = [
    "read_pfm",
    "write_pfm",
    "read_kitti_disparity",
    "write_kitti_disparity",
    "read_disparity",
    "write_disparity",
    "read_mask",
    "read_kitti_foreground",
    "read_middlebury_calib",
    "read_kitti_calib",
    "read_image",
    "to_float_rgb",
    "write_png_uint16",
    "write_png_rgb",
    "DISPARITY_EXTENSIONS",
]

PathLike = str | os.PathLike
DISPARITY_EXTENSIONS = (".pfm", ".png", ".npy")
KITTI_DISPARITY_SCALE = 256.0
_UINT16_MAX = np.iinfo(np.uint16).max


# ----------------------------------------------------------------------------- files

def _existing_file(path: PathLike, what: str) -> Path:
    """Return ``path`` as a Path after checking it is a non-empty regular file."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{what} path is a directory, expected a file: {path}")
    if not path.is_file():
        raise InputError(f"{what} not found: {path}")
    if path.stat().st_size == 0:
        raise InputError(f"{what} is an empty file: {path}")
    return path


def _open_image(path: PathLike, what: str) -> Image.Image:
    """Decode an image file fully with PIL, turning decoder failures into InputError."""
    path = _existing_file(path, what)
    try:
        with Image.open(path) as image:
            image.load()
            return image
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise InputError(f"cannot decode {what} {path}: {exc}") from None


# ----------------------------------------------------------------------------- PFM

def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file into float32 ``H×W`` ("Pf") or ``H×W×3`` ("PF"), top row first.

    The byte order comes from the sign of the scale (negative: little-endian); PFM stores rows
    bottom-up, so they are flipped. The scale's magnitude is ignored, as in the reference reader.
    """
    path = _existing_file(path, "PFM file")
    data = path.read_bytes()
    channels, width, height, scale, offset = _parse_pfm_header(data, path)
    count = width * height * channels
    if len(data) - offset < 4 * count:
        raise InputError(f"truncated PFM {path}: header says {width}x{height}x{channels} floats "
                         f"({4 * count} bytes), found {len(data) - offset} bytes of data")
    dtype = np.dtype("<f4" if scale < 0 else ">f4")
    values = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
    shape = (height, width) if channels == 1 else (height, width, 3)
    return np.ascontiguousarray(values.reshape(shape)[::-1], dtype=np.float32)


def _parse_pfm_header(data: bytes, path: Path) -> tuple[int, int, int, float, int]:
    """Return (channels, width, height, scale, data offset) of a PFM byte string."""
    match = re.match(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+(\S+)(\r\n|\s)", data[:256])
    if match is None:
        raise InputError(f"malformed PFM header in {path}: expected 'Pf' or 'PF', width, height, scale")
    try:
        scale = float(match.group(4))
    except ValueError:
        raise InputError(f"malformed PFM header in {path}: scale {match.group(4)!r} is not a number") from None
    width, height = int(match.group(2)), int(match.group(3))
    if width == 0 or height == 0 or scale == 0 or not np.isfinite(scale):
        raise InputError(f"malformed PFM header in {path}: size {width}x{height}, scale {scale} "
                         "(need a positive size and a non-zero scale)")
    channels = 3 if match.group(1) == b"PF" else 1
    return channels, width, height, scale, match.end()


def write_pfm(path: PathLike, array: np.ndarray) -> None:
    """Write a float ``H×W`` (as "Pf") or ``H×W×3`` (as "PF") array as a little-endian PFM file."""
    array = np.asarray(array)
    if array.ndim == 2:
        identifier = "Pf"
    elif array.ndim == 3 and array.shape[2] == 3:
        identifier = "PF"
    else:
        raise InputError(f"PFM holds H×W or H×W×3 arrays, got shape {tuple(array.shape)}")
    height, width = array.shape[:2]
    header = f"{identifier}\n{width} {height}\n-1.0\n".encode("ascii")
    body = np.ascontiguousarray(array[::-1], dtype="<f4").tobytes()
    Path(path).write_bytes(header + body)


# ----------------------------------------------------------------------------- disparity

def read_kitti_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI disparity PNG (uint16, value / 256, 0 = no ground truth) as (disparity, valid)."""
    raw = _single_channel_uint16(_open_image(path, "KITTI disparity PNG"), path)
    valid = raw > 0
    return raw.astype(np.float32) / KITTI_DISPARITY_SCALE, valid


def _single_channel_uint16(image: Image.Image, path: PathLike) -> np.ndarray:
    if image.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise InputError(f"{path} is a {image.mode} image; a KITTI disparity map is a 16-bit "
                         "single-channel PNG")
    raw = np.asarray(image)
    if raw.min() < 0 or raw.max() > _UINT16_MAX:
        raise InputError(f"{path} has values outside the 16-bit range")
    return raw.astype(np.uint16)


def write_kitti_disparity(path: PathLike, disparity: np.ndarray) -> None:
    """Write disparity as a KITTI uint16 PNG: ×256, rounded, clipped; NaN/inf/≤0 become 0 (invalid)."""
    disparity = _as_2d(disparity, "disparity")
    scaled = np.where(np.isfinite(disparity) & (disparity > 0), disparity * KITTI_DISPARITY_SCALE, 0.0)
    write_png_uint16(path, np.clip(np.rint(scaled), 0, _UINT16_MAX).astype(np.uint16))


def read_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a disparity map by extension as (float32 H×W disparity, bool H×W valid).

    ``.pfm`` (Scene Flow, Middlebury, ETH3D; inf and NaN mark missing ground truth, set to 0),
    ``.png`` (KITTI uint16 / 256, 0 = invalid) or ``.npy`` (float array; non-finite = invalid).
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".png":
        return read_kitti_disparity(path)
    if suffix == ".pfm":
        disparity = read_pfm(path)
    elif suffix == ".npy":
        disparity = _load_npy(path)
    else:
        raise InputError(f"unsupported disparity file {path}: expected one of {', '.join(DISPARITY_EXTENSIONS)}")
    disparity = _as_2d(disparity, f"disparity in {path}").astype(np.float32)
    valid = np.isfinite(disparity)
    disparity[~valid] = 0.0
    return disparity, valid


def _load_npy(path: PathLike) -> np.ndarray:
    path = _existing_file(path, "disparity .npy file")
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise InputError(f"cannot read {path} as a numpy array: {exc}") from None


def _as_2d(array: np.ndarray, what: str) -> np.ndarray:
    array = np.asarray(array)
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[..., 0]
    if array.ndim != 2 or not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
        raise InputError(f"{what} must be a numeric H×W array, got shape {tuple(array.shape)} "
                         f"dtype {array.dtype}")
    return array


def write_disparity(path: PathLike, disparity: np.ndarray) -> None:
    """Write an H×W disparity map in the format named by the extension (.pfm, .png KITTI, .npy)."""
    suffix = Path(path).suffix.lower()
    disparity = _as_2d(disparity, "disparity").astype(np.float32)
    if suffix == ".pfm":
        write_pfm(path, disparity)
    elif suffix == ".png":
        write_kitti_disparity(path, disparity)
    elif suffix == ".npy":
        np.save(path, disparity, allow_pickle=False)
    else:
        raise InputError(f"unsupported disparity file {path}: expected one of {', '.join(DISPARITY_EXTENSIONS)}")


# ----------------------------------------------------------------------------- masks

def read_mask(path: PathLike) -> np.ndarray:
    """Read a Middlebury/ETH3D ``mask0nocc.png`` as bool H×W: True where the value is 255.

    (128 marks occluded pixels and 0 pixels without ground truth.)
    """
    return np.asarray(_open_image(path, "mask").convert("L")) == 255


def read_kitti_foreground(path: PathLike) -> np.ndarray:
    """Read a KITTI 2015 ``obj_map`` PNG as bool H×W foreground (object id > 0) for D1-fg/bg."""
    return np.asarray(_open_image(path, "KITTI object map")) > 0


# ----------------------------------------------------------------------------- calibration

def read_middlebury_calib(path: PathLike) -> dict[str, Any]:
    """Parse a Middlebury/MiddEval3 ``calib.txt`` (``key=value`` lines).

    Returns every key (``cam0``/``cam1`` as 3×3 arrays, integers as int, others float) plus
    ``focal``, ``cx``, ``cy`` taken from ``cam0``. ``baseline`` is in millimetres and depth is
    ``baseline * focal / (disparity + doffs)``.
    """
    path = _existing_file(path, "Middlebury calib file")
    calib: dict[str, Any] = {}
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        if not line.strip():
            continue
        key, sep, value = line.partition("=")
        if not sep:
            raise InputError(f"{path} line {number}: expected key=value, got {line.strip()!r}")
        calib[key.strip()] = _parse_calib_value(value.strip(), path, number)
    if not isinstance(calib.get("cam0"), np.ndarray) or calib["cam0"].shape != (3, 3):
        raise InputError(f"{path} has no 3×3 cam0 matrix")
    calib.update(focal=float(calib["cam0"][0, 0]), cx=float(calib["cam0"][0, 2]), cy=float(calib["cam0"][1, 2]))
    return calib


def _parse_calib_value(text: str, path: Path, number: int) -> Any:
    try:
        if text.startswith("["):
            rows = [row.split() for row in text.strip("[]").split(";")]
            return np.array(rows, dtype=np.float64)
        number_value = float(text)
    except ValueError:
        raise InputError(f"{path} line {number}: cannot parse value {text!r}") from None
    return int(number_value) if re.fullmatch(r"[+-]?\d+", text) else number_value


def read_kitti_calib(path: PathLike) -> dict[str, Any]:
    """Parse a KITTI calibration file for the rectified colour cameras 2 (left) and 3 (right).

    Accepts the stereo 2015 ``calib_cam_to_cam.txt`` (``P_rect_02``/``P_rect_03``) and the
    object / odometry / stereo 2012 style (``P2``/``P3``). Returns ``P2`` and ``P3`` (3×4 arrays),
    ``focal``, ``cx``, ``cy`` (pixels) and ``baseline`` (metres, from the projection matrices'
    translations), so depth = ``focal * baseline / disparity``.
    """
    path = _existing_file(path, "KITTI calib file")
    entries: dict[str, np.ndarray] = {}
    for line in path.read_text(errors="replace").splitlines():
        key, sep, value = line.partition(":")
        try:
            entries[key.strip()] = np.array(value.split(), dtype=np.float64)
        except ValueError:
            continue  # non-numeric entries such as calib_time
    projections = [_kitti_projection(entries, names, path) for names in (("P_rect_02", "P2"), ("P_rect_03", "P3"))]
    left, right = projections
    focal = float(left[0, 0])
    baseline = (left[0, 3] - right[0, 3]) / focal
    if not baseline > 0:
        raise InputError(f"{path}: camera 3 is not to the right of camera 2 (baseline {baseline:.4f} m)")
    return {"P2": left, "P3": right, "focal": focal, "cx": float(left[0, 2]), "cy": float(left[1, 2]),
            "baseline": float(baseline)}


def _kitti_projection(entries: dict[str, np.ndarray], names: tuple[str, ...], path: Path) -> np.ndarray:
    for name in names:
        if name in entries and entries[name].size == 12:
            return entries[name].reshape(3, 4)
    raise InputError(f"{path} has no 3×4 projection matrix named {' or '.join(names)}")


# ----------------------------------------------------------------------------- images

def read_image(source: PathLike | np.ndarray) -> np.ndarray:
    """Load an image file (decoded with PIL) or check an array, as an ``H×W×3`` array.

    8-bit sources give uint8 (files go through PIL ``convert('RGB')``, as in the reference code:
    grayscale/IR is replicated to three channels, alpha and palettes resolved). 16-bit and float
    sources give float32 in [0, 1]. Arrays may be H×W, H×W×1, H×W×3 or H×W×4 (alpha dropped) of
    dtype uint8, uint16 or float (values in [0, 1], finite).
    """
    if isinstance(source, np.ndarray):
        return _check_image_array(source)
    if not isinstance(source, (str, os.PathLike)):
        raise InputError(f"an image must be a file path or a numpy array, got {type(source).__name__}")
    image = _open_image(source, "image")
    if image.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        return _check_image_array(_high_precision_pixels(image, source))
    return np.asarray(image.convert("RGB"))


def _high_precision_pixels(image: Image.Image, path: PathLike) -> np.ndarray:
    pixels = np.asarray(image)
    if image.mode == "F":
        return pixels.astype(np.float32)
    if pixels.min() < 0 or pixels.max() > _UINT16_MAX:
        raise InputError(f"image {path} has integer values outside the 16-bit range")
    return pixels.astype(np.uint16)


def _check_image_array(array: np.ndarray) -> np.ndarray:
    """Validate an image array and return it as H×W×3 (uint8 kept, other dtypes float32 [0, 1])."""
    shape = tuple(array.shape)
    if array.ndim == 2:
        array = array[..., None]
    if array.ndim != 3 or array.shape[2] not in (1, 3, 4) or 0 in array.shape:
        raise InputError(f"an image array must be H×W, H×W×3 or H×W×4 (channels last), got shape {shape}")
    array = array[..., :3] if array.shape[2] == 4 else array
    if array.shape[2] == 1:
        array = np.repeat(array, 3, axis=2)
    if array.dtype == np.uint8:
        return np.ascontiguousarray(array)
    if array.dtype == np.uint16:
        return array.astype(np.float32) / _UINT16_MAX
    if np.issubdtype(array.dtype, np.floating):
        return _check_float_range(array.astype(np.float32))
    raise InputError(f"an image array must be uint8, uint16 or float, got dtype {array.dtype}")


def _check_float_range(array: np.ndarray) -> np.ndarray:
    if not np.isfinite(array).all():
        raise InputError("the image array contains NaN or inf values")
    low, high = float(array.min()), float(array.max())
    if low < -1e-3 or high > 1 + 1e-3:
        raise InputError(f"a float image must have values in [0, 1], got range [{low:.4g}, {high:.4g}] "
                         "(divide 8-bit values by 255)")
    return np.clip(array, 0.0, 1.0)


def to_float_rgb(source: PathLike | np.ndarray) -> np.ndarray:
    """Load or check an image (see :func:`read_image`) as float32 ``H×W×3`` in [0, 1]."""
    image = read_image(source)
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    return image


def write_png_uint16(path: PathLike, array: np.ndarray) -> None:
    """Write a uint16 H×W array as a 16-bit grayscale PNG."""
    array = np.asarray(array)
    if array.ndim != 2 or array.dtype != np.uint16:
        raise InputError(f"a 16-bit PNG needs a uint16 H×W array, got shape {tuple(array.shape)} dtype {array.dtype}")
    Image.fromarray(array).save(path, format="PNG")


def write_png_rgb(path: PathLike, array: np.ndarray) -> None:
    """Write an image array (any form :func:`read_image` accepts) as an 8-bit RGB PNG."""
    image = read_image(np.asarray(array))
    if image.dtype != np.uint8:
        image = np.rint(image * 255.0).astype(np.uint8)
    Image.fromarray(image).save(path, format="PNG")
