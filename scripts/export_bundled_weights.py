"""Turn a finished synthetic training run into the package's bundled weights and model card.

    .venv/bin/python scripts/export_bundled_weights.py runs/bundled_fast_acvnet

Reads ``best.ckpt`` of the run (best synthetic validation EPE of the last stage; ``last.ckpt`` with
``--last``), checks it loads strictly into the registered architecture, writes
``src/acvstereo/weights/<model>.safetensors`` atomically, scores it with the demo (held-out real
pair, never seen in training or tuning) and writes ``src/acvstereo/weights/<model>.md``, the model card.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import tempfile
from pathlib import Path

import torch
import yaml
from safetensors.torch import save_file

from acvstereo.checkpoint import read_checkpoint, read_state_dict
from acvstereo.demo import format_table, run_demo
from acvstereo.registry import create_model

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "src" / "acvstereo" / "weights"


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="training run folder (has best.ckpt, metrics.jsonl)")
    parser.add_argument("--last", action="store_true", help="export last.ckpt instead of best.ckpt")
    parser.add_argument("--hardware", default="", help="extra hardware note for the card")
    return parser.parse_args()


def write_safetensors(path: Path, state: dict[str, torch.Tensor], metadata: dict[str, str]) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        save_file({k: v.contiguous() for k, v in state.items()}, tmp, metadata=metadata)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def read_records(run: Path) -> list[dict]:
    lines = (run / "metrics.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines if line.strip()]


def curve_table(records: list[dict]) -> str:
    rows = ["| step | val EPE (px) | val D1 (%) |", "|---:|---:|---:|"]
    for record in records:
        if record.get("kind") == "val":
            rows.append(f"| {record['step']} | {record.get('epe', float('nan')):.3f} | "
                        f"{record.get('d1', float('nan')):.2f} |")
    return "\n".join(rows)


def wall_hours(records: list[dict]) -> float:
    times = [r["time"] for r in records if "time" in r]
    return (max(times) - min(times)) / 3600 if times else float("nan")


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return platform.processor() or "unknown CPU"
    fields = dict(line.split(":", 1) for line in out.splitlines() if ":" in line)
    return f"{fields.get('Model name', '?').strip()}, {os.cpu_count()} cores"


def main() -> None:
    args = parse_args()
    source = args.run / ("last.ckpt" if args.last else "best.ckpt")
    checkpoint = read_checkpoint(source)
    model_name = checkpoint["model_name"]
    state = read_state_dict(source)
    create_model(model_name).load_state_dict(state, strict=True)
    progress = checkpoint.get("progress", {})
    steps = int(progress.get("global_step", 0))
    target = WEIGHTS_DIR / f"{model_name}.safetensors"
    write_safetensors(target, state, {"model": model_name, "steps": str(steps), "source": source.name})
    records = read_records(args.run)
    table = run_demo(Path(tempfile.mkdtemp(prefix="acvstereo-card-")), model=model_name, checkpoint=str(target))
    config = (args.run / "config.yaml").read_text() if (args.run / "config.yaml").is_file() else ""
    amp = (yaml.safe_load(config) or {}).get("amp", "none") if config else "none"
    card = CARD.format(
        model=model_name, steps=steps, source=source.name, hours=wall_hours(records),
        precision="fp32" if amp == "none" else f"{amp} autocast",
        hardware=f"{cpu_name()} {args.hardware}".strip(), curve=curve_table(records),
        demo=format_table(table), size_mb=target.stat().st_size / 1e6, config=config.strip(),
    )
    (WEIGHTS_DIR / f"{model_name}.md").write_text(card)
    print(card)


CARD = """# Bundled weights: `{model}`

`acvstereo/weights/{model}.safetensors` ({size_mb:.1f} MB) — used by `StereoMatcher()`, `acvstereo
predict` and `acvstereo demo` when no checkpoint is given.

- **Data:** only the built-in synthetic generator (`acvstereo.data.synthetic`: textured slanted planes,
  polygons, ellipses and thin structures rendered with exact disparity and occlusion; textures are
  scikit-image's photographs — never the Motorcycle stereo pair — and procedural patterns). No real
  stereo data, no ImageNet-pretrained backbone.
- **Training:** our trainer (`acvstereo train`) with the shipped config `bundled_fast_acvnet` (below),
  {steps} optimiser steps, exported from `{source}`.
- **Wall time:** {hours:.2f} h on {hardware}, {precision}.
- **Reproduce:** `scripts/train_bundled_weights.sh` then this export script.

## Synthetic validation curve (held-out synthetic pairs)

{curve}

## Demo: Middlebury 2014 "Motorcycle" (scikit-image's copy, 741×500), never used in training or tuning

Scored over every pixel with finite ground truth; SGBM's holes filled from the left.

```
{demo}
```

## What limits these weights

A few hundred CPU steps on synthetic scenes only, a randomly initialised backbone (no ImageNet
weights offline), no real-image fine-tuning. The architecture and loader are the released ones:
for real accuracy use the authors' Scene Flow / KITTI checkpoints.

## Config

```yaml
{config}
```
"""


if __name__ == "__main__":
    main()
