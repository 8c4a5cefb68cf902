"""Where a set of weights comes from: the training segments behind them.

A segment is a stretch of training on one kind of hardware in one precision. A run resumed on other
machines has several (its ``metrics.jsonl`` gets an ``{"event": "start"}`` record at every start, with
the data mix it trained on), and weights warm-started from other weights inherit those weights'
segments. The whole history travels in the safetensors metadata under ``lineage`` (JSON), so a model
card can say how every step was made.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

__all__ = ["Segment", "read_run_records", "run_segments", "describe_training_data",
           "lineage_to_metadata", "lineage_from_metadata"]

# Gaps longer than this between logged steps are pauses between working periods, not training.
PAUSE_S = 600
_LEGACY_PRECISION_PREFIX = "training precision: "
# A start record and its precision line are written within this many seconds.
_SAME_START_S = 5.0


@dataclass(frozen=True)
class Segment:
    """``steps`` optimiser steps of ``stage`` on ``data``, trained in ``hours`` on ``hardware`` in
    ``precision`` (``hours`` is None where it was not recorded)."""

    stage: str
    steps: int
    hours: float | None
    hardware: str
    precision: str
    data: str


def read_run_records(run: Path) -> list[dict[str, Any]]:
    """Every record of ``run/metrics.jsonl`` in the order written (superseded ones included)."""
    lines = (Path(run) / "metrics.jsonl").read_text(encoding="utf-8").splitlines()
    return [json.loads(line) for line in lines if line.strip()]


def _starts(records: Sequence[Mapping[str, Any]], hardware: str) -> list[dict[str, Any]]:
    """(time, step, hardware, precision) of every start of the run. Starts logged before ``start``
    records existed only have the precision line (and a ``resume`` record at the same moment); their
    hardware is ``hardware``."""
    starts = [dict(r) for r in records if r.get("event") == "start"]
    start_times = [s["time"] for s in starts]
    resumes = {round(r["time"]): r["step"] for r in records if r.get("event") == "resume"}
    for record in records:
        text = str(record.get("text", ""))
        if record.get("event") != "summary" or not text.startswith(_LEGACY_PRECISION_PREFIX):
            continue
        if any(0 <= record["time"] - t < _SAME_START_S for t in start_times):
            continue  # the precision line of a start that has its own record
        starts.append({"time": record["time"], "step": resumes.get(round(record["time"]), 0),
                       "hardware": hardware, "precision": text[len(_LEGACY_PRECISION_PREFIX):]})
    return starts


def _hours(times: Sequence[float], pause_s: float) -> float:
    ordered = sorted(times)
    return sum(b - a for a, b in zip(ordered, ordered[1:]) if b - a < pause_s) / 3600


def run_segments(records: Sequence[Mapping[str, Any]], last_step: int, stage: str, data: str,
                 unknown_hardware: str = "unknown hardware", pause_s: float = PAUSE_S) -> list[Segment]:
    """The segments of one run up to ``last_step`` (the exported checkpoint's step).

    Steps redone after a resume count once, for the start that kept them; the hours are the gaps
    between logged steps shorter than ``pause_s``, from each start, for the steps that were kept.
    A start's data mix is its record's ``data`` (``data`` for starts logged without one).
    Consecutive starts on the same hardware, in the same precision, on the same data make one segment.
    """
    starts = sorted(_starts(records, unknown_hardware), key=lambda s: s["time"])
    trains = [r for r in records if r.get("kind") == "train"]
    segments: list[Segment] = []
    for index, start in enumerate(starts):
        end_time = starts[index + 1]["time"] if index + 1 < len(starts) else float("inf")
        # A later resume from an earlier checkpoint supersedes this start's steps from its step on.
        kept_until = min([later["step"] for later in starts[index + 1:]] + [last_step])
        steps = max(0, kept_until - start["step"])
        times = [start["time"]] + [r["time"] for r in trains
                                   if start["time"] <= r["time"] < end_time and r["step"] <= kept_until]
        segment = Segment(stage, steps, _hours(times, pause_s), start["hardware"], start["precision"],
                          start.get("data", data))
        previous = segments[-1] if segments else None
        if previous and _same_conditions(previous, segment):
            segment = Segment(stage, previous.steps + steps, previous.hours + segment.hours,
                              segment.hardware, segment.precision, segment.data)
            segments.pop()
        if segment.steps:
            segments.append(segment)
    return segments


def _same_conditions(a: Segment, b: Segment) -> bool:
    return (a.hardware, a.precision, a.data) == (b.hardware, b.precision, b.data)


# The generator's scene options a description names, in this order (descriptions already stored in
# weights' lineages are compared as strings, so the wording of each stays).
_SCENE_OPTIONS = (("see_through_p", "see-through windows"), ("reflection_p", "reflective vehicles"),
                  ("furniture_p", "street furniture"), ("photo_p", "photo textures"), ("lattice_p", "lattices"))


def _scene_options(options: Mapping[str, Any]) -> str:
    """The scene options a synthetic entry sets, e.g. ``", street furniture p=0.8"``."""
    text = ""
    for key, label in _SCENE_OPTIONS:
        if options.get(key):
            text += f", {label} p={options[key]}"
            text += f" from {options['photo_dir']}" if key == "photo_p" and options.get("photo_dir") else ""
    return text


def describe_training_data(train_data: Sequence[Mapping[str, Any]]) -> str:
    """The mix of a config's ``train_data`` entries, e.g.
    ``"65 % folder ../shared/data/real_train, 35 % synthetic (generator v2)"``; a folder entry that
    keeps only some scenes (``options.names``) names them, and an entry with ``scale_fits_crop`` or
    the released occlusion augmentation says so (``+ scaled to fill the crop``, ``+ right-view
    occlusion p=0.5``)."""
    total = sum(entry.get("weight") or 1.0 for entry in train_data)
    parts = []
    for entry in train_data:
        share = 100 * (entry.get("weight") or 1.0) / total
        name = entry["name"]
        if name == "synthetic":
            options = entry.get("options", {})
            layout = f", {options['layout']} layout" if options.get("layout", "clutter") != "clutter" else ""
            what = f"synthetic (generator {options.get('generator', 'v1')}{layout}{_scene_options(options)})"
        else:
            what = f"{name} {entry['root']}" if entry.get("root") else name
            names = (entry.get("options") or {}).get("names")
            what += f" ({', '.join(names)})" if names else ""
        if entry.get("scale_fits_crop"):
            what += " + scaled to fill the crop"
        if entry.get("occlusion_p"):
            what += f" + right-view occlusion p={entry['occlusion_p']}"
        parts.append(f"{share:.0f} % {what}")
    return ", ".join(parts)


def lineage_to_metadata(segments: Sequence[Segment]) -> str:
    """The JSON string stored under ``lineage`` in a safetensors file's metadata."""
    return json.dumps([asdict(segment) for segment in segments])


def lineage_from_metadata(metadata: Mapping[str, str]) -> list[Segment] | None:
    """The segments stored in safetensors ``metadata`` (None for weights written without them)."""
    if "lineage" not in metadata:
        return None
    try:
        return [Segment(**entry) for entry in json.loads(metadata["lineage"])]
    except (TypeError, ValueError) as error:
        raise ValueError(f"malformed lineage metadata: {error}") from None
