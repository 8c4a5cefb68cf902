"""``acvstereo benchmark``: time, memory, stages and GFLOP/s of the exact, fast and ONNX paths;
with ``--train``, the seconds of one full training step."""
from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "benchmark", help="benchmark inference paths (exact fp32, fp32-fast, bf16, onnxruntime)",
        description="Time eval forwards of each path in a fresh subprocess (warm-up, median, spread, peak "
                    "RSS, per-stage breakdown, GFLOP/s against a matmul ceiling measured in the same run) "
                    "and report each as a ratio to the exact fp32 path. With --train: the median seconds "
                    "of a full training step (forward, loss, backward, optimiser) on a batch in memory.",
    )
    parser.add_argument("--train", action="store_true", help="time training steps instead of inference")
    parser.add_argument("--batch", type=int, default=2, help="--train: batch size (default 2)")
    parser.add_argument("--data", metavar="CONFIG",
                        help="--train: also train on this training config's data mix through its loader "
                             "(e.g. bundled_fast_acvnet) and report the share of the step spent waiting for data")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="--train: a training-config value of the timed step, e.g. --set freeze_bn=true "
                             "--set 'frozen_modules=[feature.block0]'")
    parser.add_argument("--model", required=True, help="registered model name(s), comma-separated")
    parser.add_argument("--size", default="384x1248", help="input HxW (default 384x1248)")
    parser.add_argument("--threads", type=int, default=2, help="CPU threads (default 2)")
    parser.add_argument("--precision", default=None,
                        help="comma-separated: fp32, fp32-fast, bf16, fp16 (exact fp32 always runs; default "
                             "fp32,fp32-fast,bf16); --train: one of fp32, auto, bf16, fp16 (default auto: "
                             "bf16 + channels-last where native, else fp32)")
    parser.add_argument("--backend", default="torch", help="comma-separated: torch, onnxruntime")
    parser.add_argument("--repeats", type=int, default=5,
                        help="timed runs after one warm-up (default 5; --train: at least 4)")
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
    if args.train:
        return _run_train(args, models)
    if args.overrides:
        raise ValueError("--set is an option of --train (training-config values of the timed step)")
    precisions = _names(args.precision or "fp32,fp32-fast,bf16")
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


def _run_train(args: argparse.Namespace, models: list[str]) -> int:
    from pathlib import Path

    from ..benchmark import write_json
    from ..profiling import parse_size
    from ..train.step_benchmark import benchmark_train_step

    if len(models) != 1:
        raise ValueError("--train times one model at a time")
    if args.repeats < 4:
        raise ValueError(f"--train needs --repeats >= 4 (a median of a few steps), got {args.repeats}")
    height, width = parse_size(args.size)
    target = Path(args.json)
    if target.exists() and not args.overwrite:
        raise FileExistsError(f"{target} exists; pass --overwrite to replace it")
    report = benchmark_train_step(models[0], args.batch, height, width, args.threads,
                                  precision=args.precision or "auto", repeats=args.repeats, data=args.data,
                                  overrides=args.overrides)
    write_json(report, target, overwrite=args.overwrite)
    options = "".join(f", {item}" for item in report["overrides"])
    print(f"{report['model']} training step, batch {report['batch']}, {height}x{width}, {report['threads']} "
          f"threads, {report['precision_note']}{options}: median {report['train_step_s']:.3f} s "
          f"({report['steps_per_s']:.3f} steps/s) over {len(report['times_s'])} steps on {report['hardware']}; "
          f"per step {report['page_faults_per_step']:,.0f} page faults, {report['kernel_s_per_step']:.2f} s in the kernel")
    print(format_split(report["split"]))
    if args.data:
        print(f"on the data of {args.data} ({report['num_workers']} loader worker(s)): median "
              f"{report['loaded_step_s']:.3f} s a step, {report['loaded_wall_s_per_step']:.3f} s of wall time "
              f"a step with the waits, {100 * report['data_wait_fraction']:.1f} % of it waiting for data")
    print(f"wrote {target}")
    return 0


def format_split(split: dict) -> str:
    """The per-stage split of a training step as a small table (milliseconds)."""
    stages = [name for name in split["backward_ms"] if split["forward_ms"].get(name, 0) or split["backward_ms"][name]]
    rows = [f"{'ms':<12} {'forward':>8} {'backward':>8}"]
    rows += [f"{name:<12} {split['forward_ms'].get(name, 0.0):8.0f} {split['backward_ms'][name]:8.0f}" for name in stages]
    rows.append(f"{'optimizer':<12} {split['optimizer_ms']:8.0f}   (rest: loss, clipping, unmarked parts "
                f"{split['rest_ms']:.0f})")
    return "\n".join(rows)
