"""Pictures of results: colour-mapped disparity/confidence, KITTI error maps, side-by-side figures.

Every function returns an H×W×3 uint8 RGB array (write it with ``acvstereo.io``); matplotlib is used
through its object API with the Agg canvas, so nothing depends on a display or on pyplot state.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .errors import InputError

__all__ = ["colorize", "colorize_confidence", "disparity_range", "error_map", "side_by_side"]

# KITTI devkit `disp_error_image` colours: (lower, upper) of the normalised error, then RGB.
_KITTI_ERROR_COLOURS = (
    (0.0, 0.0625, (49, 54, 149)),
    (0.0625, 0.125, (69, 117, 180)),
    (0.125, 0.25, (116, 173, 209)),
    (0.25, 0.5, (171, 217, 233)),
    (0.5, 1.0, (224, 243, 248)),
    (1.0, 2.0, (254, 224, 144)),
    (2.0, 4.0, (253, 174, 97)),
    (4.0, 8.0, (244, 109, 67)),
    (8.0, 16.0, (215, 48, 39)),
    (16.0, np.inf, (165, 0, 38)),
)


def _as_map(values: np.ndarray, what: str) -> np.ndarray:
    values = np.asarray(values, dtype=np.float32)
    if values.ndim != 2:
        raise InputError(f"{what} must be a 2-D H×W array, got shape {values.shape}")
    return values


def _apply_colormap(normalised: np.ndarray, cmap: str) -> np.ndarray:
    import matplotlib

    try:
        colormap = matplotlib.colormaps[cmap]
    except KeyError:
        raise InputError(f"unknown matplotlib colour map {cmap!r}") from None
    return (colormap(np.clip(normalised, 0.0, 1.0))[..., :3] * 255.0 + 0.5).astype(np.uint8)


def _valid_disparity(disparity: np.ndarray) -> np.ndarray:
    return np.isfinite(disparity) & (disparity > 0)


def disparity_range(disparity: np.ndarray) -> tuple[float, float]:
    """The range :func:`colorize` maps by default: the minimum and the 99th percentile of the valid
    (finite, positive) disparities; ``(0, 1)`` when none is valid."""
    disparity = _as_map(disparity, "disparity")
    valid = _valid_disparity(disparity)
    if not valid.any():
        return 0.0, 1.0
    low, high = np.percentile(disparity[valid], (0, 99))
    return float(low), float(high)


def colorize(
    disparity: np.ndarray, vmin: float | None = None, vmax: float | None = None, cmap: str = "turbo"
) -> np.ndarray:
    """Colour-map a disparity (near = warm with ``turbo``); invalid pixels (<= 0 or non-finite) are black.

    ``vmin``/``vmax`` default to the minimum and the 99th percentile of the valid disparities, which keeps a
    few outliers from flattening the picture; pass both to compare maps on one scale.
    """
    disparity = _as_map(disparity, "disparity")
    valid = _valid_disparity(disparity)
    if vmin is None or vmax is None:
        low, high = disparity_range(disparity)
        vmin = low if vmin is None else vmin
        vmax = high if vmax is None else vmax
    span = max(float(vmax) - float(vmin), 1e-6)
    rgb = _apply_colormap((np.nan_to_num(disparity) - vmin) / span, cmap)
    rgb[~valid] = 0
    return rgb


def colorize_confidence(confidence: np.ndarray, cmap: str = "viridis") -> np.ndarray:
    """Colour-map a confidence in [0, 1] on a fixed 0..1 scale."""
    return _apply_colormap(np.nan_to_num(_as_map(confidence, "confidence")), cmap)


def error_map(
    disparity: np.ndarray,
    ground_truth: np.ndarray,
    valid: np.ndarray | None = None,
    abs_threshold: float = 3.0,
    rel_threshold: float = 0.05,
) -> np.ndarray:
    """KITTI-devkit error picture: blue = small, red = large error, black where there is no ground truth.

    The error is normalised as ``min(|e| / abs_threshold, |e| / gt / rel_threshold)``, so a value >= 1
    (yellow to red) is exactly a D1 outlier.
    """
    disparity = _as_map(disparity, "disparity")
    ground_truth = _as_map(ground_truth, "ground truth")
    if disparity.shape != ground_truth.shape:
        raise InputError(f"disparity {disparity.shape} and ground truth {ground_truth.shape} differ in size")
    has_truth = np.isfinite(ground_truth) & (ground_truth > 0)
    if valid is not None:
        has_truth &= np.asarray(valid, dtype=bool)
    error = np.abs(np.nan_to_num(disparity) - np.nan_to_num(ground_truth))
    with np.errstate(divide="ignore", invalid="ignore"):
        normalised = np.minimum(error / abs_threshold, error / ground_truth / rel_threshold)
    rgb = np.zeros(disparity.shape + (3,), dtype=np.uint8)
    for lower, upper, colour in _KITTI_ERROR_COLOURS:
        rgb[has_truth & (normalised >= lower) & (normalised < upper)] = colour
    return rgb


def side_by_side(
    panels: Sequence[np.ndarray], titles: Sequence[str] | None = None, columns: int | None = None,
    panel_width_in: float = 4.0,
) -> np.ndarray:
    """Arrange RGB (H×W×3) or gray (H×W) panels in a titled grid and render it to an RGB array."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not panels:
        raise InputError("side_by_side needs at least one panel")
    if titles is not None and len(titles) != len(panels):
        raise InputError(f"{len(titles)} titles for {len(panels)} panels")
    columns = columns or len(panels)
    rows = -(-len(panels) // columns)
    height, width = np.asarray(panels[0]).shape[:2]
    panel_height_in = panel_width_in * height / width
    figure = Figure(figsize=(panel_width_in * columns, (panel_height_in + 0.4) * rows), dpi=100)
    canvas = FigureCanvasAgg(figure)
    for index, panel in enumerate(panels):
        axes = figure.add_subplot(rows, columns, index + 1)
        panel = np.asarray(panel)
        axes.imshow(panel, cmap="gray" if panel.ndim == 2 else None)
        axes.set_axis_off()
        if titles is not None:
            axes.set_title(titles[index], fontsize=10)
    figure.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
