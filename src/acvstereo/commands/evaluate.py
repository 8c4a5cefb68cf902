"""``acvstereo evaluate``: a model on a benchmark with its protocol; table, per-image CSV, JSON."""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

from ..checkpoint import resolve_checkpoint
from ..data.benchmarks import MIDDLEBURY_RESOLUTIONS
from ..errors import InputError
from ..evaluation import PROTOCOLS, evaluate
from ..outputs import positive_number
from ..predict import DEFAULT_MODEL
from ..registry import create_model


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "evaluate", help="evaluate a model on a benchmark (Scene Flow, KITTI, Middlebury, ETH3D, folder)",
        description="Evaluate a model with the benchmark's input convention and metrics. Prints the "
                    "paper's columns (per-image mean as the reference, and pixel-weighted). Existing "
                    "output files are kept unless --overwrite. Under `torchrun --nproc_per_node N -m "
                    "acvstereo evaluate ...` each process scores every N-th image and rank 0 reports the "
                    "single-process numbers.",
    )
    parser.add_argument("--dataset", required=True, choices=sorted(PROTOCOLS), help="benchmark")
    parser.add_argument("--root", required=True, help="dataset root (folder: a folder or a list file)")
    parser.add_argument("--split", help="split (default: sceneflow test, KITTI val, middlebury training, eth3d train)")
    parser.add_argument("--resolution", choices=MIDDLEBURY_RESOLUTIONS,
                        help="Middlebury only: the MiddEval3 resolution, F full, H half (default: the "
                             "paper's protocol) or Q quarter")
    parser.add_argument("--model", default=DEFAULT_MODEL,
                        help=f"registered model name (default {DEFAULT_MODEL}: the bundled weights)")
    parser.add_argument("--checkpoint",
                        help="checkpoint file, released format or ours (default: the model's bundled weights)")
    parser.add_argument("--max-disp", type=int, default=192, help="maximum disparity (default 192)")
    parser.add_argument("--scale", default="1.0",
                        help="match every pair resized by this factor, as predict --scale (e.g. 1.5 for small "
                             "pairs; padding benchmarks only); scored against the ground truth as it is")
    parser.add_argument("--limit", type=int, help="evaluate the first N images only")
    parser.add_argument("--csv", metavar="PATH", help="write per-image metrics as CSV")
    parser.add_argument("--json", metavar="PATH", help="write the aggregate metrics as JSON")
    parser.add_argument("--save-dir", metavar="DIR", help="write predictions (KITTI: disp_0/NNNNNN_10.png)")
    parser.add_argument("--threads", type=int, help="CPU threads for torch")
    parser.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1, … (default cpu)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing output files")
    parser.set_defaults(func=run)


def _check_outputs(args: argparse.Namespace) -> None:
    if args.limit is not None and args.limit < 1:
        raise InputError(f"--limit must be at least 1, got {args.limit}")
    if args.threads is not None and args.threads < 1:
        raise InputError(f"--threads must be at least 1, got {args.threads}")
    args.scale = positive_number(args.scale, "--scale")
    if args.resolution and args.dataset != "middlebury":
        raise InputError(f"--resolution is for --dataset middlebury only, not {args.dataset}")
    for option, path in (("--csv", args.csv), ("--json", args.json)):
        if path and Path(path).exists() and not args.overwrite:
            raise InputError(f"{option} file already exists: {path} (pass --overwrite to replace it)")


def run(args: argparse.Namespace) -> int:
    from ..distributed import init_inference, shutdown_distributed

    _check_outputs(args)
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        device = torch.device(args.device)
    except RuntimeError:
        raise InputError(f"unknown --device {args.device!r}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"--device {args.device} asked for, but CUDA is not available")
    checkpoint = resolve_checkpoint(args.model, args.checkpoint)
    context, device_name = init_inference(args.device)
    try:
        model = create_model(args.model, max_disp=args.max_disp, checkpoint=checkpoint).to(device_name)
        options = {"resolution": args.resolution} if args.resolution else {}
        result = evaluate(model, args.dataset, args.root, args.split, max_disp=args.max_disp, limit=args.limit,
                          save_dir=args.save_dir, overwrite=args.overwrite, dataset_kwargs=options,
                          context=context, scale=args.scale)
    finally:
        shutdown_distributed()
    if not context.is_main:
        return 0
    result.meta["checkpoint"] = str(checkpoint)
    if context.distributed:
        result.meta["processes"] = context.world_size
    print(result.table())
    if args.csv:
        result.write_csv(args.csv)
    if args.json:
        result.write_json(args.json)
    return 0
