"""``acvstereo list-models`` and ``acvstereo info CKPT``: what is registered, and what a checkpoint holds."""
from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    listing = subparsers.add_parser("list-models", help="list the registered models",
                                    description="List the registered models and whether weights are bundled.")
    listing.add_argument("pattern", nargs="?", help="glob filter, e.g. 'fast*'")
    listing.set_defaults(func=run_list)
    info = subparsers.add_parser("info", help="describe a checkpoint file",
                                 description="Detect a checkpoint's architecture; count its parameters.")
    info.add_argument("checkpoint", metavar="CKPT", help="checkpoint file (.ckpt/.pth/.pt/.safetensors)")
    info.set_defaults(func=run_info)


def run_list(args: argparse.Namespace) -> int:
    from ..checkpoint import bundled_checkpoint
    from ..registry import list_models, model_entry

    names = list_models(args.pattern)
    width = max((len(name) for name in names), default=4)
    print(f"{'name':<{width}}  multiple  weights  description")
    for name in names:
        entry = model_entry(name)
        bundled = "bundled" if bundled_checkpoint(name).is_file() else "-"
        print(f"{name:<{width}}  {entry.input_multiple:>8}  {bundled:<7}  {entry.description}")
    return 0


def count_parameters(state: dict) -> int:
    """Learnable values in a state dict: every floating tensor except BatchNorm running statistics."""
    statistics = ("running_mean", "running_var", "num_batches_tracked")
    return sum(t.numel() for k, t in state.items() if t.is_floating_point() and not k.endswith(statistics))


def run_info(args: argparse.Namespace) -> int:
    from ..checkpoint import detect_architecture, read_checkpoint, read_state_dict, released_layout

    path = Path(args.checkpoint)
    checkpoint = read_checkpoint(path)
    state = read_state_dict(path)
    architecture = detect_architecture(state)
    layout = released_layout(checkpoint["model"])
    print(f"file:          {path} ({path.stat().st_size / 2**20:.1f} MiB)")
    print(f"architecture:  {architecture or 'unknown (matches no registered model)'}")
    if layout:
        added = len(state) - len(checkpoint["model"])
        counters = f"; {added} missing BatchNorm counters set to 0" if added else ""
        print(f"key layout:    the authors' released {layout} (renamed to ours when loaded{counters})")
    print(f"parameters:    {count_parameters(state):,}")
    print(f"tensors:       {len(checkpoint['model'])}")
    print(f"epoch:         {checkpoint.get('epoch', 'not recorded')}")
    # A released {'state_dict': ...} file's state dict is also read as its 'model' entry.
    others = sorted(k for k in checkpoint if k not in ("model", "epoch") and checkpoint[k] is not checkpoint["model"])
    print(f"other entries: {', '.join(others) or 'none'}")
    return 0
