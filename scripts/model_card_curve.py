"""The validation curve of the bundled-weights run as the model card shows it: the records of the
run's metrics.jsonl by total step, its table (which the next export reads back from the committed
card) and its plot."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from acvstereo.train.lineage import Segment

CURVE_COLUMNS = (("val", "Middlebury val"), ("val_eth3d", "ETH3D val"), ("val_kitti", "KITTI val"),
                 ("val_motorcycle", "Motorcycle"), ("val_driving", "synthetic streets"),
                 ("val_synthetic", "synthetic val (v1)"))

# The columns of the cards written before the per-domain validation (one real set, the same six
# Middlebury scenes as "val" now).
LEGACY_COLUMNS = ("val", "val_motorcycle", "val_synthetic")


def latest_records(records: list[dict]) -> list[dict]:
    """The run's records by step; after a resume, records of a step already logged replace the old ones."""
    latest: dict[tuple, dict] = {}
    for entry in records:
        latest[(entry.get("kind", entry.get("event")), entry.get("step"), entry.get("text"))] = entry
    return sorted(latest.values(), key=lambda r: (r.get("step") or 0, r.get("time", 0)))


def curve(records: list[dict], offset: int, last_step: int) -> dict[int, dict[str, dict]]:
    """Total step -> {validation label: {"epe", "thres2"}} of the run, up to ``last_step`` of it."""
    labels = {label for label, _ in CURVE_COLUMNS}
    points: dict[int, dict[str, dict]] = {}
    for record in records:
        if record.get("kind") in labels and record["step"] <= last_step:
            points.setdefault(record["step"] + offset, {})[record["kind"]] = {
                "epe": record["epe"], "thres2": record["thres2"]}
    return points


def curve_table(points: dict[int, dict[str, dict]]) -> str:
    head = "| total step | " + " | ".join(f"{name} EPE | {name} bad-2 %" for _, name in CURVE_COLUMNS) + " |"
    rows = [head, "|---:|" + "---:|" * 2 * len(CURVE_COLUMNS)]
    for step, sets in sorted(points.items()):
        cells = []
        for label, _ in CURVE_COLUMNS:
            entry = sets.get(label, {})
            cells += [f"{entry.get('epe', float('nan')):.3f}", f"{entry.get('thres2', float('nan')):.2f}"]
        rows.append(f"| {step} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def plot_curve(points: dict[int, dict[str, dict]], lineage: list[Segment], sgbm: dict[str, dict[str, float]],
               path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(11, 4))
    steps = sorted(points)
    boundaries = np.cumsum([segment.steps for segment in lineage])[:-1]
    for axis, (metric, title) in zip(axes, (("epe", "EPE (px)"), ("thres2", "bad-2 (%)"))):
        for label, name in CURVE_COLUMNS:
            values = [points[s].get(label, {}).get(metric, np.nan) for s in steps]
            axis.plot(steps, values, marker=".", label=name)
        for name, value in sgbm.items():
            axis.axhline(value[metric], linestyle="--", linewidth=1, color="grey")
            axis.annotate(f"SGBM {name}", (steps[0] if steps else 0, value[metric]), fontsize=7)
        for boundary in boundaries:
            axis.axvline(boundary, linestyle=":", linewidth=1, color="black")
        axis.set_xlabel("optimiser steps (total); dotted: a new training segment")
        axis.set_title(title)
        axis.grid(alpha=0.3)
    axes[0].legend()
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


# Curve rows of a model card: the legacy cards' ``| step (total step) | ...`` over LEGACY_COLUMNS,
# and since weights v3 ``| total step | ...`` over CURVE_COLUMNS (what curve_table writes).
_CARD_ROWS = ((re.compile(r"\| \d+ \((\d+)\) \|(.*)\|"), LEGACY_COLUMNS),
              (re.compile(r"\| (\d+) \|(.*)\|"), tuple(label for label, _ in CURVE_COLUMNS)))


def card_curve(card: str) -> dict[int, dict[str, dict]]:
    """The points of a model card's curve table, without the sets a row has no value for."""
    points = {}
    for line in card.splitlines():
        for pattern, labels in _CARD_ROWS:
            match = pattern.fullmatch(line.strip())
            cells = match.group(2).split("|") if match else []
            if len(cells) != 2 * len(labels) or not all(re.fullmatch(r" (nan|[\d.]+) ", cell) for cell in cells):
                continue
            values = [float(cell) for cell in cells]
            points[int(match.group(1))] = {label: {"epe": values[2 * i], "thres2": values[2 * i + 1]}
                                           for i, label in enumerate(labels) if not np.isnan(values[2 * i])}
    return points
