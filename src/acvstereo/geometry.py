"""Stereo geometry: disparity to depth, back-projection to a point cloud, and a PLY writer.

Conventions: a disparity ``d <= 0`` (or non-finite) is invalid; invalid pixels get depth 0 and are
dropped from point clouds. Depth is ``focal * baseline / (d + doffs)`` in the unit of ``baseline``
(``doffs`` is Middlebury's x-offset of the principal points, 0 for rectified KITTI images).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["disparity_to_depth", "intrinsics_matrix", "point_cloud", "write_ply", "read_ply"]


def _as_disparity(disparity: np.ndarray) -> np.ndarray:
    disparity = np.asarray(disparity, dtype=np.float32)
    if disparity.ndim != 2:
        raise InputError(f"disparity must be a 2-D H×W array, got shape {disparity.shape}")
    return disparity


def _valid(disparity: np.ndarray, doffs: float) -> np.ndarray:
    return np.isfinite(disparity) & (disparity > 0) & (disparity + doffs > 0)


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"{name} must be a positive number, got {value}")
    return value


def disparity_to_depth(
    disparity: np.ndarray, focal_px: float, baseline: float, doffs: float = 0.0
) -> np.ndarray:
    """Depth ``focal_px * baseline / (disparity + doffs)`` (float32 H×W); 0 where disparity is invalid."""
    disparity = _as_disparity(disparity)
    focal_px = _check_positive("focal length", focal_px)
    baseline = _check_positive("baseline", baseline)
    valid = _valid(disparity, doffs)
    depth = np.zeros_like(disparity)
    depth[valid] = focal_px * baseline / (disparity[valid] + doffs)
    return depth


def intrinsics_matrix(focal_px: float, cx: float, cy: float, focal_y_px: float | None = None) -> np.ndarray:
    """The 3×3 pinhole camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (fy defaults to fx)."""
    fy = focal_px if focal_y_px is None else focal_y_px
    return np.array([[focal_px, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def point_cloud(
    disparity: np.ndarray,
    K: np.ndarray,
    baseline: float,
    colors: np.ndarray | None = None,
    doffs: float = 0.0,
) -> np.ndarray:
    """Back-project the valid pixels of the left view: N×3 ``(X, Y, Z)``, or N×6 with ``colors``.

    ``K`` is the left camera matrix (its ``fx`` is the focal length of the disparity); ``colors`` is
    the left image (H×W×3, uint8 or float in [0, 1]) whose RGB, in 0..255, fills columns 3-5.
    Points are in row-major pixel order, in the unit of ``baseline``.
    """
    disparity = _as_disparity(disparity)
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise InputError(f"camera matrix K must be 3×3, got shape {K.shape}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    depth = disparity_to_depth(disparity, fx, baseline, doffs)
    rows, cols = np.nonzero(_valid(disparity, doffs))
    z = depth[rows, cols].astype(np.float64)
    xyz = np.stack([(cols - cx) * z / fx, (rows - cy) * z / _check_positive("focal length fy", fy), z], 1)
    if colors is None:
        return xyz.astype(np.float32)
    return np.concatenate([xyz, _color_values(colors, disparity.shape)[rows, cols]], 1).astype(np.float32)


def _color_values(colors: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    colors = np.asarray(colors)
    if colors.shape[:2] != shape or colors.ndim != 3 or colors.shape[2] != 3:
        raise InputError(f"colors must be an H×W×3 image of the disparity's size {shape}, got {colors.shape}")
    if colors.dtype == np.uint8:
        return colors.astype(np.float64)
    return np.clip(colors.astype(np.float64), 0.0, 1.0) * 255.0


def write_ply(path: str | os.PathLike, points: np.ndarray, *, overwrite: bool = False) -> Path:
    """Write an N×3 (xyz) or N×6 (xyz + rgb 0..255) point array as a binary little-endian PLY file.

    Refuses to replace an existing file unless ``overwrite``; writes to a temporary file first.
    """
    path = Path(path)
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] not in (3, 6):
        raise InputError(f"points must be N×3 or N×6, got shape {points.shape}")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists (pass overwrite=True / --overwrite to replace it)")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if points.shape[1] == 6:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    body = np.empty(len(points), dtype=fields)
    for i, (name, dtype) in enumerate(fields):
        column = points[:, i]
        body[name] = np.clip(np.rint(column), 0, 255) if dtype == "u1" else column
    ply_types = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}"]
    header += [f"property {ply_types[dtype]} {name}" for name, dtype in fields] + ["end_header"]
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as handle:
        handle.write(("\n".join(header) + "\n").encode("ascii"))
        handle.write(body.tobytes())
    os.replace(tmp, path)
    return path


def read_ply(path: str | os.PathLike) -> np.ndarray:
    """Read a PLY file written by :func:`write_ply` back into an N×3 / N×6 float32 array."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise InputError(f"{path} is not a PLY file")
    header = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise InputError(f"{path}: only binary little-endian PLY files are supported")
    count = int(next(line.split()[2] for line in header if line.startswith("element vertex")))
    types = {"float": "<f4", "uchar": "u1"}
    properties = [line.split()[1:3] for line in header if line.startswith("property")]
    dtype = [(name, types[kind]) for kind, name in properties]
    body = np.frombuffer(data, dtype=dtype, count=count, offset=end + len(b"end_header\n"))
    return np.stack([body[name].astype(np.float32) for _, name in properties], 1)
