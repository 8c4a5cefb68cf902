"""The ``acvstereo`` command: a thin dispatcher over ``acvstereo.commands.<name>`` modules.

Each command module defines ``register(subparsers)`` (adds its parser and sets ``func``).
User errors print one line to stderr and exit with status 2; ``--debug`` shows the traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from .checkpoint import CheckpointError
from .errors import AcvStereoError

# Command modules under acvstereo/commands, in the order `acvstereo --help` lists them.
COMMANDS: tuple[str, ...] = ("demo", "predict", "models", "train", "synth", "evaluate", "profile", "benchmark", "export",
                             "serve")

USER_ERRORS = (AcvStereoError, CheckpointError, ValueError, FileNotFoundError, PermissionError,
               IsADirectoryError, NotADirectoryError, FileExistsError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="acvstereo", description="ACVNet-family stereo matching")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f".commands.{name}", __package__).register(subparsers)
    return parser




def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        result = args.func(args)
    except USER_ERRORS as exc:
        if args.debug:
            raise
        print(f"acvstereo {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"acvstereo {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{text}: {exc.filename}"
    return text or type(exc).__name__
