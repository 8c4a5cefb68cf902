"""Turn the bundled-weights training run into the package's weights, model card and curve plot.

    .venv/bin/python scripts/export_bundled_weights.py runs/bundled_fast_acvnet

Reads ``best.ckpt`` of the run (best EPE on the first validation set: the held-out real scenes;
``last.ckpt`` with ``--last``), checks it loads strictly into the registered architecture, writes
``src/acvstereo/weights/<model>.safetensors`` atomically, scores it in fp32 (what users run) against
OpenCV StereoSGBM on the held-out real validation scenes and on the demo's Motorcycle pair (never
trained or tuned on), and writes the model card ``<model>.md`` and the curve ``<model>_curve.png``.
The run folder's ``init.json`` (``--record-warm-start MODEL``, which scripts/train_bundled_weights.sh
runs when a run starts from the committed weights) says how many steps those weights already had.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from safetensors import safe_open
from safetensors.torch import save_file

from acvstereo.checkpoint import read_checkpoint, read_state_dict
from acvstereo.data import StereoFolder
from acvstereo.demo import format_table, run_demo, score, sgbm_disparity
from acvstereo.predict import StereoMatcher
from acvstereo.registry import create_model
from acvstereo.train.config import config_from_dict

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "src" / "acvstereo" / "weights"
# Gaps longer than this between logged steps are pauses between working periods, not training.
PAUSE_S = 600
CURVE_COLUMNS = (("val", "real val"), ("val_motorcycle", "Motorcycle"), ("val_synthetic", "synthetic val"))
# The recipe's data mix over the fine-tuning run (step of the run it took effect, what), for the card:
# the run folder's config only holds the latest.
MIX_HISTORY = (
    (0, "75 % real, 25 % synthetic from the first-generation generator (v1, photometric off, 6-16 objects)"),
    (1800, "65 % real, 35 % synthetic from the second-generation generator (v2, defaults), which "
           "`scripts/compare_synthetic_generators.py` showed far better (docs/synthetic.md)"),
)


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="training run folder (has best.ckpt, metrics.jsonl)")
    parser.add_argument("--last", action="store_true", help="export last.ckpt instead of best.ckpt")
    parser.add_argument("--hardware", default="", help="extra hardware note for the card")
    parser.add_argument("--record-warm-start", metavar="MODEL",
                        help="only write RUN/init.json: the committed weights of MODEL that a fresh run starts from")
    return parser.parse_args()


def record_warm_start(run: Path, model: str) -> None:
    """``run/init.json``: how many steps the committed weights of ``model`` already had."""
    meta = weights_metadata(WEIGHTS_DIR / f"{model}.safetensors")
    run.mkdir(parents=True, exist_ok=True)
    record = {"total_steps": int(meta.get("total_steps", meta.get("steps", 0))), "weights": meta}
    (run / "init.json").write_text(json.dumps(record))


def write_safetensors(path: Path, state: dict[str, torch.Tensor], metadata: dict[str, str]) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        save_file({k: v.contiguous() for k, v in state.items()}, tmp, metadata=metadata)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def weights_metadata(path: Path) -> dict[str, str]:
    with safe_open(str(path), "pt") as handle:
        return handle.metadata() or {}


def read_records(run: Path) -> list[dict]:
    """The run's jsonl records; after a resume, records of a step already logged replace the old ones."""
    latest: dict[tuple, dict] = {}
    for line in (run / "metrics.jsonl").read_text().splitlines():
        if line.strip():
            entry = json.loads(line)
            latest[(entry.get("kind", entry.get("event")), entry.get("step"), entry.get("text"))] = entry
    return sorted(latest.values(), key=lambda r: (r.get("step") or 0, r.get("time", 0)))


def curve(records: list[dict]) -> dict[int, dict[str, dict]]:
    """step -> {validation label: metrics}."""
    labels = {label for label, _ in CURVE_COLUMNS}
    points: dict[int, dict[str, dict]] = {}
    for record in records:
        if record.get("kind") in labels:
            points.setdefault(record["step"], {})[record["kind"]] = record
    return dict(sorted(points.items()))


def curve_table(points: dict[int, dict[str, dict]], offset: int) -> str:
    head = "| step (total) | " + " | ".join(f"{name} EPE | {name} bad-2 %" for _, name in CURVE_COLUMNS) + " |"
    rows = [head, "|---:|" + "---:|" * 2 * len(CURVE_COLUMNS)]
    for step, sets in points.items():
        cells = []
        for label, _ in CURVE_COLUMNS:
            entry = sets.get(label, {})
            cells += [f"{entry.get('epe', float('nan')):.3f}", f"{entry.get('thres2', float('nan')):.2f}"]
        rows.append(f"| {step} ({step + offset}) | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def plot_curve(points: dict[int, dict[str, dict]], offset: int, sgbm: dict[str, float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(11, 4))
    steps = np.array(list(points)) + offset
    for axis, (metric, title) in zip(axes, (("epe", "EPE (px)"), ("thres2", "bad-2 (%)"))):
        for label, name in CURVE_COLUMNS:
            values = [points[s].get(label, {}).get(metric, np.nan) for s in points]
            axis.plot(steps, values, marker=".", label=name)
        for name, value in sgbm.items():
            if metric in value:
                axis.axhline(value[metric], linestyle="--", linewidth=1, color="grey")
                axis.annotate(f"SGBM {name}", (steps.min() if len(steps) else 0, value[metric]), fontsize=7)
        axis.set_xlabel("optimiser steps (total)")
        axis.set_title(title)
        axis.grid(alpha=0.3)
    axes[0].legend()
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


def training_hours(records: list[dict]) -> float:
    """Hours spent training: the sum of the gaps between logged steps, pauses excluded."""
    times = sorted(r["time"] for r in records if r.get("kind") == "train")
    gaps = np.diff(times)
    return float(gaps[gaps < PAUSE_S].sum() / 3600) if len(times) > 1 else 0.0


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown CPU"
    fields = dict(line.split(":", 1) for line in out.splitlines() if ":" in line)
    flags = fields.get("Flags", "")
    extras = [name for name, flag in (("AMX", "amx_bf16"), ("AVX-512-BF16", "avx512_bf16")) if flag in flags.split()]
    return f"{fields.get('Model name', '?').strip()}, {os.cpu_count()} cores ({', '.join(extras) or 'no AMX / AVX-512-BF16'})"


def score_real_scenes(config: dict, checkpoint: Path, model: str) -> tuple[list[dict], dict[str, float]]:
    """Ours (fp32) and SGBM on every scene of the first validation set; rows and the means."""
    data = config_from_dict(config).val_data[0]
    scenes = StereoFolder(data.root, **data.options)
    matcher = StereoMatcher(model, checkpoint=str(checkpoint))
    rows = []
    for index, sample in enumerate(scenes.samples):
        left, right, disparity, valid = scenes[index]
        left, right = ((x.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for x in (left, right))
        truth = np.where(valid.numpy(), disparity.numpy(), np.nan)
        started = time.perf_counter()
        ours = score(matcher.predict(left, right).disparity, truth, time.perf_counter() - started)
        started = time.perf_counter()
        max_disp = int(np.nanmax(truth) * 1.2) + 16
        classic = score(sgbm_disparity(left, right, max_disp=max_disp), truth, time.perf_counter() - started)
        rows.append({"scene": sample.name, "ours": ours, "sgbm": classic})
    means = {f"{who}_{metric}": float(np.mean([getattr(r[who], metric) for r in rows]))
             for who in ("ours", "sgbm") for metric in ("epe", "bad2")}
    return rows, means


def real_table(rows: list[dict], means: dict[str, float]) -> str:
    lines = ["| scene | ours EPE | ours bad-2 % | SGBM EPE | SGBM bad-2 % |", "|---|---:|---:|---:|---:|"]
    for row in rows:
        ours, sgbm = row["ours"], row["sgbm"]
        lines.append(f"| {row['scene']} | {ours.epe:.2f} | {ours.bad2:.1f} | {sgbm.epe:.2f} | {sgbm.bad2:.1f} |")
    lines.append(f"| **mean** | **{means['ours_epe']:.2f}** | **{means['ours_bad2']:.1f}** | "
                 f"{means['sgbm_epe']:.2f} | {means['sgbm_bad2']:.1f} |")
    return "\n".join(lines)


def main() -> None:
    args = parse_args()
    if args.record_warm_start:
        return record_warm_start(args.run, args.record_warm_start)
    source = args.run / ("last.ckpt" if args.last else "best.ckpt")
    checkpoint = read_checkpoint(source)
    model_name = checkpoint["model_name"]
    state = read_state_dict(source)
    create_model(model_name).load_state_dict(state, strict=True)
    steps = int(checkpoint.get("progress", {}).get("global_step", 0))
    init = json.loads((args.run / "init.json").read_text()) if (args.run / "init.json").is_file() else {}
    offset = int(init.get("total_steps", 0))
    target = WEIGHTS_DIR / f"{model_name}.safetensors"
    write_safetensors(target, state, {"model": model_name, "steps": str(steps), "total_steps": str(steps + offset),
                                      "source": source.name})
    records = read_records(args.run)
    points = curve(records)
    config = checkpoint["config"]
    demo = run_demo(Path(tempfile.mkdtemp(prefix="acvstereo-card-")), model=model_name, checkpoint=str(target))
    rows, means = score_real_scenes(config, target, model_name)
    sgbm_lines = {"Motorcycle": {"epe": demo["sgbm"]["epe"], "thres2": demo["sgbm"]["bad2"]},
                  "real val": {"epe": means["sgbm_epe"], "thres2": means["sgbm_bad2"]}}
    plot_curve(points, offset, sgbm_lines, WEIGHTS_DIR / f"{model_name}_curve.png")
    amp = config.get("amp", "none")
    card = CARD.format(
        model=model_name, steps=steps, total=steps + offset, offset=offset, source=source.name,
        hours=training_hours(records), hardware=f"{cpu_name()} {args.hardware}".strip(),
        precision={"none": "fp32", "auto": "bf16 autocast + channels-last (native bf16)"}.get(amp, f"{amp} autocast"),
        batch=config["batch_size"], mix="\n".join(f"   - from step {step:,}: {text}" for step, text in MIX_HISTORY
                                                   if step <= steps),
        curve=curve_table(points, offset), demo=format_table(demo),
        real=real_table(rows, means), val_scenes=", ".join(r["scene"] for r in rows),
        size_mb=target.stat().st_size / 1e6, config=yaml.safe_dump(config, sort_keys=False).strip(),
    )
    (WEIGHTS_DIR / f"{model_name}.md").write_text(card)
    print(card)


CARD = """# Bundled weights: `{model}`

`acvstereo/weights/{model}.safetensors` ({size_mb:.1f} MB) — used by `StereoMatcher()`, `acvstereo
predict` and `acvstereo demo` when no checkpoint is given. Written by
`scripts/export_bundled_weights.py` (this card, the numbers and `{model}_curve.png` included).

## How they were trained

1. **Synthetic pre-training** ({offset} steps, earlier working periods): the built-in generator
   (`acvstereo.data.synthetic`, exact disparity and occlusion; textures from scikit-image's
   photographs — never the Motorcycle pair — and procedural patterns), attention-only stage then
   complete, from a random backbone (no ImageNet weights offline).
2. **Real + synthetic fine-tuning** ({steps} steps, this run, warm-started from those weights with a
   fresh optimiser; shipped config `bundled_fast_acvnet`, below): batch {batch}, random crops with
   scale jitter, vertical flips and mild camera colour jitter; samples from
   `../shared/data/real_train/` minus the validation scenes, mixed with synthetic ones:
{mix}

- **Total:** {total} optimiser steps; exported from `{source}` (best EPE on the real validation scenes).
- **Wall time of the fine-tuning:** {hours:.2f} h on {hardware}, {precision}.
- **Reproduce / continue:** `scripts/train_bundled_weights.sh` (resumable; without a run folder it
  warm-starts from these weights).

### Real training data and its licences

Middlebury 2001 / 2005 / 2006 / 2014 (quarter resolution) and one ETH3D two-view scene, as listed in
`../shared/data/real_train/README.md`. Middlebury data may be used and published with citation of the
dataset papers (Scharstein et al., GCPR 2014; Scharstein & Pal, CVPR 2007; Hirschmüller & Scharstein,
CVPR 2007; Scharstein & Szeliski, IJCV 2002); ETH3D is CC BY-NC-SA 4.0 (Schöps et al., CVPR 2017).
**These weights inherit those terms** (non-commercial share-alike through the ETH3D scene).
Held out of training, for validation: {val_scenes}. The demo's Motorcycle pair (Middlebury 2014)
is only evaluated, never trained or tuned on.

## Demo: Middlebury 2014 "Motorcycle" (scikit-image's copy, 741×500), fp32

Scored over every pixel with finite ground truth; SGBM's holes filled from the left.

```
{demo}
```

## Held-out real validation scenes, fp32 (full images, all pixels with ground truth)

{real}

## Curve

Validation during training (bf16 autocast, so within ~0.05 px of the fp32 numbers above); steps of
this run, with the total in brackets. `{model}_curve.png` plots it with SGBM's level dashed.

![curve]({model}_curve.png)

{curve}

## Config of the fine-tuning run

A synthetic dataset without a `generator` key comes from a run started before the generator was
versioned: it is the first-generation generator (`generator: v1`).

```yaml
{config}
```
"""


if __name__ == "__main__":
    main()
