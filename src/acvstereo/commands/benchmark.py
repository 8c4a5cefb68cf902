"""``acvstereo benchmark``: time, memory, stages and GFLOP/s of the exact, fast and ONNX paths."""
from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "benchmark", help="benchmark inference paths (exact fp32, fp32-fast, bf16, onnxruntime)",
        description="Time eval forwards of each path in a fresh subprocess (warm-up, median, spread, peak "
                    "RSS, per-stage breakdown, GFLOP/s against a matmul ceiling measured in the same run) "
                    "and report each as a ratio to the exact fp32 path.",
    )
    parser.add_argument("--model", required=True, help="registered model name(s), comma-separated")
    parser.add_argument("--size", default="384x1248", help="input HxW (default 384x1248)")
    parser.add_argument("--threads", type=int, default=2, help="CPU threads (default 2)")
    parser.add_argument("--precision", default="fp32,fp32-fast,bf16",
                        help="comma-separated: fp32, fp32-fast, bf16, fp16 (exact fp32 always runs)")
    parser.add_argument("--backend", default="torch", help="comma-separated: torch, onnxruntime")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs after one warm-up (default 5)")
    parser.add_argument("--checkpoint", help="weights to load (default: seeded random weights)")
    parser.add_argument("--json", required=True, metavar="PATH", help="write the report here (new file)")
    parser.add_argument("--overwrite", action="store_true", help="let --json replace an existing file")
    parser.set_defaults(func=run)


def _names(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..benchmark import format_table, run_benchmark, write_json
    from ..precision import PRECISIONS
    from ..profiling import parse_size
    from ..registry import model_entry

    models = _names(args.model)
    for name in models:
        model_entry(name)
    precisions = _names(args.precision)
    bad = [p for p in precisions if p not in PRECISIONS]
    if bad:
        raise ValueError(f"unknown precision(s) {', '.join(bad)}; choose from {', '.join(PRECISIONS)}")
    height, width = parse_size(args.size)
    target = Path(args.json)
    if target.exists() and not args.overwrite:
        raise FileExistsError(f"{target} exists; pass --overwrite to replace it")
    report = run_benchmark(models, height, width, args.threads, precisions=precisions,
                           backends=_names(args.backend), repeats=args.repeats, checkpoint=args.checkpoint)
    write_json(report, target, overwrite=args.overwrite)
    print(format_table(report))
    print(f"wrote {target}")
    return 0
