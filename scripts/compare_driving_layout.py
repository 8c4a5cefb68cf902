"""Equal-budget comparison of the bundled recipe with and without the driving scenes (issue 28's
acceptance test; not a unit test).

Both arms are the bundled recipe (``bundled_fast_acvnet``: same seed, config and warm start from
the same weights) for the same number of steps; the arm without driving scenes gives their 25 %
share to the v2 clutter. Each is scored by the recipe's own validation (per domain: Middlebury,
ETH3D, KITTI; the demo's Motorcycle pair; synthetic streets) and the table is printed:

    .venv/bin/python scripts/compare_driving_layout.py --steps 500 --init weights.safetensors

``--reuse-with RUN``: take the with-driving arm's numbers from a run of the recipe that already
passed ``--steps`` (its validation records at that step), provided its config equals the arm's
apart from the output folder and the stage length; the schedule (warm-up, lr milestones, weight
averaging) depends only on the step, so its first steps are the arm's.
"""
from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import yaml
from safetensors import safe_open

from acvstereo.demo import save_motorcycle_folder
from acvstereo.train.config import TrainConfig, config_to_dict, load_config, val_label
from acvstereo.train.trainer import run_training

ARMS = ("with driving", "without driving")
COLUMNS = (("middlebury", "Middlebury"), ("eth3d", "ETH3D"), ("kitti", "KITTI"), ("motorcycle", "Motorcycle"),
           ("driving", "synthetic streets"))


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500, help="optimiser steps per arm (multiple of 250)")
    parser.add_argument("--init", required=True, type=Path,
                        help="start weights of both arms (a copy of the committed weights, kept fixed)")
    parser.add_argument("--out", type=Path, default=Path("runs/compare_driving"))
    parser.add_argument("--reuse-with", type=Path, metavar="RUN", help="a recipe run to read the with-driving arm from")
    return parser.parse_args()


def arm_config(arm: str, steps: int, init: Path, motorcycle: Path) -> TrainConfig:
    """The bundled recipe for ``steps`` steps from ``init``; without driving, its share goes to the clutter."""
    config = load_config("bundled_fast_acvnet")
    config.init_checkpoint = str(init)
    config.stages[0].epochs = steps // config.steps_per_epoch
    for data in config.val_data:
        if data.label == "motorcycle":
            data.root = str(motorcycle)
    if arm == "without driving":
        driving = [d for d in config.train_data if d.options.get("layout") == "driving"]
        clutter = next(d for d in config.train_data if d.name == "synthetic" and d not in driving)
        clutter.weight += sum(d.weight for d in driving)
        config.train_data = [d for d in config.train_data if d not in driving]
    return config


def _comparable(config: dict) -> dict:
    """A config dict without what may differ between a run and an arm: output folder, stage
    lengths, the Motorcycle folder's location and how the start weights are named (``bundled`` or
    a copy of them: :func:`same_start` compares the weights)."""
    config = copy.deepcopy(config)
    config.pop("out_dir", None)
    config.pop("init_checkpoint", None)
    for stage in config["stages"]:
        stage.pop("epochs", None)
    for data in config["val_data"]:
        if data.get("label") == "motorcycle":
            data.pop("root", None)
    return config


def same_start(run: Path, init: Path) -> bool:
    """Whether ``run`` warm-started from weights with ``init``'s metadata (its ``init.json``, written
    by scripts/train_bundled_weights.sh from the weights it started from)."""
    with safe_open(str(init), "pt") as handle:
        metadata = handle.metadata() or {}
    return json.loads((run / "init.json").read_text())["weights"] == metadata


def reused_validation(run: Path, config: TrainConfig, steps: int) -> dict[str, dict[str, float]]:
    """The validation records of ``run`` at ``steps``, by log name; refused unless the run's config
    is the arm's."""
    recorded = yaml.safe_load((run / "config.yaml").read_text())
    if _comparable(recorded) != _comparable(config_to_dict(config)):
        raise SystemExit(f"--reuse-with {run}: its config differs from the with-driving arm's")
    if not same_start(run, Path(config.init_checkpoint)):
        raise SystemExit(f"--reuse-with {run}: it started from other weights than {config.init_checkpoint}")
    records = {}
    for line in (run / "metrics.jsonl").read_text().splitlines():
        record = json.loads(line)
        if record.get("step") == steps and str(record.get("kind", "")).startswith("val"):
            records[record["kind"]] = record
    if not records:
        raise SystemExit(f"--reuse-with {run}: no validation at step {steps} yet")
    return records


def table(rows: list[tuple[str, dict[str, dict[str, float]]]], config: TrainConfig) -> str:
    """Markdown: bad-2 % / EPE px per validation set, and the selection score (mean bad-2 of the domains)."""
    names = {data.label: val_label(data, i) for i, data in enumerate(config.val_data)}
    header = "| arm | " + " | ".join(f"{title} bad-2 % / EPE" for _, title in COLUMNS) + " | selection (mean bad-2) |"
    lines = [header, "|---|" + "---:|" * (len(COLUMNS) + 1)]
    for arm, val in rows:
        cells = [f"{val[names[label]]['thres2']:.1f} / {val[names[label]]['epe']:.2f}" for label, _ in COLUMNS]
        score = sum(val[names[label]]["thres2"] for label in config.select.labels) / len(config.select.labels)
        lines.append(f"| {arm} | " + " | ".join(cells) + f" | {score:.2f} |")
    return "\n".join(lines)


def main() -> None:
    args = parse_args()
    motorcycle = save_motorcycle_folder(args.out / "motorcycle")
    rows = []
    for arm in ARMS:
        config = arm_config(arm, args.steps, args.init.resolve(), motorcycle)
        if arm == "with driving" and args.reuse_with:
            rows.append((arm, reused_validation(args.reuse_with, config, args.steps)))
            continue
        result = run_training(config, args.out / arm.replace(" ", "_"), resume="auto")
        rows.append((arm, result["val_all"]))
    print(f"\nbundled recipe from {args.init.name}, {args.steps} steps per arm:")
    print(table(rows, config))


if __name__ == "__main__":
    main()
