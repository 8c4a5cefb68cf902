"""What one request to ``acvstereo serve`` computes, free of Gradio so that it can be tested directly.

A request reads its files with ``acvstereo.io`` (grayscale, 16-bit and RGBA images are taken as the CLI
takes them), matches with a cached :class:`~acvstereo.predict.StereoMatcher` and writes its outputs with
``acvstereo.outputs``, as ``acvstereo predict`` does, into a folder of its own, so that concurrent
requests never share a file.
"""
from __future__ import annotations

import math
import re
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..checkpoint import CheckpointError
from ..errors import InputError
from ..geometry import write_ply
from ..io import read_disparity, read_image, write_png_rgb
from ..metrics import DemoScores, score
from ..outputs import Camera, prediction_points, resolve_camera, write_outputs
from ..pairs import split_side_by_side
from ..predict import DEFAULT_MODEL, Prediction, StereoMatcher
from ..visualize import disparity_range, error_map

__all__ = ["Budget", "MatcherPool", "MatchRequest", "MatchResult", "run_request", "RESULT_SUFFIXES",
           "DOWNLOAD_SUFFIXES", "VIEW_SUFFIX", "view_points"]

# What a request writes (the suffixes of `acvstereo predict`'s outputs) and which of them are offered
# as downloads: disparity as PFM and KITTI 16-bit PNG, and the point cloud.
RESULT_SUFFIXES = (".pfm", ".png", "_color.png", "_confidence.png", ".ply")
DOWNLOAD_SUFFIXES = (".pfm", ".png", ".ply")
# The 3D viewer's copy of the point cloud (y up, as the viewer shows it).
VIEW_SUFFIX = "_view.ply"
VIEW_DEPTH_PERCENTILE = 98.0
# Beyond the matching budget times this, an image is refused before it is decoded, downscale or not.
DECODE_FACTOR = 16
# The largest scale *enlarge* lets ``scale="auto"`` choose (docs/predict.md: 1.5 was better than 1 in
# every domain with the bundled weights, 2 worse than 1.5 on KITTI).
ENLARGE_LIMIT = 1.5


@dataclass(frozen=True)
class Budget:
    """How large each image of a pair may be matched, in pixels.

    A larger pair is refused, or, when the request asks for it, matched downscaled to fit (the
    disparity still comes back at the input's size, in input pixels). Images above
    ``DECODE_FACTOR`` times the budget are refused before they are decoded.
    """

    max_pixels: int

    def describe(self) -> str:
        """The limits in words, for the page."""
        return (f"{self.max_pixels / 1e6:.2f} MP per image (about {_side(self.max_pixels)} px); larger pairs "
                f"are refused unless *downscale* is ticked; images above "
                f"{self.max_pixels * DECODE_FACTOR / 1e6:.0f} MP are always refused")

    def check_decodable(self, width: int, height: int, name: str) -> None:
        """Refuse an image too large to decode at all."""
        if width * height > self.max_pixels * DECODE_FACTOR:
            raise InputError(f"{name} is {width}x{height} px, too large for this server "
                             f"(at most {self.max_pixels * DECODE_FACTOR / 1e6:.0f} MP)")

    def scale_for(self, height: int, width: int, downscale: bool) -> float:
        """The matching scale of an ``height × width`` pair: 1, or the downscale that fits the budget."""
        pixels = height * width
        if pixels <= self.max_pixels:
            return 1.0
        if not downscale:
            raise InputError(f"the images are {width}x{height} px ({pixels / 1e6:.2f} MP), above this server's "
                             f"limit of {self.max_pixels / 1e6:.2f} MP per image: tick 'downscale' or send "
                             f"smaller images")
        return math.sqrt(self.max_pixels / pixels)

    def largest_enlargement(self, height: int, width: int) -> float:
        """The largest scale, at most ``ENLARGE_LIMIT`` and in hundredths, at which an ``height × width``
        pair still fits the budget (1 for a pair that fills it)."""
        fitting = math.floor(100 * math.sqrt(self.max_pixels / (height * width)) + 1e-9) / 100
        return max(1.0, min(ENLARGE_LIMIT, fitting))


def _side(pixels: int) -> str:
    """A 4:3 frame of ``pixels`` pixels, as ``W×H``."""
    height = math.sqrt(pixels * 3 / 4)
    return f"{round(height * 4 / 3)}×{round(height)}"


class MatcherPool:
    """Loaded :class:`StereoMatcher` s by (model, checkpoint, precision); the ``size`` most recently used
    are kept, so switching models does not reload every time and does not pile up memory."""

    def __init__(self, device: str = "cpu", size: int = 2):
        self.device = device
        self.size = size
        self._matchers: OrderedDict[tuple, StereoMatcher] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, model: str, checkpoint: str | None, precision: str) -> StereoMatcher:
        """The matcher for these weights, loaded on first use (errors as ``StereoMatcher`` raises them)."""
        key = (model, checkpoint, precision)
        with self._lock:
            if key not in self._matchers:
                self._matchers[key] = StereoMatcher(model, checkpoint=checkpoint, device=self.device,
                                                    precision=precision)
                while len(self._matchers) > self.size:
                    self._matchers.popitem(last=False)
            self._matchers.move_to_end(key)
            return self._matchers[key]


@dataclass(frozen=True)
class MatchRequest:
    """One request: file paths of the uploads (their names are the names the user gave them) and options.

    With ``side_by_side`` the left image holds both views and ``right`` must be empty. ``checkpoint``
    None means the model's bundled weights. ``enlarge`` lets a pair within the size limit be matched
    enlarged (``scale="auto"`` up to ``ENLARGE_LIMIT``, within the limit) for finer detail.
    ``calib``, ``focal`` and ``baseline`` give the camera of
    the point cloud as ``acvstereo predict --calib/--focal/--baseline`` do.
    """

    left: str | None
    right: str | None
    side_by_side: bool = False
    model: str = DEFAULT_MODEL
    checkpoint: str | None = None
    precision: str = "fp32"
    downscale: bool = False
    enlarge: bool = False
    ground_truth: str | None = None
    calib: str | None = None
    focal: float | None = None
    baseline: float | None = None


@dataclass
class MatchResult:
    """The outputs of one request: the prediction, the files written (by suffix), the colour range of
    the disparity picture, the matching time and scale, how the camera was chosen and, with a ground
    truth, its scores and error picture."""

    prediction: Prediction
    files: dict[str, Path]
    value_range: tuple[float, float]
    seconds: float
    scale: float
    camera_note: str
    scores: DemoScores | None = None
    error_map: Path | None = None
    scale_note: str = ""  # why the pair was matched at another scale than 1, for the page


def _friendly(exc: Exception, path: str | None) -> InputError:
    """``exc`` as an InputError naming the upload ``path`` by the name the user gave it, not its server path."""
    return InputError(str(exc) if path is None else str(exc).replace(str(path), Path(path).name))


def _image_size(path: str, side: str) -> tuple[int, int]:
    """``(width, height)`` from the file's header; ``(0, 0)`` when PIL cannot open it (``read_image``
    then says what is wrong with it)."""
    try:
        with Image.open(path) as image:
            return image.size
    except Image.DecompressionBombError:
        raise InputError(f"the {side} image is too large to decode") from None
    except (UnidentifiedImageError, OSError, ValueError):
        return 0, 0


def _read_upload(path: str, side: str, budget: Budget) -> np.ndarray:
    """An uploaded image as ``io.read_image`` gives it, refusing one too large to decode."""
    budget.check_decodable(*_image_size(path, side), f"the {side} image")
    try:
        return read_image(path)
    except InputError as exc:
        raise _friendly(InputError(f"{side} image: {exc}"), path) from None


def read_pair(request: MatchRequest, budget: Budget) -> tuple[np.ndarray, np.ndarray]:
    """The request's left and right images (split from one side-by-side image if asked)."""
    if request.side_by_side:
        if request.left is None:
            raise InputError("give the side-by-side image as the left image")
        if request.right is not None:
            raise InputError("with 'split', give only the side-by-side image (as the left image)")
        return split_side_by_side(_read_upload(request.left, "side-by-side", budget))
    missing = [side for side in ("left", "right") if getattr(request, side) is None]
    if missing:
        raise InputError(f"give the {' and the '.join(missing)} image{'s' if len(missing) > 1 else ''}")
    return _read_upload(request.left, "left", budget), _read_upload(request.right, "right", budget)


def request_camera(request: MatchRequest, shape: tuple[int, int]) -> tuple[Camera, str]:
    """The point cloud's camera, and a line on where it came from.

    Without any camera input the cloud still shows the scene's shape: focal = image width, baseline 1.
    """
    if request.calib is None and request.focal is None and request.baseline is None:
        return Camera(float(shape[1]), 1.0), "no camera given: focal = image width, baseline = 1 (shape only, no unit)"
    try:
        camera = resolve_camera(request.calib, request.focal, request.baseline)
    except InputError as exc:
        raise _friendly(exc, request.calib) from None
    return camera, f"camera: focal {camera.focal:g} px, baseline {camera.baseline:g}, doffs {camera.doffs:g}"


def read_ground_truth(path: str, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """An uploaded ground-truth disparity (PFM, KITTI PNG or npy) and its valid mask, of the pair's size."""
    try:
        truth, valid = read_disparity(path)
    except InputError as exc:
        raise _friendly(exc, path) from None
    if truth.shape != tuple(shape):
        raise InputError(f"the ground truth {Path(path).name} is {truth.shape[1]}x{truth.shape[0]} px, "
                         f"the images {shape[1]}x{shape[0]}")
    return truth, valid


def _pair_name(request: MatchRequest) -> str:
    """A safe file stem for the outputs, from the left upload's name."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", Path(request.left or "pair").stem).strip("._")
    return stem or "pair"


def _matcher(pool: MatcherPool, request: MatchRequest) -> StereoMatcher:
    try:
        return pool.get(request.model, request.checkpoint, request.precision)
    except CheckpointError as exc:
        raise _friendly(exc, request.checkpoint) from None


def _write_files(prediction: Prediction, stem: Path, camera: Camera) -> dict[str, Path]:
    """``acvstereo predict``'s outputs of ``prediction`` and the viewer's point cloud, by suffix."""
    files = write_outputs(prediction, stem, RESULT_SUFFIXES, camera)
    files[VIEW_SUFFIX] = stem.with_name(stem.name + VIEW_SUFFIX)
    write_ply(files[VIEW_SUFFIX], view_points(prediction_points(prediction, camera)))
    return files


def view_points(points: np.ndarray) -> np.ndarray:
    """The 3D viewer's copy of camera-frame points: the nearest ``VIEW_DEPTH_PERCENTILE`` % of them,
    with y up (image rows point down), the way the viewer's camera expects them.

    The viewer frames every point it is given, and a few disparities near zero (sky, a mismatch) lie
    hundreds of times farther than the scene, which would shrink it to a speck; the PLY download keeps
    every point.
    """
    if len(points):
        points = points[points[:, 2] <= np.percentile(points[:, 2], VIEW_DEPTH_PERCENTILE)]
    upright = points.copy()
    upright[:, 1] *= -1
    return upright


def _scale_note(scale: float, enlargement: float) -> str:
    """Why a pair was matched at ``scale`` (``enlargement`` > 1: *enlarge* let auto choose it)."""
    if scale == 1.0:
        return ""
    if scale > 1.0:
        return f"enlarged ×{scale:.2f} before matching (finer detail); disparity returned at the input's size"
    reason = "for the disparity range" if enlargement > 1.0 else "to fit the size limit"
    return f"downscaled ×{scale:.3f} {reason}; disparity returned at full size"


def run_request(request: MatchRequest, pool: MatcherPool, budget: Budget, folder: Path) -> MatchResult:
    """Check, match and write one request into ``folder``. Every bad input is an ``InputError``, raised
    before the network runs."""
    left, right = read_pair(request, budget)
    shape = left.shape[:2]
    scale = budget.scale_for(*shape, request.downscale)
    camera, camera_note = request_camera(request, shape)
    truth = read_ground_truth(request.ground_truth, shape) if request.ground_truth else None
    matcher = _matcher(pool, request)
    enlargement = budget.largest_enlargement(*shape) if request.enlarge and scale == 1.0 else 1.0
    start = time.perf_counter()
    if enlargement > 1.0:
        prediction = matcher.predict(left, right, scale="auto", max_scale=enlargement)
    else:
        prediction = matcher.predict(left, right, scale=scale)
    seconds = time.perf_counter() - start
    stem = folder / _pair_name(request)
    result = MatchResult(prediction, _write_files(prediction, stem, camera), disparity_range(prediction.disparity),
                         seconds, prediction.scale, camera_note, scale_note=_scale_note(prediction.scale, enlargement))
    if truth is not None:
        result.scores = score(prediction.disparity, np.where(truth[1], truth[0], np.nan), seconds)
        result.error_map = stem.with_name(stem.name + "_error.png")
        write_png_rgb(result.error_map, error_map(prediction.disparity, *truth))
    return result
