"""The files one prediction is written as, and the camera that depth maps and point clouds need.

``acvstereo predict`` and ``acvstereo serve`` both write a pair named NAME as ``NAME<suffix>``:
``.pfm`` / ``.png`` (KITTI 16-bit, ×256) / ``.npy`` disparity, ``_color.png`` (colour-mapped disparity),
``_confidence.png`` (gray confidence) and, with a :class:`Camera`, ``_depth.pfm`` / ``_depth.npy``
(depth in the baseline's unit) and ``.ply`` (the coloured point cloud of :func:`prediction_points`).
The camera comes from a Middlebury ``calib.txt`` or KITTI calibration file, and/or a focal length
and baseline given as ``--focal`` / ``--baseline`` (:func:`resolve_camera`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from .errors import InputError
from .geometry import intrinsics_matrix, write_ply
from .io import read_kitti_calib, read_middlebury_calib, write_disparity, write_pfm, write_png_rgb
from .predict import Prediction
from .visualize import colorize

__all__ = ["Camera", "DISPARITY_SUFFIXES", "CAMERA_SUFFIXES", "positive_number", "read_calib", "resolve_camera",
           "prediction_points", "write_outputs"]

# The outputs of a prediction alone, and those that also need a camera, by file-name suffix.
DISPARITY_SUFFIXES = (".pfm", ".png", ".npy", "_color.png", "_confidence.png")
CAMERA_SUFFIXES = ("_depth.pfm", "_depth.npy", ".ply")


@dataclass(frozen=True)
class Camera:
    """What depth and point clouds need: focal (px), baseline (depth unit), principal point, doffs."""

    focal: float
    baseline: float
    cx: float | None = None
    cy: float | None = None
    doffs: float = 0.0


def positive_number(value: str | float | None, option: str, kind: Callable[[Any], float] = float) -> float | None:
    """``value`` (an option's text, or a number) as a finite positive ``kind`` (``float`` or ``int``);
    None stays None. Anything else is an :class:`InputError` naming ``option``."""
    if value is None:
        return None
    try:
        number = kind(value)
    except ValueError:
        raise InputError(f"{option} must be a {'whole ' if kind is int else ''}number, got {value!r}") from None
    if not np.isfinite(number) or number <= 0:
        raise InputError(f"{option} must be positive, got {value!r}")
    return number


def read_calib(path: str | os.PathLike) -> dict[str, Any]:
    """A Middlebury ``calib.txt`` (told by its ``cam0`` line) or else KITTI calibration file, as
    ``io.read_middlebury_calib`` / ``io.read_kitti_calib`` parse it (``focal``, ``cx``, ``cy``, …)."""
    if not Path(path).is_file():
        raise InputError(f"calibration file not found: {path}")
    text = Path(path).read_text(errors="replace")
    return read_middlebury_calib(path) if "cam0" in text else read_kitti_calib(path)


def resolve_camera(calib: str | os.PathLike | None = None, focal: str | float | None = None,
                   baseline: str | float | None = None) -> Camera:
    """The camera of ``--calib`` / ``--focal`` / ``--baseline``: ``focal`` and ``baseline`` (text or
    numbers) override the calibration file's; the principal point and doffs come from the file.

    Raises :class:`InputError` for a missing calibration file, a focal or baseline that is not a
    positive number, or a camera still without focal or baseline.
    """
    values = read_calib(calib) if calib else {}
    focal = positive_number(focal, "--focal") or values.get("focal")
    baseline = positive_number(baseline, "--baseline") or values.get("baseline")
    if focal is None or baseline is None:
        missing = " and ".join(f"--{name}" for name, value in (("focal", focal), ("baseline", baseline)) if value is None)
        raise InputError(f"--depth/--ply need the camera: give {missing}, or --calib FILE")
    return Camera(float(focal), float(baseline), values.get("cx"), values.get("cy"), float(values.get("doffs", 0.0)))


def prediction_points(prediction: Prediction, camera: Camera) -> np.ndarray:
    """The N×6 ``(X, Y, Z, R, G, B)`` point cloud of ``prediction`` seen by ``camera`` (invalid
    disparities dropped); the principal point is the image centre unless the camera has one."""
    K = prediction.default_intrinsics(camera.focal)
    if camera.cx is not None and camera.cy is not None:
        K = intrinsics_matrix(camera.focal, camera.cx, camera.cy)
    return prediction.point_cloud(K, camera.baseline, colors=True, doffs=camera.doffs)


def write_outputs(prediction: Prediction, stem: Path, suffixes: Iterable[str],
                  camera: Camera | None = None) -> dict[str, Path]:
    """Write ``prediction`` as ``stem.name + suffix`` for each of ``suffixes`` (of ``DISPARITY_SUFFIXES``
    and, with a ``camera``, ``CAMERA_SUFFIXES``), replacing existing files; the paths, by suffix.

    Raises ``ValueError`` for an unknown suffix, or a camera's output without a camera, before writing.
    """
    suffixes = list(suffixes)
    unknown = [suffix for suffix in suffixes if suffix not in DISPARITY_SUFFIXES + CAMERA_SUFFIXES]
    if unknown:
        raise ValueError(f"unknown output suffix {unknown[0]!r}: expected one of "
                         f"{', '.join(DISPARITY_SUFFIXES + CAMERA_SUFFIXES)}")
    if camera is None and any(suffix in CAMERA_SUFFIXES for suffix in suffixes):
        raise ValueError(f"{', '.join(CAMERA_SUFFIXES)} need a camera")
    writers = {
        ".pfm": lambda path: write_disparity(path, prediction.disparity),
        ".png": lambda path: write_disparity(path, prediction.disparity),
        ".npy": lambda path: write_disparity(path, prediction.disparity),
        "_color.png": lambda path: write_png_rgb(path, colorize(prediction.disparity)),
        "_confidence.png": lambda path: write_png_rgb(path, np.clip(prediction.confidence, 0.0, 1.0)),
    }
    if camera is not None:
        depth = prediction.depth(camera.focal, camera.baseline, camera.doffs)
        writers["_depth.pfm"] = lambda path: write_pfm(path, depth)
        writers["_depth.npy"] = lambda path: np.save(path, depth, allow_pickle=False)
        writers[".ply"] = lambda path: write_ply(path, prediction_points(prediction, camera), overwrite=True)
    paths = {suffix: stem.with_name(stem.name + suffix) for suffix in suffixes}
    for suffix, path in paths.items():
        writers[suffix](path)
    return paths
