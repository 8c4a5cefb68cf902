"""``acvstereo profile MODEL`` / ``--all``: parameters, FLOPs, peak memory and per-stage runtime."""
from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "profile", help="parameters, FLOPs, memory and runtime breakdown of a model",
        description="Profile registered models with random weights: parameters, FLOPs (FlopCounterMode "
                    "and the paper tables' MAC convention), peak CUDA memory and the runtime of feature "
                    "extraction, cost volume construction, aggregation and disparity prediction.",
    )
    parser.add_argument("model", nargs="?", help="registered model name (see list-models)")
    parser.add_argument("--all", action="store_true", help="profile every registered model")
    parser.add_argument("--size", default="512x960", help="input HxW (default 512x960, the paper's)")
    parser.add_argument("--device", default="cpu", help="torch device for the timing (default cpu)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs after one warm-up (default 3)")
    parser.add_argument("--no-timing", action="store_true", help="only count parameters and FLOPs")
    parser.add_argument("--json", metavar="PATH", help="also write the profiles as JSON (new file)")
    parser.add_argument("--force", action="store_true", help="let --json replace an existing file")
    parser.set_defaults(func=run)


def _check_args(args: argparse.Namespace) -> None:
    if bool(args.model) == bool(args.all):
        raise ValueError("give a MODEL or --all (not both)")
    if args.repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {args.repeats}")
    if args.json and Path(args.json).exists() and not args.force:
        raise FileExistsError(f"{args.json} exists; pass --force to replace it")


def _format_row(profile) -> str:
    stages = "  ".join(f"{profile.stage_ms.get(stage, float('nan')):9.1f}" for stage in _stage_names())
    memory = "-" if profile.peak_memory_bytes is None else f"{profile.peak_memory_bytes / 2**20:.0f}"
    total = "-" if profile.total_ms is None else f"{profile.total_ms:.1f}"
    return (f"{profile.model:<20} {profile.parameters / 1e6:8.3f} {profile.flops / 1e9:9.1f} "
            f"{profile.paper_macs / 1e9:9.1f} {memory:>8}  {stages}  {total:>9}")


def _stage_names() -> tuple[str, ...]:
    from ..profiling import STAGE_NAMES

    return STAGE_NAMES


def _write_json(path: str, rows: list[dict]) -> None:
    """Atomic write: a temporary file in the target folder, renamed over the target."""
    target = Path(path)
    handle, temporary = tempfile.mkstemp(dir=target.parent or Path("."), prefix=f".{target.name}.")
    with os.fdopen(handle, "w") as stream:
        json.dump(rows, stream, indent=2)
    os.replace(temporary, target)


def run(args: argparse.Namespace) -> int:
    import torch

    from ..profiling import parse_size, profile_model
    from ..registry import list_models, model_entry

    _check_args(args)
    height, width = parse_size(args.size)
    names = list_models() if args.all else [model_entry(args.model).name]
    torch.device(args.device)  # a clear error for a malformed device string
    header = "  ".join(f"{stage[:9]:>9}" for stage in _stage_names())
    print(f"{'model':<20} {'params M':>8} {'GFLOPs':>9} {'paper GMAC':>9} {'peak MiB':>8}  {header}  {'total ms':>9}")
    rows = []
    for name in names:
        profile = profile_model(name, height, width, device=args.device, timing=not args.no_timing,
                                repeats=args.repeats)
        print(_format_row(profile), flush=True)
        rows.append(profile.to_dict())
    if args.json:
        _write_json(args.json, rows)
    return 0
