"""Training precision check (issue 14; not a unit test): the same short run in fp32 and in the fast
precision (``amp: auto``: bf16 autocast + channels-last where bf16 is native), side by side.

Both runs are the generator comparison's config (Fast-ACVNet from scratch on the v2 generator, an
attention-only fifth, then complete), with the same seed, validated after every fifth of the steps on
the held-out real scenes, the Motorcycle pair (evaluation only) and the synthetic validation pairs.
Prints the curves as one table with each run's seconds per step, and plots them:

    .venv/bin/python scripts/compare_training_precision.py --steps 500 --batch 2 --out runs/compare_precision
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from acvstereo.demo import save_motorcycle_folder
from acvstereo.train.config import load_config
from acvstereo.train.trainer import run_training
from compare_synthetic_generators import overrides, run_arguments
from export_bundled_weights import CURVE_COLUMNS, curve, read_records

PRECISIONS = (("fp32", "none"), ("fast", "auto"))


def seconds_per_step(records: list[dict]) -> float:
    """The median time per step between logged training steps (robust to the validation pauses)."""
    logged = [(r["step"], r["time"]) for r in records if r.get("kind") == "train"]
    rates = [(t1 - t0) / (s1 - s0) for (s0, t0), (s1, t1) in zip(logged, logged[1:]) if s1 > s0]
    return float(np.median(rates)) if rates else float("nan")


def side_by_side(curves: dict[str, dict[int, dict[str, dict]]]) -> str:
    """One row per validation step: each validation set's EPE and bad-2 for every precision."""
    names = list(curves)
    head = "| step | " + " | ".join(f"{column} EPE {name} | {column} bad-2 % {name}"
                                  for _, column in CURVE_COLUMNS for name in names) + " |"
    rows = [head, "|---:|" + "---:|" * 2 * len(CURVE_COLUMNS) * len(names)]
    for step in sorted(set().union(*curves.values())):
        cells = []
        for label, _ in CURVE_COLUMNS:
            for name in names:
                entry = curves[name].get(step, {}).get(label, {})
                cells += [f"{entry.get('epe', np.nan):.2f}", f"{entry.get('thres2', np.nan):.1f}"]
        rows.append(f"| {step} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def plot(curves: dict[str, dict[int, dict[str, dict]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(CURVE_COLUMNS), figsize=(4 * len(CURVE_COLUMNS), 3.5))
    for axis, (label, column) in zip(axes, CURVE_COLUMNS):
        for name, points in curves.items():
            steps = sorted(points)
            axis.plot(steps, [points[s].get(label, {}).get("epe", np.nan) for s in steps], marker=".", label=name)
        axis.set_title(f"{column} EPE (px)")
        axis.set_xlabel("optimiser steps")
        axis.grid(alpha=0.3)
    axes[0].legend()
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


def main() -> None:
    args = run_arguments(__doc__.splitlines()[0], steps=500, batch=2, out="runs/compare_precision")
    motorcycle = save_motorcycle_folder(args.out / "motorcycle")
    curves, seconds = {}, {}
    for name, amp in PRECISIONS:
        config = load_config("bundled_fast_acvnet",
                             [*overrides(args, "v2", motorcycle), f"amp={amp}", "val_every_epochs=1"])
        run = args.out / name
        run_training(config, run, resume="auto")
        records = read_records(run)
        curves[name] = curve(records)
        seconds[name] = seconds_per_step(records)
    print(f"\nFast-ACVNet from scratch on generator v2, {args.steps} steps, batch {args.batch}, crops "
          f"{args.crop[0]}x{args.crop[1]}; median seconds per step: "
          + ", ".join(f"{name} {s:.2f}" for name, s in seconds.items()))
    print(side_by_side(curves))
    plot(curves, args.out / "curves.png")
    print(f"plot: {args.out / 'curves.png'}")


if __name__ == "__main__":
    main()
