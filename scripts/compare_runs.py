"""Validation of training runs side by side: per validation set and step, from each run's latest start.

For arms forked from one checkpoint (same seed, same data order) that differ in one setting, e.g. the
bundled recipe with and without ``freeze_bn`` and frozen backbone blocks:

    .venv/bin/python scripts/compare_runs.py runs/bundled_fast_acvnet runs/arm_frozen \\
        --names "today's trainer" "frozen BN + backbone to 1/4" --metric thres2 --png curve.png

Prints a markdown table (one row per step, a column per run and validation set; the first set, logged
as ``val``, under its label in the run's ``config.yaml``) and, with ``--png``, draws one panel per
validation set. Records come from ``metrics.jsonl``: for each run those written
after its latest ``start`` event, so earlier segments of a resumed run folder do not mix in.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import yaml  # noqa: E402

from acvstereo.train.lineage import read_run_records  # noqa: E402


def first_label(run: Path) -> str:
    """The label of the run's first validation set, logged as plain ``val``."""
    config = yaml.safe_load((run / "config.yaml").read_text()) if (run / "config.yaml").is_file() else {}
    first = (config.get("val_data") or [{}])[0]
    return first.get("label") or "val"


def latest_validations(run: Path, metric: str) -> dict[str, dict[int, float]]:
    """Validation set label -> step -> ``metric``, from the records after the run's latest start."""
    records = read_run_records(run)
    starts = [index for index, record in enumerate(records) if record.get("event") == "start"]
    first, curves = first_label(run), {}
    for record in records[starts[-1] if starts else 0:]:
        kind = record.get("kind", "")
        if kind.startswith("val") and metric in record:
            label = kind[4:] or first
            curves.setdefault(label, {})[record["step"]] = record[metric]
    return curves


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (with metrics.jsonl)")
    parser.add_argument("--names", nargs="+", help="a name per run (default: the folder names)")
    parser.add_argument("--metric", default="thres2", help="epe, d1, thres1..thres5 (default thres2)")
    parser.add_argument("--png", type=Path, help="also draw the curves here")
    args = parser.parse_args()
    names = args.names or [run.name for run in args.runs]
    if len(names) != len(args.runs):
        parser.error(f"{len(args.runs)} runs but {len(names)} names")
    missing = [str(run) for run in args.runs if not (run / "metrics.jsonl").is_file()]
    if missing:
        parser.error(f"no metrics.jsonl in {', '.join(missing)}")
    curves = {name: latest_validations(run, args.metric) for name, run in zip(names, args.runs)}
    labels = sorted({label for curve in curves.values() for label in curve})
    steps = sorted({step for curve in curves.values() for label in curve.values() for step in label})
    columns = [(name, label) for label in labels for name in names]
    print(f"| step | {' | '.join(f'{label}: {name}' for name, label in columns)} |")
    print(f"|---:|{'---:|' * len(columns)}")
    for step in steps:
        cells = [curves[name].get(label, {}).get(step) for name, label in columns]
        print(f"| {step:,} | {' | '.join('-' if c is None else f'{c:.2f}' for c in cells)} |")
    if args.png:
        draw(curves, labels, args.metric, args.png)


def draw(curves: dict[str, dict[str, dict[int, float]]], labels: list[str], metric: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(labels), figsize=(3.2 * len(labels), 3), squeeze=False)
    for axis, label in zip(axes[0], labels):
        for name, curve in curves.items():
            points = sorted(curve.get(label, {}).items())
            axis.plot([s for s, _ in points], [v for _, v in points], marker="o", label=name)
        axis.set_title(label)
        axis.set_xlabel("step")
        axis.set_ylabel(metric)
    axes[0][0].legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
