"""Inference for people: ``StereoMatcher`` turns stereo images of any size and type into predictions.

Input handling (the single place for it): files, PIL images, numpy arrays and tensors are converted by
``acvstereo.io`` to float RGB in [0, 1] (grayscale/IR replicated, 16-bit scaled, alpha dropped), then
ImageNet-normalised. The pair is padded to the model's ``input_multiple`` on the **top and right with
zeros after normalisation** — the padding of the authors' KITTI test script, i.e. what the released
KITTI checkpoints were evaluated with; a zero (mean-colour) border is featureless in both views, so it
adds no false matches, and rows/columns added at the top/right are cropped off the output exactly.

The network's disparities end at ``max_disp`` (192 px) in the pixels it matches: a pair whose result
crowds the top of that range warns (:func:`range_warning` states the rule), and ``scale="auto"``
matches each pair at the largest scale whose disparities fit (:func:`fitting_scale`).
"""
from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from .checkpoint import bundled_checkpoint, resolve_checkpoint
from .disparity_range import (AUTO_PERCENTILE, DisparityRangeWarning, expected_disparity, fitting_scale, probe_scale,
                              range_warning)
from .errors import AcvStereoError, InputError
from .geometry import disparity_to_depth, intrinsics_matrix, point_cloud
from .precision import PRECISIONS, autocast, prepare_model, resolve_precision
from .registry import create_model, model_entry
from .visualize import colorize

__all__ = ["StereoMatcher", "Prediction", "DisparityRangeWarning", "bundled_checkpoint", "normalized_input",
           "resized_images", "resized_disparity", "scaled_size", "range_warning", "expected_disparity", "fitting_scale",
           "DEFAULT_MODEL", "IMAGENET_MEAN", "IMAGENET_STD", "MIN_SIDE"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# Below this the 1/4-resolution cost volume has fewer than 4 pixels a side: nothing left to match.
MIN_SIDE = 16
# The model whose weights ship inside the package (acvstereo/weights/): what StereoMatcher() runs.
DEFAULT_MODEL = "fast_acvnet"
BACKENDS = ("torch", "onnxruntime")


def _resolve_device(device: str | torch.device) -> torch.device:
    try:
        device = torch.device(device)
    except (RuntimeError, TypeError):
        raise InputError(f"unknown device {device!r} (use e.g. 'cpu', 'cuda', 'cuda:1', 'mps')") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device {device} requested but CUDA is not available here")
    return device


def resized_images(images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``[B,C,H,W]`` images resized to ``size`` as a pair is matched at a scale: bilinear,
    antialiased when shrinking; unchanged at their own size."""
    if tuple(images.shape[-2:]) == tuple(size):
        return images
    shrinking = size[0] < images.shape[-2]
    return F.interpolate(images, size=size, mode="bilinear", align_corners=False, antialias=shrinking)


def resized_disparity(disparity: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """A disparity map ``[..., h, w]`` matched at another size brought to ``size``: bilinear, its values
    rescaled to the pixels of the new width; unchanged at its own size."""
    if tuple(disparity.shape[-2:]) == tuple(size):
        return disparity
    flat = disparity.reshape(-1, 1, *disparity.shape[-2:])
    resized = F.interpolate(flat, size=size, mode="bilinear", align_corners=False) * (size[1] / disparity.shape[-1])
    return resized.reshape(*disparity.shape[:-2], *size)


def normalized_input(images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``[B,3,H,W]`` float RGB in [0, 1] as the model takes it: resized to ``size``
    (:func:`resized_images`) and ImageNet-normalised."""
    images = resized_images(images, size)
    mean = torch.tensor(IMAGENET_MEAN, device=images.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=images.device).view(1, 3, 1, 1)
    return (images - mean) / std


@dataclass
class Prediction:
    """The result for one stereo pair, at the input's size and in input pixels.

    ``disparity``: float32 H×W; ``confidence``: float32 H×W in [0, 1] (the model's own estimate);
    ``image``: the left image as float RGB H×W×3 in [0, 1] (colours the point cloud); ``scale``: the
    scale the pair was matched at (the one asked for, or the one ``scale="auto"`` chose).
    """

    disparity: np.ndarray
    confidence: np.ndarray
    image: np.ndarray
    scale: float = 1.0

    def depth(self, focal_px: float, baseline: float, doffs: float = 0.0) -> np.ndarray:
        """Depth in the unit of ``baseline`` (0 where the disparity is invalid); see ``geometry``."""
        return disparity_to_depth(self.disparity, focal_px, baseline, doffs)

    def point_cloud(self, K: np.ndarray, baseline: float, colors: bool = True, doffs: float = 0.0) -> np.ndarray:
        """N×6 ``(X, Y, Z, R, G, B)`` points (N×3 without ``colors``); invalid disparities dropped."""
        return point_cloud(self.disparity, K, baseline, self.image if colors else None, doffs)

    def colorize(self, vmin: float | None = None, vmax: float | None = None, cmap: str = "turbo") -> np.ndarray:
        """The disparity as an H×W×3 uint8 colour picture (see ``visualize.colorize``)."""
        return colorize(self.disparity, vmin, vmax, cmap)

    def default_intrinsics(self, focal_px: float) -> np.ndarray:
        """A camera matrix with focal ``focal_px`` and the principal point at the image centre."""
        height, width = self.disparity.shape
        return intrinsics_matrix(focal_px, (width - 1) / 2.0, (height - 1) / 2.0)


def _tensor_to_array(image: torch.Tensor) -> np.ndarray:
    """A channel-first ``[C,H,W]`` / ``[H,W]`` tensor as the channel-last array io validates."""
    array = image.detach().cpu().numpy()
    if array.ndim == 3:
        array = array[0] if array.shape[0] == 1 else array.transpose(1, 2, 0)
    return array


# PIL modes whose pixels numpy reads as an image io understands; others (palette, LA, CMYK…) -> RGB.
_PIL_ARRAY_MODES = ("L", "RGB", "RGBA", "I;16")


def _to_rgb(image: Any, side: str) -> np.ndarray:
    """Any supported single image as float32 RGB H×W×3 in [0, 1]."""
    from .io import to_float_rgb

    if isinstance(image, torch.Tensor):
        image = _tensor_to_array(image)
    elif hasattr(image, "mode") and hasattr(image, "convert"):  # PIL.Image, without importing PIL here
        image = np.asarray(image if image.mode in _PIL_ARRAY_MODES else image.convert("RGB"))
    elif not isinstance(image, (np.ndarray, str, os.PathLike)):
        raise InputError(
            f"the {side} image must be a file path, PIL image, numpy array or tensor, got {type(image).__name__}"
        )
    try:
        return to_float_rgb(image)
    except InputError as exc:
        raise InputError(f"{side} image: {exc}") from None


def _is_batch(images: Any) -> bool:
    if isinstance(images, (list, tuple)):
        return True
    return isinstance(images, (torch.Tensor, np.ndarray)) and images.ndim == 4


def _as_pairs(left: Any, right: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    if _is_batch(left) != _is_batch(right):
        raise InputError("give two single images or two batches (lists or 4-D arrays), not one of each")
    lefts, rights = (list(left), list(right)) if _is_batch(left) else ([left], [right])
    if len(lefts) != len(rights) or not lefts:
        raise InputError(f"the batches must be non-empty and equally long, got {len(lefts)} and {len(rights)}")
    pairs = [(_to_rgb(l, "left"), _to_rgb(r, "right")) for l, r in zip(lefts, rights)]
    for index, (l, r) in enumerate(pairs):
        if l.shape != r.shape:
            where = f" (pair {index})" if len(pairs) > 1 else ""
            raise InputError(
                f"left and right images differ in size{where}: {l.shape[1]}x{l.shape[0]} vs "
                f"{r.shape[1]}x{r.shape[0]} (width x height)"
            )
    return pairs


def _scale_value(scale: Any) -> float:
    """A numeric ``scale`` as a float; a clear error for anything else (``"auto"`` is handled before)."""
    try:
        value = float(scale)
    except (TypeError, ValueError):
        raise InputError(f"scale must be a positive number or 'auto', got {scale!r}") from None
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"scale must be a positive number or 'auto', got {scale!r}")
    return value


def _max_scale_value(max_scale: Any) -> float:
    """``max_scale`` as a float of at least 1; a clear error for anything else."""
    try:
        value = float(max_scale)
    except (TypeError, ValueError):
        value = math.nan
    if not np.isfinite(value) or value < 1:
        raise InputError(f"max_scale must be a number >= 1 (the largest scale 'auto' may choose), got {max_scale!r}")
    return value


def scaled_size(scale: float, height: int, width: int) -> tuple[int, int]:
    """The ``(H, W)`` a ``height`` x ``width`` image is matched at for ``scale``; a clear error for an
    image too small to match at ``scale``."""
    scaled = round(height * scale), round(width * scale)
    if min(scaled) < MIN_SIDE:
        raise InputError(
            f"image too small to match: {width}x{height} px at scale {scale:g} is "
            f"{scaled[1]}x{scaled[0]}; each side needs at least {MIN_SIDE} px"
        )
    return scaled


def _chunks(items: list, size: int) -> list[list]:
    return [items[start:start + size] for start in range(0, len(items), size)]


class StereoMatcher:
    """A ready-to-use stereo model: weights loaded, eval mode, any input size and type.

    Example::

        matcher = StereoMatcher("fast_acvnet_plus", checkpoint="generalization.ckpt")
        result = matcher.predict("left.png", "right.png")  # result.disparity: the input's H×W
    """

    def __init__(
        self,
        model: str = DEFAULT_MODEL,
        checkpoint: str | os.PathLike | None = None,
        device: str | torch.device = "cpu",
        max_disp: int = 192,
        precision: str = "fp32",
        backend: str = "torch",
        onnx_path: str | os.PathLike | None = None,
    ):
        """``precision``: ``fp32`` (exact, default), ``fp32-fast`` (fp32 in oneDNN's channels-last-3d
        layout, ~1e-5 relative from exact), ``bf16`` (autocast + channels-last-3d on CPUs with
        AMX/AVX-512-BF16 and on CUDA; ``fp32-fast`` with a warning elsewhere) or ``fp16`` (CUDA).
        ``backend="onnxruntime"`` runs the graph at ``onnx_path`` (``acvstereo export onnx``) on CPU
        instead of the PyTorch model; the checkpoint is then not read."""
        entry = model_entry(model)  # an unknown name fails before any file is read
        if precision not in PRECISIONS:
            raise InputError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
        if backend not in BACKENDS:
            raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.device = _resolve_device(device)
        self.model_name = model
        self.max_disp = int(max_disp)
        self._range_warned = False
        self.input_multiple = int(entry.input_multiple)
        self.backend = backend
        if backend == "onnxruntime":
            if onnx_path is None:
                raise InputError("backend 'onnxruntime' needs onnx_path (make one with `acvstereo export onnx`)")
            from .export import onnx_session

            self.device, self.precision, self.model = torch.device("cpu"), "fp32", None
            self._session = onnx_session(onnx_path)
        else:
            self.precision = resolve_precision(precision, self.device)
            network = create_model(model, max_disp=max_disp, checkpoint=resolve_checkpoint(model, checkpoint))
            self.model = prepare_model(network.eval().to(self.device), self.precision)

    def predict(
        self, left: Any, right: Any, scale: float | str = 1.0, batch_size: int = 4,
        calib: Mapping[str, Any] | None = None, max_scale: float = 1.0,
    ) -> Prediction | list[Prediction]:
        """Disparity and confidence for one pair (a ``Prediction``) or a batch (a list of them).

        ``left``/``right``: file paths, PIL images, numpy arrays (H×W, H×W×3, H×W×4; uint8, uint16 or
        float in [0, 1]), tensors (``[C,H,W]``/``[H,W]``, uint8 or float in [0, 1], not normalised), or
        lists / 4-D arrays (numpy ``[B,H,W,C]``, torch ``[B,C,H,W]``) of them. ``scale`` resizes the
        pair before matching (e.g. 0.5 for speed); the disparity is resized back to the input size and
        multiplied by ``1/scale``, so it is always in input pixels. Equal-size pairs of a batch run
        ``batch_size`` at a time.

        ``scale="auto"`` matches each pair at the largest scale ≤ 1 whose disparities fit the range:
        ``fitting_scale`` of the disparity that ``calib`` (a Middlebury calibration as
        ``acvstereo.io.read_middlebury_calib`` reads it) expects (``expected_disparity``), else of the
        99.5th percentile of a quick pass at about 1/4 of the size; ``Prediction.scale`` says which.
        ``max_scale`` > 1 lets ``"auto"`` enlarge pairs whose disparities leave room, up to that scale:
        finer detail for four times the pixels at 2 (docs/predict.md measures the bundled weights).
        The first result that crowds the top of the range (``range_warning``) warns, once per matcher,
        with a ``DisparityRangeWarning``.
        """
        if calib is not None and scale != "auto":
            raise InputError("calib is read by scale='auto' only")
        if max_scale != 1.0 and scale != "auto":
            raise InputError("max_scale is read by scale='auto' only")
        max_scale = _max_scale_value(max_scale)
        batch = _is_batch(left)
        pairs = _as_pairs(left, right)
        scales = self._auto_scales(pairs, calib, batch_size, max_scale) if scale == "auto" else self._scales(pairs, scale)
        groups: dict[tuple, list[int]] = {}
        for index, ((image, _), pair_scale) in enumerate(zip(pairs, scales)):
            groups.setdefault((image.shape, pair_scale), []).append(index)
        results: list[Prediction | None] = [None] * len(pairs)
        for (_, pair_scale), indices in groups.items():
            for index, prediction in zip(indices, self._run([pairs[i] for i in indices], pair_scale, batch_size)):
                results[index] = prediction
        for prediction in results:
            self._warn_if_out_of_range(prediction)
        return results if batch else results[0]

    def _scales(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]], scale: Any) -> list[float]:
        """A numeric ``scale`` for every pair, checked for all of them before the network runs."""
        value = _scale_value(scale)
        for image, _ in pairs:
            scaled_size(value, *image.shape[:2])
        return [value] * len(pairs)

    def _auto_scales(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]], calib: Mapping[str, Any] | None,
                     batch_size: int, max_scale: float) -> list[float]:
        """``scale="auto"``: every pair's scale, from ``calib`` or from a quick low-resolution pass."""
        expected = [expected_disparity(calib, image.shape[1]) if calib else None for image, _ in pairs]
        by_size: dict[tuple[int, ...], list[int]] = {}
        for index, (image, _) in enumerate(pairs):
            if expected[index] is None:
                by_size.setdefault(image.shape, []).append(index)
        for (height, width, _), indices in by_size.items():
            probes = self._run([pairs[i] for i in indices], probe_scale(height, width), batch_size)
            for index, probe in zip(indices, probes):
                valid = probe.disparity[probe.disparity > 0]
                expected[index] = float(np.percentile(valid, AUTO_PERCENTILE)) if valid.size else 0.0
        return [fitting_scale(disparity, self.max_disp, max_scale) for disparity in expected]

    def _run(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]], scale: float, batch_size: int) -> list[Prediction]:
        """Predictions for equal-size pairs matched at ``scale``, ``batch_size`` at a time."""
        scaled = scaled_size(scale, *pairs[0][0].shape[:2])
        predictions = []
        for chunk in _chunks(list(pairs), max(1, int(batch_size))):
            disparity, confidence = self._match(chunk, scaled)
            predictions += [Prediction(disparity[row], confidence[row], left, scale)
                            for row, (left, _) in enumerate(chunk)]
        return predictions

    def _warn_if_out_of_range(self, prediction: Prediction) -> None:
        if not self._range_warned and (message := range_warning(prediction, self.max_disp)):
            self._range_warned = True
            warnings.warn(message, DisparityRangeWarning, stacklevel=3)

    def _forward(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.model is None:
            from .export import run_onnx

            return run_onnx(self._session, left, right)
        with autocast(self.precision, self.device):
            disparity, confidence = self.model(left, right, return_confidence=True)
        return disparity, confidence

    def _prepare(self, images: Sequence[np.ndarray], scaled: tuple[int, int]) -> torch.Tensor:
        """Stack, resize, normalise and pad (zeros, top/right) a batch of float RGB images."""
        tensor = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).to(self.device)
        tensor = normalized_input(tensor, scaled)
        pad_top = -scaled[0] % self.input_multiple
        pad_right = -scaled[1] % self.input_multiple
        return F.pad(tensor, (0, pad_right, pad_top, 0))

    @torch.inference_mode()
    def _match(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]], scaled: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Run the network on equal-size pairs; disparity and confidence ``[B,H,W]`` at the input size."""
        left = self._prepare([l for l, _ in pairs], scaled)
        right = self._prepare([r for _, r in pairs], scaled)
        try:
            disparity, confidence = self._forward(left, right)
        except torch.OutOfMemoryError:
            raise InputError(
                f"out of memory matching {scaled[1]}x{scaled[0]} px on {self.device}: "
                f"use a smaller scale (e.g. --scale 0.5) or batch size"
            ) from None
        if not torch.isfinite(disparity).all():
            hint = " (fp16 overflowed: use precision='bf16' or 'fp32')" if self.precision == "fp16" else ""
            raise AcvStereoError(f"{self.model_name} produced non-finite disparities{hint}")
        top = left.shape[-2] - scaled[0]
        disparity, confidence = (m.float()[:, top:, : scaled[1]] for m in (disparity, confidence))
        size = pairs[0][0].shape[:2]
        if tuple(size) != scaled:
            confidence = F.interpolate(confidence[:, None], size=size, mode="bilinear", align_corners=False)[:, 0]
        return resized_disparity(disparity, size).cpu().numpy(), confidence.clamp(0, 1).cpu().numpy()
