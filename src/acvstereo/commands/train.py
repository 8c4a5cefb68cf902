"""``acvstereo train``: run a YAML training config (a file or a shipped name), optionally under torchrun."""
from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train", help="train a model from a YAML config",
        description="Train from a YAML config (a path or a shipped config name). Multi-process: "
                    "torchrun --nproc_per_node=N -m acvstereo train --config ...",
    )
    parser.add_argument("--config", metavar="FILE|NAME",
                        help="config file or shipped config name (default with --resume PATH: the "
                             "config stored in that checkpoint)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value, e.g. --set batch_size=8 --set stages.0.epochs=2")
    parser.add_argument("--resume", metavar="PATH|auto",
                        help="continue from a training checkpoint; 'auto' continues OUT/last.ckpt if any")
    parser.add_argument("--out", metavar="DIR", help="run folder (default: the config's out_dir)")
    parser.add_argument("--list-configs", action="store_true", help="list the shipped configs and exit")
    parser.set_defaults(func=run)


def _config_of_checkpoint(path: str, overrides: list[str]):
    from ..checkpoint import read_checkpoint
    from ..train.config import ConfigError, apply_overrides, config_from_dict

    stored = read_checkpoint(path).get("config")
    if not isinstance(stored, dict):
        raise ConfigError(f"{path} stores no training config; pass --config")
    return config_from_dict(apply_overrides(stored, overrides))


def run(args: argparse.Namespace) -> int:
    from ..extras import require
    from ..train.config import ConfigError, load_config, shipped_configs
    from ..train.trainer import run_training

    if args.list_configs:
        print("\n".join(shipped_configs()))
        return 0
    require("train", "acvstereo train")
    if args.config:
        config = load_config(args.config, args.overrides)
    elif args.resume and args.resume != "auto":
        config = _config_of_checkpoint(args.resume, args.overrides)
    else:
        raise ConfigError("--config is required (or --resume with a checkpoint path)")
    run_training(config, args.out, args.resume)
    return 0
