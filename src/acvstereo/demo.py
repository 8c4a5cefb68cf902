"""The out-of-the-box demo: bundled weights vs OpenCV StereoSGBM on a real stereo pair with ground truth.

The pair is Middlebury 2014 "Motorcycle" as scikit-image ships it (``skimage.data.stereo_motorcycle``,
down-sampled ×4 to 741×500, disparities 7–60 px). It is never used for training or tuning the
bundled weights (their real training scenes are other Middlebury / ETH3D pairs, see
``weights/fast_acvnet.md``). Both methods are scored over every pixel with finite ground truth;
SGBM's invalid pixels are filled from the left, as sparse methods are when scored as dense ones.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
import torch

from . import metrics
from .errors import InputError
from .io import to_float_rgb, write_pfm, write_png_rgb
from .predict import DEFAULT_MODEL, StereoMatcher, normalized_input
from .visualize import colorize, colorize_confidence, error_map, side_by_side

__all__ = ["MOTORCYCLE_CALIB", "load_motorcycle", "motorcycle_inputs", "save_motorcycle_folder", "sgbm_disparity",
           "fill_from_left", "run_demo", "format_table", "json_report"]

# The down-sampled pair's camera as scikit-image documents it, in Middlebury's calib.txt format.
MOTORCYCLE_CALIB = (
    "cam0=[994.978 0 311.193; 0 994.978 254.877; 0 0 1]\n"
    "cam1=[994.978 0 342.279; 0 994.978 254.877; 0 0 1]\n"
    "doffs=31.086\nbaseline=193.001\nwidth=741\nheight=500\n"
)

OUTPUT_FILES = ("disparity.pfm", "disparity.png", "confidence.png", "error.png", "sgbm.png", "figure.png")
_MARKER = ".acvstereo-demo"


def load_motorcycle(scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left, right (uint8 H×W×3) and ground-truth disparity (float32, NaN where unknown), resized by ``scale``."""
    from skimage import data

    left, right, disparity = data.stereo_motorcycle()
    disparity = np.where(np.isfinite(disparity), disparity, np.nan).astype(np.float32)
    if scale != 1.0:
        if not 0.05 <= scale <= 1.0:
            raise InputError(f"demo scale must be in [0.05, 1], got {scale}")
        size = (round(left.shape[1] * scale), round(left.shape[0] * scale))
        left = cv2.resize(left, size, interpolation=cv2.INTER_AREA)
        right = cv2.resize(right, size, interpolation=cv2.INTER_AREA)
        disparity = cv2.resize(disparity, size, interpolation=cv2.INTER_NEAREST) * np.float32(scale)
    return left, right, disparity


def motorcycle_inputs(height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The pair resized to ``height x width`` as model inputs (ImageNet-normalised ``[1,3,H,W]``);
    ``acvstereo export onnx`` checks its graphs on it."""
    left, right, _ = load_motorcycle()
    return tuple(normalized_input(torch.from_numpy(to_float_rgb(view)).permute(2, 0, 1)[None], (height, width))
                 for view in (left, right))


def save_motorcycle_folder(root: str | Path) -> Path:
    """Write the demo pair as a ``StereoFolder`` (``left/``, ``right/``, ``disp/`` PFM) under ``root``,
    for monitoring a training run on it (evaluation only: it must never be trained on)."""
    root = Path(root)
    left, right, disparity = load_motorcycle()
    for folder, image in (("left", left), ("right", right)):
        (root / folder).mkdir(parents=True, exist_ok=True)
        write_png_rgb(root / folder / "motorcycle.png", image)
    (root / "disp").mkdir(parents=True, exist_ok=True)
    write_pfm(root / "disp" / "motorcycle.pfm", disparity)
    return root


def fill_from_left(disparity: np.ndarray, invalid: np.ndarray) -> np.ndarray:
    """Replace invalid pixels by the nearest valid value to their left (row-wise; 0 where none)."""
    columns = np.where(invalid, 0, np.arange(disparity.shape[1])[None, :])
    nearest = np.maximum.accumulate(columns, axis=1)
    filled = np.take_along_axis(disparity, nearest, axis=1)
    leading = invalid & (np.cumsum(~invalid, axis=1) == 0)
    return np.where(leading, 0.0, filled).astype(np.float32)


def sgbm_disparity(left: np.ndarray, right: np.ndarray, max_disp: int = 64, block: int = 5) -> np.ndarray:
    """OpenCV semi-global block matching (3-way), holes filled from the left; float32 px."""
    num_disp = max(16, -(-int(max_disp) // 16) * 16)
    matcher = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=num_disp, blockSize=block,
        P1=8 * 3 * block * block, P2=32 * 3 * block * block, disp12MaxDiff=1,
        uniquenessRatio=10, speckleWindowSize=100, speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    raw = matcher.compute(cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), cv2.cvtColor(right, cv2.COLOR_RGB2GRAY))
    disparity = raw.astype(np.float32) / 16.0
    return fill_from_left(disparity, raw < 0)


def _prepare_output(out_dir: Path, overwrite: bool) -> None:
    """Refuse to replace files in a folder the demo did not make, unless ``overwrite``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    existing = [name for name in OUTPUT_FILES if (out_dir / name).exists()]
    if existing and not overwrite and not (out_dir / _MARKER).exists():
        raise InputError(f"{out_dir} already has {', '.join(existing)}; pass --overwrite to replace them")
    (out_dir / _MARKER).touch()


def run_demo(
    out_dir: str | Path = "demo_out",
    model: str = DEFAULT_MODEL,
    checkpoint: str | None = None,
    scale: float = 1.0,
    precision: str = "fp32",
    overwrite: bool = False,
) -> dict[str, dict[str, float]]:
    """Run the demo, write its pictures and maps to ``out_dir`` and return the score table."""
    out_dir = Path(out_dir)
    _prepare_output(out_dir, overwrite)
    left, right, ground_truth = load_motorcycle(scale)
    matcher = StereoMatcher(model, checkpoint=checkpoint, precision=precision)
    start = time.perf_counter()
    prediction = matcher.predict(left, right)
    ours = metrics.score(prediction.disparity, ground_truth, time.perf_counter() - start)
    start = time.perf_counter()
    sgbm = sgbm_disparity(left, right, max_disp=64 * scale)
    classic = metrics.score(sgbm, ground_truth, time.perf_counter() - start)
    _write_outputs(out_dir, left, prediction.disparity, prediction.confidence, sgbm, ground_truth)
    return {"ours": asdict(ours), "sgbm": asdict(classic)}


def _write_outputs(out_dir: Path, left, disparity, confidence, sgbm, ground_truth) -> None:
    valid = np.isfinite(ground_truth)
    vmin, vmax = float(np.nanmin(ground_truth)), float(np.nanmax(ground_truth))
    write_pfm(out_dir / "disparity.pfm", disparity)
    ours_rgb = colorize(disparity, vmin, vmax)
    sgbm_rgb = colorize(sgbm, vmin, vmax)
    gt_rgb = colorize(np.nan_to_num(ground_truth), vmin, vmax)
    write_png_rgb(out_dir / "disparity.png", ours_rgb)
    write_png_rgb(out_dir / "sgbm.png", sgbm_rgb)
    write_png_rgb(out_dir / "confidence.png", colorize_confidence(confidence))
    write_png_rgb(out_dir / "error.png", error_map(disparity, np.nan_to_num(ground_truth), valid))
    figure = side_by_side(
        [left, ours_rgb, sgbm_rgb, gt_rgb],
        ["left image", "acvstereo (bundled weights)", "OpenCV StereoSGBM", "ground truth"],
        columns=2, panel_width_in=5.0,
    )
    write_png_rgb(out_dir / "figure.png", figure)


def format_table(table: dict[str, dict[str, float]]) -> str:
    """The demo's score table as aligned text."""
    lines = [f"{'method':<28}{'EPE (px)':>10}{'bad-2 (%)':>11}{'time (s)':>10}"]
    names = {"ours": "acvstereo (bundled weights)", "sgbm": "OpenCV StereoSGBM"}
    for key, row in table.items():
        lines.append(f"{names[key]:<28}{row['epe']:>10.2f}{row['bad2']:>11.2f}{row['seconds']:>10.2f}")
    return "\n".join(lines)


def json_report(table: dict[str, dict[str, float]]) -> str:
    """``--json`` layout: our ``epe``, ``bad2`` (%), ``seconds`` at the top level, the same under ``sgbm``."""
    return json.dumps({**table["ours"], "sgbm": table["sgbm"]}, indent=2)
