"""Equal-budget comparison of the synthetic generators (issue 14's acceptance test; not a unit test).

Fast-ACVNet is trained from scratch for the same steps, config and seed on each generator (an
attention-only stage for the first fifth of the steps, then complete, as the released recipe), and
evaluated on the held-out real validation scenes of the bundled recipe and on the demo's Motorcycle
pair (evaluation only). Prints one table; each run's folder keeps its curve:

    .venv/bin/python scripts/compare_synthetic_generators.py --steps 1000 --out runs/compare_generators
    .venv/bin/python scripts/compare_synthetic_generators.py --steps 1000 --device cuda --batch 16   # GPU
    .venv/bin/python scripts/compare_synthetic_generators.py --steps 4 --batch 1 --crop 64 128      # smoke
"""
from __future__ import annotations

import argparse
from pathlib import Path

from acvstereo.demo import save_motorcycle_folder
from acvstereo.train.config import load_config
from acvstereo.train.trainer import run_training

GENERATORS = ("v1", "v2")


def run_arguments(description: str, *, steps: int, batch: int, out: str) -> argparse.Namespace:
    """The options of a from-scratch comparison run (what :func:`overrides` reads)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--steps", type=int, default=steps,
                        help=f"optimiser steps per run, a multiple of 5 (default {steps})")
    parser.add_argument("--batch", type=int, default=batch)
    parser.add_argument("--crop", type=int, nargs=2, default=(256, 384), metavar=("H", "W"))
    parser.add_argument("--device", default="auto")
    parser.add_argument("--real", default="../shared/data/real_train", help="the real_train folder")
    parser.add_argument("--out", type=Path, default=Path(out))
    return parser.parse_args()


def overrides(args: argparse.Namespace, generator: str, motorcycle: Path) -> list[str]:
    """The bundled recipe's model, validation sets and precision, trained from scratch on one
    generator only (no real images, no warm start)."""
    height, width = args.crop
    epoch = max(1, args.steps // 5)  # one epoch of attention only, four complete
    synthetic = (f"{{name: synthetic, crop: [{height}, {width}], camera_jitter: 0.5, options: {{n: 1000000, "
                 f"size: [{height + 32}, {width + 32}], max_disp: 128, seed: 0, generator: {generator}}}}}")
    return [
        "init_checkpoint=null", f"batch_size={args.batch}", f"device={args.device}", "save_every_steps=0",
        f"train_data=[{synthetic}]", f"steps_per_epoch={epoch}",
        f"val_data.0.root={args.real}", f"val_data.1.root={motorcycle}",
        "stages=[{name: attention, epochs: 1, lr: 0.001, attention_only: true, loss_weights: [1.0, 0.3]},"
        " {name: full, epochs: 4, lr: 0.001, loss_weights: [1.0, 0.3, 0.5, 0.3]}]",
        "val_every_epochs=4", "log_every_steps=25",
    ]


def main() -> None:
    args = run_arguments(__doc__.splitlines()[0], steps=1000, batch=4, out="runs/compare_generators")
    motorcycle = save_motorcycle_folder(args.out / "motorcycle")
    rows = []
    for generator in GENERATORS:
        config = load_config("bundled_fast_acvnet", overrides(args, generator, motorcycle))
        result = run_training(config, args.out / generator, resume="auto")
        rows.append((generator, result["val_all"]))
    print(f"\nFast-ACVNet from scratch, {args.steps} steps, batch {args.batch}, crops {args.crop[0]}x{args.crop[1]}:")
    print("| generator | real val EPE | real val bad-2 % | Motorcycle EPE | Motorcycle bad-2 % |")
    print("|---|---:|---:|---:|---:|")
    for generator, val in rows:
        real, moto = val["val"], val["val_motorcycle"]
        print(f"| {generator} | {real['epe']:.2f} | {real['thres2']:.1f} | {moto['epe']:.2f} | {moto['thres2']:.1f} |")


if __name__ == "__main__":
    main()
