"""``acvstereo predict``: disparity (and depth, point clouds, pictures) for one pair or a whole batch."""
from __future__ import annotations

import argparse
import os
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ..errors import AcvStereoError, InputError
from ..outputs import positive_number, read_calib, resolve_camera, write_outputs
from ..predict import BACKENDS, DEFAULT_MODEL
from ..pairs import StereoPair, VideoPairs, pairs_from_globs, pairs_from_list, pairs_from_paths, pairs_from_side_by_side

# Output flag -> file-name suffix; every pair NAME writes OUT/NAME<suffix>.
DISPARITY_OUTPUTS = {"pfm": ".pfm", "png16": ".png", "npy": ".npy", "color": "_color.png",
                     "confidence": "_confidence.png"}
DEFAULT_OUTPUTS = ("pfm", "color")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "predict", help="predict disparity for stereo pairs",
        description="Predict disparity for a stereo pair or a batch. Without an output flag, "
                    "--pfm and --color are written. Existing files are kept unless --overwrite. A pair that "
                    "cannot be read or matched is reported and the others are written (exit status 2). Under "
                    "`torchrun --nproc_per_node N -m acvstereo predict ...` each process takes every N-th pair.",
    )
    parser.add_argument("inputs", nargs="*", metavar="LEFT RIGHT",
                        help="two image files, or two folders whose images are paired by name")
    source = parser.add_argument_group("batch inputs (instead of LEFT RIGHT)")
    source.add_argument("--left-glob", help="glob of left images (quote it), paired in sorted order")
    source.add_argument("--right-glob", help="glob of right images (quote it)")
    source.add_argument("--list", dest="list_file", metavar="FILE",
                        help="text file of 'LEFT RIGHT' lines, paths relative to the file")
    source.add_argument("--sbs", metavar="IMAGE", help="one side-by-side image (left view on the left)")
    source.add_argument("--video", nargs=2, metavar=("LEFT", "RIGHT"), help="two stereo videos")
    source.add_argument("--video-sbs", metavar="VIDEO", help="one side-by-side stereo video")
    parser.add_argument("-o", "--output", required=True, metavar="OUT_DIR", help="output folder")
    model = parser.add_argument_group("model")
    model.add_argument("--model",
                       help=f"registered model name (default: the --checkpoint's architecture, else "
                            f"{DEFAULT_MODEL}: the bundled weights)")
    model.add_argument("--checkpoint", help="checkpoint file (default: the bundled weights)")
    model.add_argument("--backend", choices=BACKENDS, default="torch",
                       help="torch (default) or onnxruntime: run the --onnx graph on CPU, fp32")
    model.add_argument("--onnx", metavar="FILE",
                       help="graph from `acvstereo export onnx` (for --backend onnxruntime; --model must name "
                            "the exported architecture, for its padding)")
    model.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1, …")
    model.add_argument("--max-disp", default="192", help="maximum disparity (default 192)")
    model.add_argument("--precision", default="fp32", help="fp32 (exact), fp32-fast, bf16 or fp16")
    model.add_argument("--scale", default="1.0",
                       help="resize the pair before matching (e.g. 0.5), or auto: the largest scale <= 1 whose "
                            "disparities fit --max-disp, from --calib's vmax/ndisp (Middlebury) or a quick pass at "
                            "1/4 size; the scale used is printed per pair")
    model.add_argument("--max-scale", default=None, metavar="M",
                       help="with --scale auto: the largest scale it may choose (default 1; e.g. 1.5 enlarges "
                            "small pairs whose disparities leave room, for finer detail at 2.25x the time)")
    outputs = parser.add_argument_group("outputs")
    outputs.add_argument("--pfm", action="store_true", help="disparity as NAME.pfm")
    outputs.add_argument("--png16", action="store_true", help="disparity as KITTI uint16 PNG (×256) NAME.png")
    outputs.add_argument("--npy", action="store_true", help="disparity as NAME.npy (and depth as .npy)")
    outputs.add_argument("--color", action="store_true", help="colour-mapped disparity NAME_color.png")
    outputs.add_argument("--confidence", action="store_true", help="confidence as gray NAME_confidence.png")
    outputs.add_argument("--depth", action="store_true", help="depth as NAME_depth.pfm (needs a camera)")
    outputs.add_argument("--ply", action="store_true", help="coloured point cloud NAME.ply (needs a camera)")
    outputs.add_argument("--overwrite", action="store_true", help="replace existing output files")
    camera = parser.add_argument_group("camera (for --depth / --ply)")
    camera.add_argument("--calib", help="Middlebury calib.txt or KITTI calibration file")
    camera.add_argument("--focal", help="focal length in pixels (overrides --calib)")
    camera.add_argument("--baseline", help="baseline, in the unit wanted for depth (overrides --calib)")
    parser.set_defaults(func=run)


def _scale(text: str) -> float | str:
    """``--scale``: a positive number, or ``auto``."""
    if text == "auto":
        return "auto"
    try:
        float(text)
    except ValueError:
        raise InputError(f"--scale must be a number or 'auto', got {text!r}") from None
    return positive_number(text, "--scale")


def _max_scale(text: str | None, scale: float | str) -> float:
    """``--max-scale``: a number >= 1, read by ``--scale auto`` only."""
    if text is None:
        return 1.0
    if scale != "auto":
        raise InputError("--max-scale is read by --scale auto only")
    value = positive_number(text, "--max-scale")
    if value < 1:
        raise InputError(f"--max-scale must be a number >= 1, got {text!r}")
    return value


def _check_backend(args: argparse.Namespace) -> None:
    if args.backend == "onnxruntime" and not args.onnx:
        raise InputError("--backend onnxruntime needs --onnx FILE (make one with `acvstereo export onnx`)")
    if args.backend == "onnxruntime" and args.checkpoint:
        raise InputError("--checkpoint is not read with --backend onnxruntime: the weights are in the --onnx graph")
    if args.onnx and args.backend != "onnxruntime":
        raise InputError("--onnx runs with --backend onnxruntime only")


def _model_name(args: argparse.Namespace) -> str:
    """``--model``, else the architecture detected from ``--checkpoint``, else the default model (whose
    load then says which architecture an undetected checkpoint does not fit)."""
    if args.model:
        return args.model
    if args.checkpoint and args.backend == "torch":
        from ..checkpoint import detect_architecture

        return detect_architecture(args.checkpoint) or DEFAULT_MODEL
    return DEFAULT_MODEL


def _resolve_pairs(args: argparse.Namespace) -> list[StereoPair] | VideoPairs:
    given = {"LEFT RIGHT": bool(args.inputs), "--left-glob/--right-glob": bool(args.left_glob or args.right_glob),
             "--list": bool(args.list_file), "--sbs": bool(args.sbs), "--video": bool(args.video),
             "--video-sbs": bool(args.video_sbs)}
    chosen = [name for name, present in given.items() if present]
    if len(chosen) != 1:
        raise InputError(f"give exactly one input: LEFT RIGHT, --left-glob/--right-glob, --list, --sbs, "
                         f"--video or --video-sbs (got {', '.join(chosen) or 'none'})")
    if args.inputs:
        if len(args.inputs) != 2:
            raise InputError(f"give two inputs, LEFT and RIGHT (got {len(args.inputs)})")
        return pairs_from_paths(*args.inputs)
    if args.left_glob or args.right_glob:
        if not (args.left_glob and args.right_glob):
            raise InputError("--left-glob and --right-glob go together")
        return pairs_from_globs(args.left_glob, args.right_glob)
    if args.list_file:
        return pairs_from_list(args.list_file)
    if args.sbs:
        return pairs_from_side_by_side(args.sbs)
    return VideoPairs(args.video or [args.video_sbs])


def _output_suffixes(args: argparse.Namespace) -> list[str]:
    chosen = [flag for flag in DISPARITY_OUTPUTS if getattr(args, flag)]
    if not (chosen or args.depth or args.ply):
        chosen = list(DEFAULT_OUTPUTS)
    suffixes = [DISPARITY_OUTPUTS[flag] for flag in chosen]
    if args.depth:
        suffixes += ["_depth.pfm"] + (["_depth.npy"] if args.npy else [])
    if args.ply:
        suffixes.append(".ply")
    return suffixes


def _prepare_output_dir(path: str) -> Path:
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the output folder {folder}: {exc.strerror or exc}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"the output folder {folder} is not writable")
    return folder


def _refuse_existing(paths: Iterable[Path]) -> None:
    existing = [path for path in paths if path.exists()]
    if existing:
        more = f" and {len(existing) - 1} more" if len(existing) > 1 else ""
        raise InputError(f"{existing[0]}{more} already exist; pass --overwrite to replace them")


def _pair_names(pairs: list[StereoPair] | VideoPairs) -> list[str]:
    return pairs.names() if isinstance(pairs, VideoPairs) else [pair.name for pair in pairs]


@dataclass(frozen=True)
class PairFailure:
    """A pair that could not be predicted: its output name, its files and why."""

    name: str
    files: str
    message: str


def _files(pair: StereoPair) -> str:
    sides = [side for side in (pair.left, pair.right) if not isinstance(side, np.ndarray)]
    return ", ".join(map(str, sides)) or "decoded frames"


def _predict_pairs(matcher, pairs: Iterable[StereoPair], write: Callable, *, scale: float | str,
                   calib: dict | None, max_scale: float, total: int, progress: bool) -> tuple[int, list[PairFailure]]:
    """Predict and write every pair; one that cannot be read or matched is recorded, not fatal. With
    ``--scale auto`` each pair's scale is printed; the first pair out of range is named on stderr."""
    from tqdm import tqdm

    from ..predict import DisparityRangeWarning, range_warning

    written, failures, warned = 0, [], False
    for pair in tqdm(pairs, total=total, desc="predict", unit="pair", disable=None if progress else True):
        try:
            with warnings.catch_warnings():  # said here instead, with the pair's name
                warnings.simplefilter("ignore", DisparityRangeWarning)
                prediction = matcher.predict(pair.left, pair.right, scale=scale, calib=calib, max_scale=max_scale)
        except (AcvStereoError, OSError) as exc:
            failures.append(PairFailure(pair.name, _files(pair), " ".join(str(exc).split())))
            continue
        if scale == "auto":
            tqdm.write(f"{pair.name}: matched at scale {prediction.scale:g} (--scale auto)")
        if not warned and (message := range_warning(prediction, matcher.max_disp)):
            warned = True
            tqdm.write(f"acvstereo predict: warning: {pair.name}: {message}", file=sys.stderr)
        write(prediction, pair.name)
        written += 1
    return written, failures


def _report(written: list[int], failures: list[PairFailure], folder: Path, suffixes: list[str]) -> int:
    """Rank 0's summary of every process's work; exit status 2 if any pair failed."""
    if sum(written):
        by_rank = f" by {len(written)} processes ({', '.join(map(str, written))})" if len(written) > 1 else ""
        failed = f"; {len(failures)} failed" if failures else ""
        print(f"wrote {sum(written)} pair(s) to {folder}{by_rank} ({', '.join('NAME' + s for s in suffixes)}){failed}")
    for failure in failures:
        print(f"acvstereo predict: error: {failure.name} ({failure.files}): {failure.message}", file=sys.stderr)
    return 2 if failures else 0


def run(args: argparse.Namespace) -> int:
    from ..distributed import gather_objects, init_inference, shard, shard_size, shutdown_distributed
    from ..predict import StereoMatcher

    _check_backend(args)
    scale = _scale(args.scale)
    max_scale = _max_scale(args.max_scale, scale)
    max_disp = int(positive_number(args.max_disp, "--max-disp", int))
    pairs = _resolve_pairs(args)
    camera = resolve_camera(args.calib, args.focal, args.baseline) if args.depth or args.ply else None
    calib = read_calib(args.calib) if args.calib and scale == "auto" else None
    suffixes = _output_suffixes(args)
    folder = _prepare_output_dir(args.output)
    if not args.overwrite:
        _refuse_existing(folder / f"{name}{suffix}" for name in _pair_names(pairs) for suffix in suffixes)
    context, device = init_inference(args.device)
    try:
        matcher = StereoMatcher(_model_name(args), checkpoint=args.checkpoint, device=device, max_disp=max_disp,
                                precision=args.precision, backend=args.backend, onnx_path=args.onnx)
        written, failures = _predict_pairs(
            matcher, shard(pairs, context), lambda prediction, name: write_outputs(
                prediction, folder / name, suffixes, camera),
            scale=scale, calib=calib, max_scale=max_scale, total=shard_size(len(pairs), context),
            progress=context.is_main)
        every_written = gather_objects(written, context)
        every_failure = [failure for part in gather_objects(failures, context) for failure in part]
    finally:
        shutdown_distributed()
    if not context.is_main:
        return 2 if every_failure else 0
    return _report(every_written, every_failure, folder, suffixes)
