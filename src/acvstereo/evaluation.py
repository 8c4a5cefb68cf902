"""Benchmark evaluation: each protocol's input convention, its metrics, aggregation and reports.

Input conventions of the released evaluation scripts (reference README):

- Scene Flow: bottom-right crop to 512×960 (in general: to the largest size that is a multiple of
  the model's input multiple), ground truth cropped alike.
- KITTI 2012/2015: ImageNet-normalise, then pad top and right with zeros to 384×1248 (or the next
  multiple, if larger); the prediction is cropped back to the image.
- Middlebury 2014, ETH3D and users' folders: pad top and left with black pixels *before*
  normalisation to the next multiple; the prediction is cropped back.

Metrics come from :mod:`acvstereo.metrics` on ``0 < gt < max_disp``; the summary holds the
reference's per-image means (images with < 10 % valid pixels skipped) and the pixel-weighted values.

The extra files a benchmark's metrics read are checked when the dataset is scanned, before any
inference: a required one (Middlebury's ``mask0nocc.png``) missing for any frame is an error; without
an optional one (KITTI 2015's ``obj_map``, KITTI's ``disp_noc``) for some frame, the columns that need
it are not available for the run (reported once, ``null`` in JSON) and the others are scored, so
partial KITTI trees can be evaluated.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from . import metrics
from .data.datasets import Middlebury2014, StereoDataset, create_dataset
from .data.transforms import BottomRightCrop, Normalize, PadToMultiple, PadTopRight
from .distributed import DistributedContext, barrier, gather_objects, shard, shard_size
from .errors import InputError
from .io import write_disparity
from .predict import resized_disparity, resized_images, scaled_size

__all__ = ["Protocol", "PROTOCOLS", "prepare_inputs", "predict_disparity", "image_tally",
           "EvaluationResult", "evaluate", "prediction_path"]

CROP_BOTTOM_RIGHT, PAD_TOP_RIGHT, PAD_TOP_LEFT = "crop_bottom_right", "pad_top_right", "pad_top_left"
STANDARD_COLUMNS = ("epe", "d1", "thres1", "thres2", "thres3")
ExtraTally = Callable[[np.ndarray, np.ndarray, dict[str, Any], float], metrics.ErrorTally]


# ``sample_info`` keys of the extra ground truth, and the files they come from.
EXTRA_FILES = {"disparity_noc": "the disp_noc ground truth", "foreground": "obj_map", "nonoccluded": "mask0nocc.png"}


def _info_array(info: dict[str, Any], key: str) -> np.ndarray:
    if info.get(key) is None:
        raise InputError(f"{info['name']}: {EXTRA_FILES[key]} is missing (needed by this benchmark's metrics)")
    return info[key]


def _kitti2012_extra(pred: np.ndarray, gt: np.ndarray, info: dict[str, Any], max_disp: float) -> metrics.ErrorTally:
    return metrics.kitti2012_tally(pred, info.get("disparity_noc"), gt, max_disp)


def _kitti2015_extra(pred: np.ndarray, gt: np.ndarray, info: dict[str, Any], max_disp: float) -> metrics.ErrorTally:
    return metrics.kitti2015_tally(pred, gt, info.get("foreground"), max_disp, info.get("disparity_noc"))


def _middlebury_extra(pred: np.ndarray, gt: np.ndarray, info: dict[str, Any], max_disp: float) -> metrics.ErrorTally:
    return metrics.middlebury_tally(pred, gt, _info_array(info, "nonoccluded"), max_disp)


def _eth3d_extra(pred: np.ndarray, gt: np.ndarray, info: dict[str, Any], max_disp: float) -> metrics.ErrorTally:
    return metrics.eth3d_tally(pred, gt, None, max_disp)


@dataclass(frozen=True)
class Protocol:
    """How one benchmark is evaluated.

    ``dataset``/``split``: the :func:`~acvstereo.data.create_dataset` name and default split;
    ``convention``: the input convention; ``min_size``: KITTI's fixed padded size; ``region``: a
    ``sample_info`` mask that restricts every metric (Middlebury: non-occluded); ``extra``: the
    benchmark-specific tally; ``columns``: what the paper's table prints; ``required``: the
    ``sample_info`` extras every frame with ground truth must have; ``optional``: extra -> the columns
    that need it, scored only when every frame has it.
    """

    name: str
    dataset: str
    split: str | None
    convention: str
    columns: tuple[str, ...]
    min_size: tuple[int, int] = (0, 0)
    crop_size: tuple[int, int] = (512, 960)
    region: str | None = None
    extra: ExtraTally | None = None
    required: tuple[str, ...] = ()
    optional: Mapping[str, tuple[str, ...]] = field(default_factory=dict)


PROTOCOLS: dict[str, Protocol] = {
    "sceneflow": Protocol("sceneflow", "sceneflow", "test", CROP_BOTTOM_RIGHT, STANDARD_COLUMNS),
    "kitti2012": Protocol(
        "kitti2012", "kitti2012", "val", PAD_TOP_RIGHT,
        ("bad2_noc", "bad2_all", "bad3_noc", "bad3_all", "bad4_noc", "bad4_all", "bad5_noc", "bad5_all",
         "epe_noc", "epe_all"),
        min_size=(384, 1248), extra=_kitti2012_extra,
        optional={"disparity_noc": ("bad2_noc", "bad3_noc", "bad4_noc", "bad5_noc", "epe_noc")}),
    "kitti2015": Protocol(
        "kitti2015", "kitti2015", "val", PAD_TOP_RIGHT,
        ("d1_bg", "d1_fg", "d1_all", "d1_bg_noc", "d1_fg_noc", "d1_all_noc", "epe"), min_size=(384, 1248),
        extra=_kitti2015_extra, optional={"foreground": ("d1_bg", "d1_fg", "d1_bg_noc", "d1_fg_noc"),
                                          "disparity_noc": ("d1_bg_noc", "d1_fg_noc", "d1_all_noc")}),
    "middlebury": Protocol("middlebury", "middlebury2014", "training", PAD_TOP_LEFT, ("bad2", "epe"),
                           region="nonoccluded", extra=_middlebury_extra, required=("nonoccluded",)),
    "eth3d": Protocol("eth3d", "eth3d", "train", PAD_TOP_LEFT, ("bad1", "bad2", "epe"), extra=_eth3d_extra),
    "folder": Protocol("folder", "folder", None, PAD_TOP_LEFT, STANDARD_COLUMNS),
}


def _protocol(name: str) -> Protocol:
    if name not in PROTOCOLS:
        raise InputError(f"unknown benchmark {name!r}: expected one of {', '.join(PROTOCOLS)}")
    return PROTOCOLS[name]


def _round_down(value: int, multiple: int) -> int:
    return value // multiple * multiple


def _round_up(value: int, multiple: int) -> int:
    return -(-value // multiple) * multiple


def _check_scalable(protocol: Protocol, scale: float) -> None:
    if scale != 1 and protocol.convention == CROP_BOTTOM_RIGHT:
        raise InputError(f"scale is for the benchmarks that pad their images; {protocol.name} crops them")


def prepare_inputs(
    left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, valid: torch.Tensor,
    protocol: Protocol, multiple: int, scale: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, Callable[[torch.Tensor], torch.Tensor]]:
    """Apply ``protocol``'s input convention to one ``[3,H,W]`` [0, 1] sample.

    Returns the normalised model inputs, the ground truth and valid mask the prediction is scored
    against (cropped for Scene Flow, untouched otherwise) and ``restore``, which maps a model output
    ``[..., H', W']`` onto that ground truth's grid. ``scale`` (the padding protocols only) resizes
    the views first, as ``StereoMatcher.predict(..., scale=...)`` does; ``restore`` then resizes the
    prediction back and rescales its values to the ground truth's pixels.
    """
    height, width = left.shape[-2:]
    normalize = Normalize()
    _check_scalable(protocol, scale)
    if protocol.convention == CROP_BOTTOM_RIGHT:
        size = [_round_down(min(c, s), multiple) for c, s in zip(protocol.crop_size, (height, width))]
        if min(size) == 0:
            raise InputError(f"a {height}x{width} image is smaller than the input multiple {multiple}")
        left, right, disparity, valid = normalize(*BottomRightCrop(*size)(left, right, disparity, valid))
        return left, right, disparity, valid, lambda output: output
    scaled = scaled_size(scale, height, width)
    left, right = resized_images(torch.stack((left, right)), scaled)
    placeholder = torch.zeros(scaled)  # the pads' ground-truth slots: the ground truth stays as it is
    if protocol.convention == PAD_TOP_RIGHT:
        target = [max(m, _round_up(s, multiple)) for m, s in zip(protocol.min_size, scaled)]
        pad = PadTopRight(*target)
        padded_left, padded_right, _, _ = pad(*normalize(left, right, placeholder, placeholder > 0))
    else:
        pad = PadToMultiple(multiple, anchor="top_left")
        padded_left, padded_right, _, _ = normalize(*pad(left, right, placeholder, placeholder > 0))

    def restore(output: torch.Tensor) -> torch.Tensor:
        return resized_disparity(pad.unpad(output, *scaled), (height, width))

    return padded_left, padded_right, disparity, valid, restore


def predict_disparity(model: nn.Module, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """The model's final eval-mode disparity ``[H, W]`` for normalised ``[3,H,W]`` inputs."""
    device = next(model.parameters()).device
    with torch.no_grad():
        outputs = model(left[None].to(device), right[None].to(device))
    return outputs[-1][0].float().cpu()


def image_tally(pred: np.ndarray, gt: np.ndarray, info: dict[str, Any], protocol: Protocol,
                max_disp: float) -> metrics.ErrorTally:
    """All of one image's metrics under ``protocol``: the standard columns plus its extras."""
    region = _info_array(info, protocol.region) if protocol.region else None
    tally = metrics.standard_tally(pred, gt, region, max_disp)
    return tally.merge(protocol.extra(pred, gt, info, max_disp)) if protocol.extra else tally


def _json_ready(value: Any) -> Any:
    """NaN becomes None (strict JSON); dicts recursively."""
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


@dataclass
class EvaluationResult:
    """Per-image rows and the aggregate of one evaluation run."""

    protocol: Protocol
    accumulator: metrics.MetricAccumulator
    rows: list[dict[str, Any]] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def not_available(self) -> list[str]:
        """The columns the dataset's files do not allow (``meta["not_available"]["columns"]``; the
        reasons are under ``"because"``)."""
        return self.meta.get("not_available", {}).get("columns", [])

    def summary(self) -> dict[str, Any]:
        """JSON-ready aggregate: per-image means (``epe`` px, rates in percent; null where
        :attr:`not_available`), ``n_images``, ``n_skipped``, ``pixel_weighted`` and the run's ``meta``
        (NaN as null)."""
        unavailable = dict.fromkeys(self.not_available, math.nan)
        return _json_ready({**unavailable, **self.accumulator.summary(), **self.meta})

    def table(self) -> str:
        """The paper's columns for this benchmark: per-image means, then pixel-weighted values; columns
        the files do not allow read ``n/a``, with one line saying why."""
        columns, missing = self.protocol.columns, self.not_available
        mean, pooled = self.accumulator.per_image_mean(), self.accumulator.pixel_weighted()
        lines = ["(epe px, rest %)".ljust(16) + "".join(c.rjust(10) for c in columns)]
        for label, values in (("per-image mean", mean), ("pixel-weighted", pooled)):
            cells = ("n/a".rjust(10) if c in missing else f"{values.get(c, math.nan):10.3f}" for c in columns)
            lines.append(label.ljust(16) + "".join(cells))
        if missing:
            because = "; ".join(self.meta["not_available"]["because"])
            lines.append(f"n/a: {', '.join(c for c in columns if c in missing)} not available ({because})")
        lines.append(f"{self.accumulator.n_images} images scored, {len(self.rows) - self.accumulator.n_images} "
                     f"not scored (< {self.accumulator.min_valid_fraction:.0%} valid pixels or no ground truth)")
        return "\n".join(lines)

    def write_csv(self, path: str | Path) -> None:
        """One row per image: name, whether it counts in the mean, valid fraction, metric values."""
        names = list(dict.fromkeys(k for row in self.rows for k in row))
        with open(path, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=names, restval="")
            writer.writeheader()
            writer.writerows(self.rows)

    def write_json(self, path: str | Path) -> None:
        """The :meth:`summary` as JSON."""
        Path(path).write_text(json.dumps(self.summary(), indent=2) + "\n")


def prediction_path(save_dir: Path, protocol: Protocol, name: str) -> Path:
    """Where a prediction is saved: KITTI ``disp_0/<name>.png`` (16-bit, submission layout),
    otherwise ``<name>.pfm`` (names with folders keep them)."""
    if protocol.convention == PAD_TOP_RIGHT:
        return save_dir / "disp_0" / f"{name}.png"
    return save_dir / f"{name}.pfm"


def _build_dataset(protocol: Protocol, root: str | Path, split: str | None,
                   dataset_kwargs: dict[str, Any]) -> StereoDataset:
    name = "list" if protocol.name == "folder" and Path(root).is_file() else protocol.dataset
    return create_dataset(name, root, split if split is not None else protocol.split, **dataset_kwargs)


def _check_files(protocol: Protocol, dataset: StereoDataset, indices: range) -> dict[str, str]:
    """Refuse a dataset whose frames lack a file ``protocol`` requires; return the optional extras some
    frame lacks, each with why its columns are not available. Nothing is read."""
    scored = sum(dataset.samples[i].disparity is not None for i in indices)
    for key in protocol.required:
        if missing := dataset.frames_without(key, indices):
            raise InputError(f"{EXTRA_FILES[key]} is missing for {len(missing)} of {scored} frames (e.g. "
                             f"{missing[0]}); the {protocol.name} metrics need it")
    return {key: f"{EXTRA_FILES[key]} is missing for {len(missing)} of {scored} frames, e.g. {missing[0]}"
            for key in protocol.optional if (missing := dataset.frames_without(key, indices))}


def _not_available(protocol: Protocol, lacking: dict[str, str]) -> dict[str, list[str]]:
    """``meta["not_available"]``: the columns the optional extras in ``lacking`` would give, and why."""
    columns = {column for key in lacking for column in protocol.optional[key]}
    return {"columns": [c for c in protocol.columns if c in columns], "because": list(lacking.values())}


def evaluate(
    model: nn.Module,
    benchmark: str,
    root: str | Path,
    split: str | None = None,
    *,
    max_disp: float = 192,
    limit: int | None = None,
    save_dir: str | Path | None = None,
    overwrite: bool = False,
    min_size: tuple[int, int] | None = None,
    progress: bool = True,
    dataset_kwargs: dict[str, Any] | None = None,
    context: DistributedContext | None = None,
    scale: float = 1.0,
) -> EvaluationResult:
    """Evaluate ``model`` (any registered architecture) on ``benchmark`` (a :data:`PROTOCOLS` key).

    ``limit``: the first N images only; ``save_dir``: also write every prediction (see
    :func:`prediction_path`; existing files are refused unless ``overwrite``); ``min_size``
    overrides the KITTI fixed padded size (e.g. ``(0, 0)`` for the next multiple only);
    ``dataset_kwargs`` go to the dataset (e.g. ``{"resolution": "Q"}`` for Middlebury's MiddEval3
    quarter resolution; the summary records the resolution scored). The benchmark's extra files are
    checked before any inference (see the module's docstring). With a ``context`` of several
    processes (``torchrun``), each scores every ``world_size``-th image and writes its predictions;
    every process returns the whole result, equal to a single process's. ``scale`` matches every
    pair resized by that factor (as ``acvstereo predict --scale``; the padding benchmarks only) and
    scores the prediction resized back, against the ground truth as it is.
    """
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise InputError(f"scale must be a positive number, got {scale!r}")
    protocol = _protocol(benchmark)
    _check_scalable(protocol, scale)
    if min_size is not None:
        protocol = dataclasses.replace(protocol, min_size=tuple(min_size))
    dataset = _build_dataset(protocol, root, split, dict(dataset_kwargs or {}))
    indices = range(len(dataset) if limit is None else min(limit, len(dataset)))
    lacking = _check_files(protocol, dataset, indices)
    names = [dataset.samples[i].name for i in indices]
    targets = [prediction_path(Path(save_dir), protocol, n) for n in names] if save_dir is not None else []
    existing = [t for t in targets if t.exists()]
    if existing and not overwrite:
        raise InputError(f"{len(existing)} prediction file(s) already exist (e.g. {existing[0]}); "
                         "pass --overwrite to replace them")
    context = context or DistributedContext()
    barrier(context)  # every process has looked for existing files before any writes one
    multiple = int(getattr(model, "input_multiple", 32))
    meta = {"benchmark": protocol.name, "split": split or protocol.split,
            "model": getattr(model, "model_name", type(model).__name__), "max_disp": max_disp}
    if isinstance(dataset, Middlebury2014):
        meta["resolution"] = dataset.resolution
    if scale != 1:
        meta["scale"] = scale
    if lacking:
        meta["not_available"] = _not_available(protocol, lacking)
    result = EvaluationResult(protocol, metrics.MetricAccumulator(), meta=meta)
    model.eval()

    def score(position: int) -> tuple[int, metrics.ErrorTally | None]:
        index = indices[position]
        left, right, gt, valid, restore = prepare_inputs(*dataset[index], protocol, multiple, scale)
        pred = restore(predict_disparity(model, left, right)).numpy()
        if targets:
            targets[position].parent.mkdir(parents=True, exist_ok=True)
            write_disparity(targets[position], pred)
        if not valid.any():
            return position, None
        truth = np.where(valid.numpy(), gt.numpy(), 0.0)
        # A frame that has an extra some other frame lacks is scored without it: every image counts
        # in the same columns.
        info = {key: value for key, value in dataset.sample_info(index).items() if key not in lacking}
        return position, image_tally(pred, truth, info, protocol, max_disp)

    mine = shard(range(len(indices)), context)
    scored = [score(position) for position in tqdm(mine, total=shard_size(len(indices), context),
                                                   desc=f"evaluate {protocol.name}",
                                                   disable=not (progress and context.is_main))]
    # Every process scores its share; all tallies are then added up in the single-process order,
    # so that the aggregates are the same numbers, not merely close ones.
    every = sorted((item for part in gather_objects(scored, context) for item in part), key=lambda item: item[0])
    for position, tally in every:
        row: dict[str, Any] = {"name": names[position]}
        if tally is None:
            row.update(counted=False, valid_fraction=0.0)
        else:
            row.update(counted=result.accumulator.is_counted(tally), valid_fraction=tally.valid_fraction,
                       **result.accumulator.add(tally, names[position]))
        result.rows.append(row)
    return result
