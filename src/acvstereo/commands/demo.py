"""``acvstereo demo``: bundled weights vs OpenCV SGBM on the real Middlebury "Motorcycle" pair."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..predict import DEFAULT_MODEL


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo", help="run the bundled model on a real stereo pair and compare with OpenCV SGBM",
        description="Match Middlebury 'Motorcycle' (shipped by scikit-image, never used in training) with "
                    "the bundled weights and OpenCV StereoSGBM; write maps and a figure; print EPE/bad-2.",
    )
    parser.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    parser.add_argument("--model", default=DEFAULT_MODEL, help="registered model name")
    parser.add_argument("--checkpoint", help="weights to use instead of the bundled ones")
    parser.add_argument("--scale", type=float, default=1.0, help="resize the pair first (e.g. 0.5)")
    parser.add_argument("--precision", default="fp32", choices=("fp32", "fp32-fast", "bf16"))
    parser.add_argument("--json", type=Path, help="also write the score table as JSON here")
    parser.add_argument("--overwrite", action="store_true", help="replace existing output files")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..demo import format_table, json_report, run_demo

    table = run_demo(args.out, model=args.model, checkpoint=args.checkpoint, scale=args.scale,
                     precision=args.precision, overwrite=args.overwrite)
    print(format_table(table))
    print(f"outputs written to {args.out}/ (figure.png: left | ours | SGBM | ground truth)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json_report(table) + "\n")
    return 0
