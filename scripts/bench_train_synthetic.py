"""Benchmark (not a unit test): train Fast-ACVNet on the synthetic generator on the CPU.

Validation EPE on held-out synthetic pairs before and after a few hundred steps, the loss curve,
wall time and steps/s, all measured in this one run:

    .venv/bin/python scripts/bench_train_synthetic.py --steps 300
    .venv/bin/python scripts/bench_train_synthetic.py --steps 3 --crop 64 128 --val-pairs 2   # smoke
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from acvstereo.registry import create_model
from acvstereo.train.checks import validate_config
from acvstereo.train.config import load_config
from acvstereo.distributed import DistributedContext
from acvstereo.train.trainer import Trainer, run_training


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="fast_acvnet", help="registered model (default fast_acvnet)")
    parser.add_argument("--steps", type=int, default=300, help="training steps (default 300)")
    parser.add_argument("--batch", type=int, default=4, help="batch size (default 4)")
    parser.add_argument("--crop", type=int, nargs=2, default=(128, 256), metavar=("H", "W"))
    parser.add_argument("--val-pairs", type=int, default=16, help="held-out synthetic pairs (default 16)")
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--out", help="run folder (default: a temporary folder)")
    return parser.parse_args()


def bench_overrides(args: argparse.Namespace) -> list[str]:
    """The shipped synthetic config, shrunk to one complete stage of ``--steps`` steps."""
    height, width = args.crop
    return [
        f"model={args.model}",
        f"batch_size={args.batch}",
        f"stages=[{{name: full, epochs: 1, lr: {args.lr}}}]",
        f"steps_per_epoch={args.steps}",
        f"train_data.0.crop=[{height}, {width}]",
        f"train_data.0.options.n={args.steps * args.batch}",
        f"train_data.0.options.size=[{height + 32}, {width + 32}]",
        f"val_data.options.n={args.val_pairs}",
        f"val_data.options.size=[{height}, {width}]",
        "save_every_steps=0",
        f"log_every_steps={max(1, args.steps // 30)}",
    ]


def main() -> None:
    args = parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    config = validate_config(load_config("synthetic_fast_acvnet", bench_overrides(args)))
    out = Path(args.out or tempfile.mkdtemp(prefix="bench_train_"))
    torch.manual_seed(config.seed)  # the trainer seeds the same way, so this is its initial model
    initial = create_model(config.model, max_disp=config.max_disp)
    before = Trainer(config, out / "before", DistributedContext())
    epe_before = before.validate(initial)["epe"]

    started = time.perf_counter()
    result = run_training(config, out / "run")
    wall = time.perf_counter() - started
    epe_after = result["val"]["epe"]

    print(f"\nloss curve ({config.model}, batch {config.batch_size}, crops {args.crop[0]}x{args.crop[1]}):")
    for line in (out / "run" / "metrics.jsonl").read_text().splitlines():
        entry = json.loads(line)
        if entry.get("kind") == "train":
            print(f"  step {entry['step']:5d}  loss {entry['loss']:8.4f}  EPE {entry['epe']:7.3f}")
    steps = result["progress"]["global_step"]
    print(f"steps {steps}, wall {wall:.1f} s (incl. validation), {steps / wall:.3f} steps/s")
    print(f"val EPE on {args.val_pairs} held-out pairs: before {epe_before:.3f} -> after {epe_after:.3f} "
          f"(ratio after/before {epe_after / epe_before:.3f})")
    print(f"run folder: {out / 'run'}")


if __name__ == "__main__":
    main()
