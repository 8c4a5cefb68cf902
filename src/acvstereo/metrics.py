"""Disparity error metrics of the stereo benchmarks (Scene Flow, KITTI 2012/2015, Middlebury, ETH3D).

Every metric is computed on the valid pixels ``0 < gt < max_disp`` (finite), optionally restricted
by a region mask (non-occluded pixels, KITTI foreground, ...). Inputs may be numpy arrays or torch
tensors of any device and the same shape. Units: end-point errors (``epe*``) in pixels, every rate
(``d1*``, ``thres*``, ``bad*``) in **percent** of the valid pixels, as the papers' tables print them.

Per image, a protocol function returns an :class:`ErrorTally` (a numerator and a denominator per
metric); :class:`MetricAccumulator` aggregates tallies both as the reference does (mean of the
per-image values) and pixel-weighted (sum of numerators over sum of denominators).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "DEFAULT_MAX_DISP",
    "valid_mask",
    "epe",
    "d1",
    "bad_x",
    "DemoScores",
    "score",
    "ErrorTally",
    "standard_tally",
    "kitti2012_tally",
    "kitti2015_tally",
    "eth3d_tally",
    "middlebury_tally",
    "MetricAccumulator",
]

DEFAULT_MAX_DISP = 192
# Pixel thresholds of the standard "thresN" columns (Scene Flow / generic evaluation).
STANDARD_THRESHOLDS = (1, 2, 3, 4, 5)


def _as_array(x: Any) -> np.ndarray:
    """A float64 numpy copy of an array or tensor (gradient-free, on the CPU)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _check_shapes(pred: np.ndarray, gt: np.ndarray) -> None:
    if pred.shape != gt.shape:
        raise ValueError(f"prediction shape {pred.shape} does not match ground truth shape {gt.shape}")


def valid_mask(gt: Any, max_disp: float = DEFAULT_MAX_DISP, mask: Any = None) -> np.ndarray:
    """Boolean mask of the pixels that count: finite ``0 < gt < max_disp``, and ``mask`` if given."""
    gt = _as_array(gt)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(gt) & (gt > 0) & (gt < max_disp)
    if mask is not None:
        region = np.asarray(mask.detach().cpu().numpy() if hasattr(mask, "detach") else mask)
        if region.shape != gt.shape:
            raise ValueError(f"mask shape {region.shape} does not match ground truth shape {gt.shape}")
        valid &= region.astype(bool)
    return valid


def _region_errors(pred: Any, gt: Any, mask: Any, max_disp: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Absolute errors and ground truth on the valid pixels (1-D), and the valid share of the image."""
    pred, gt = _as_array(pred), _as_array(gt)
    _check_shapes(pred, gt)
    valid = valid_mask(gt, max_disp, mask)
    return np.abs(pred[valid] - gt[valid]), gt[valid], float(valid.mean()) if valid.size else 0.0


def _d1_outliers(abs_err: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """KITTI 2015 outliers: more than 3 px *and* more than 5 % of the true disparity off."""
    return (abs_err > 3) & (abs_err > 0.05 * np.abs(gt))


def _percent(count: float, total: int) -> float:
    return 100.0 * count / total if total else math.nan


def epe(pred: Any, gt: Any, mask: Any = None, max_disp: float = DEFAULT_MAX_DISP) -> float:
    """End-point error: mean absolute disparity error in pixels (NaN when no pixel is valid)."""
    abs_err, _, _ = _region_errors(pred, gt, mask, max_disp)
    return float(abs_err.mean()) if abs_err.size else math.nan


def d1(pred: Any, gt: Any, mask: Any = None, max_disp: float = DEFAULT_MAX_DISP) -> float:
    """D1 in percent: pixels with ``|e| > 3`` and ``|e| / gt > 0.05``."""
    abs_err, gt_valid, _ = _region_errors(pred, gt, mask, max_disp)
    return _percent(_d1_outliers(abs_err, gt_valid).sum(), abs_err.size)


def bad_x(
    pred: Any, gt: Any, threshold: float, mask: Any = None, max_disp: float = DEFAULT_MAX_DISP
) -> float:
    """Bad-x in percent: pixels whose absolute error exceeds ``threshold`` pixels (``thresN``)."""
    abs_err, _, _ = _region_errors(pred, gt, mask, max_disp)
    return _percent((abs_err > threshold).sum(), abs_err.size)


@dataclass
class DemoScores:
    """EPE (px) and bad-2 (% of pixels with error > 2 px) of one method, and its run time (s): what
    ``acvstereo demo`` and ``acvstereo serve`` report against a ground truth."""

    epe: float
    bad2: float
    seconds: float


def score(disparity: np.ndarray, ground_truth: np.ndarray, seconds: float) -> DemoScores:
    """EPE and bad-2 of ``disparity`` over all pixels with finite, positive ``ground_truth`` (NaN where
    unknown; no ``max_disp`` limit), with the run time ``seconds`` it took."""
    valid = np.isfinite(ground_truth) & (ground_truth > 0)
    gt = np.nan_to_num(ground_truth)
    return DemoScores(
        epe=epe(disparity, gt, mask=valid, max_disp=np.inf),
        bad2=bad_x(disparity, gt, 2.0, mask=valid, max_disp=np.inf),
        seconds=seconds,
    )


@dataclass
class ErrorTally:
    """One image's sufficient statistics: per metric a numerator and a denominator (pixel count).

    ``value = numerator / denominator``; rate numerators are already scaled by 100 so both the
    per-image value and the pixel-weighted pooled value come out in percent. ``valid_fraction`` is the
    share of the image's pixels with valid ground truth (for the reference's 10 % rule).
    """

    numerators: dict[str, float] = field(default_factory=dict)
    denominators: dict[str, int] = field(default_factory=dict)
    valid_fraction: float = 1.0

    def values(self) -> dict[str, float]:
        """Per-image metric values (NaN where the metric's region has no valid pixel)."""
        return {
            name: self.numerators[name] / den if den else math.nan
            for name, den in self.denominators.items()
        }

    def merge(self, other: "ErrorTally") -> "ErrorTally":
        """This tally with the metrics of ``other`` added (names must not clash)."""
        clash = set(self.numerators) & set(other.numerators)
        if clash:
            raise ValueError(f"metrics computed twice: {sorted(clash)}")
        return ErrorTally(
            {**self.numerators, **other.numerators},
            {**self.denominators, **other.denominators},
            self.valid_fraction,
        )


def _tally(abs_err: np.ndarray, rates: dict[str, np.ndarray], epe_name: str | None,
           valid_fraction: float) -> ErrorTally:
    """Tally of the given outlier masks (and the EPE under ``epe_name``) over ``abs_err``'s pixels."""
    n = int(abs_err.size)
    numerators = {name: 100.0 * float(outliers.sum()) for name, outliers in rates.items()}
    if epe_name:
        numerators = {epe_name: float(abs_err.sum()), **numerators}
    return ErrorTally(numerators, dict.fromkeys(numerators, n), valid_fraction)


def standard_tally(
    pred: Any, gt: Any, mask: Any = None, max_disp: float = DEFAULT_MAX_DISP
) -> ErrorTally:
    """``epe`` (px), ``d1`` and ``thres1``..``thres5`` (percent) of one image: the generic columns."""
    abs_err, gt_valid, fraction = _region_errors(pred, gt, mask, max_disp)
    rates = {"d1": _d1_outliers(abs_err, gt_valid)}
    rates.update({f"thres{t}": abs_err > t for t in STANDARD_THRESHOLDS})
    return _tally(abs_err, rates, "epe", fraction)


def _bad_tally(pred: Any, gt: Any, mask: Any, max_disp: float, thresholds: tuple[float, ...],
               suffix: str, with_epe: bool) -> ErrorTally:
    """``bad{t}{suffix}`` rates (and ``epe{suffix}`` if ``with_epe``) on one region."""
    abs_err, _, fraction = _region_errors(pred, gt, mask, max_disp)
    rates = {f"bad{t:g}{suffix}": abs_err > t for t in thresholds}
    return _tally(abs_err, rates, f"epe{suffix}" if with_epe else None, fraction)


def kitti2012_tally(
    pred: Any, gt_noc: Any, gt_all: Any, max_disp: float = DEFAULT_MAX_DISP
) -> ErrorTally:
    """KITTI 2012 ``x-noc`` / ``x-all``: ``bad2..bad5`` and EPE, ``_noc`` (``disp_noc``) and ``_all``
    (``disp_occ``) ground truth; the image's valid fraction is that of the ``all`` ground truth.
    Without ``gt_noc`` (None) only the ``_all`` metrics."""
    thresholds = (2, 3, 4, 5)
    every = _bad_tally(pred, gt_all, None, max_disp, thresholds, "_all", with_epe=True)
    if gt_noc is None:
        return every
    return every.merge(_bad_tally(pred, gt_noc, None, max_disp, thresholds, "_noc", with_epe=True))


def kitti2015_tally(
    pred: Any, gt: Any, obj_map: Any = None, max_disp: float = DEFAULT_MAX_DISP, gt_noc: Any = None
) -> ErrorTally:
    """KITTI 2015 ``d1_bg`` / ``d1_fg`` / ``d1_all`` (percent) on all pixels (``disp_occ_0``);
    ``obj_map > 0`` marks foreground (without it, None, only ``d1_all``). With ``gt_noc``
    (``disp_noc_0``) also ``d1_*_noc``, the leaderboard's non-occluded columns. The valid fraction is
    that of ``gt``."""
    regions: list[tuple[str, Any]] = [("all", None)]
    if obj_map is not None:
        obj = _as_array(obj_map) > 0
        regions += [("bg", ~obj), ("fg", obj)]
    truths = (("", gt), ("_noc", gt_noc)) if gt_noc is not None else (("", gt),)
    tally = None
    for suffix, truth in truths:
        for region_name, region in regions:
            abs_err, gt_valid, fraction = _region_errors(pred, truth, region, max_disp)
            part = _tally(abs_err, {f"d1_{region_name}{suffix}": _d1_outliers(abs_err, gt_valid)}, None, fraction)
            tally = part if tally is None else tally.merge(part)
    return tally


def eth3d_tally(
    pred: Any, gt: Any, nocc_mask: Any = None, max_disp: float = DEFAULT_MAX_DISP
) -> ErrorTally:
    """ETH3D ``bad1`` / ``bad2`` (percent, > 1 / > 2 px), on ``nocc_mask`` when given.

    The EPE of the same pixels is :func:`standard_tally`'s ``epe`` with the same mask.
    """
    return _bad_tally(pred, gt, nocc_mask, max_disp, (1, 2), "", with_epe=False)


def middlebury_tally(
    pred: Any, gt: Any, nocc_mask: Any, max_disp: float = DEFAULT_MAX_DISP
) -> ErrorTally:
    """Middlebury 2014 ``bad2`` (percent, > 2 px) on the non-occluded mask (``mask0nocc == 255``).

    The EPE of the same pixels is :func:`standard_tally`'s ``epe`` with the same mask.
    """
    return _bad_tally(pred, gt, nocc_mask, max_disp, (2,), "", with_epe=False)


class MetricAccumulator:
    """Aggregates per-image tallies two ways.

    - :meth:`per_image_mean` — the reference's convention: the mean over images of each image's
      value, skipping images with less than ``min_valid_fraction`` valid pixels (and, per metric,
      images whose region for that metric is empty, e.g. no KITTI foreground).
    - :meth:`pixel_weighted` — every valid pixel of every image counts once (no image skipped).
    """

    def __init__(self, min_valid_fraction: float = 0.1) -> None:
        self.min_valid_fraction = min_valid_fraction
        self.names: list[str] = []
        self.tallies: list[ErrorTally] = []

    def add(self, tally: ErrorTally, name: str = "") -> dict[str, float]:
        """Record one image's tally; return its per-image values."""
        self.names.append(name or str(len(self.names)))
        self.tallies.append(tally)
        return tally.values()

    def is_counted(self, tally: ErrorTally) -> bool:
        """Whether ``tally``'s image enters the per-image mean (enough valid pixels)."""
        return tally.valid_fraction >= self.min_valid_fraction

    @property
    def n_images(self) -> int:
        """Images counted in the per-image mean."""
        return sum(self.is_counted(t) for t in self.tallies)

    def _metric_names(self) -> list[str]:
        return list(dict.fromkeys(name for t in self.tallies for name in t.denominators))

    def per_image_mean(self) -> dict[str, float]:
        """Mean of the per-image values over the counted images (NaN where none counts)."""
        result = {}
        for name in self._metric_names():
            values = [t.values()[name] for t in self.tallies
                      if self.is_counted(t) and t.denominators.get(name)]
            result[name] = float(np.mean(values)) if values else math.nan
        return result

    def pixel_weighted(self) -> dict[str, float]:
        """Pooled values: sum of numerators over sum of valid pixels, over all images."""
        result = {}
        for name in self._metric_names():
            den = sum(t.denominators.get(name, 0) for t in self.tallies)
            num = sum(t.numerators.get(name, 0.0) for t in self.tallies)
            result[name] = num / den if den else math.nan
        return result

    def summary(self) -> dict[str, Any]:
        """Per-image means at the top level, ``n_images``/``n_skipped``, and ``pixel_weighted``."""
        return {
            **self.per_image_mean(),
            "n_images": self.n_images,
            "n_skipped": len(self.tallies) - self.n_images,
            "pixel_weighted": self.pixel_weighted(),
        }
