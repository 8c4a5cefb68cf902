"""``acvstereo export onnx [MODEL] [--checkpoint C] -o FILE``: an ONNX graph, checked through onnxruntime."""
from __future__ import annotations

import argparse

from ..export import MAX_MEAN_DIFF_PX, MAX_OFF_FRACTION, OFF_PX
from ..extras import require
from ..predict import DEFAULT_MODEL


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export", help="export a model to ONNX",
        description="Export the eval model (outputs: disparity, confidence) to ONNX, then check it against "
                    "PyTorch through onnxruntime on a real pair (the demo's Motorcycle pair, resized to the "
                    "export size). It reports the fraction of pixels within 1e-3 px and the mean and max "
                    f"|difference|, and exits with status 1 if the mean exceeds {MAX_MEAN_DIFF_PX:g} px or more "
                    f"than {MAX_OFF_FRACTION:.1%} of the pixels are off by more than {OFF_PX:g} px (exact "
                    "agreement is not expected: top-k near-ties flip under another summation order), unless "
                    "that is rounding: the graph is then compared with the model run in float64 and passes "
                    "if it is no farther from it than PyTorch's float32 is, give or take the same tolerance.",
    )
    parser.add_argument("format", choices=("onnx",), help="export format")
    parser.add_argument("model", metavar="MODEL", nargs="?", default=DEFAULT_MODEL,
                        help=f"registered model name (default {DEFAULT_MODEL}: the bundled weights)")
    parser.add_argument("--checkpoint", help="checkpoint file (default: the model's bundled weights)")
    parser.add_argument("-o", "--output", required=True, metavar="FILE", help="the .onnx file to write")
    parser.add_argument("--height", type=int, default=384, help="input height (default 384)")
    parser.add_argument("--width", type=int, default=1248, help="input width (default 1248)")
    parser.add_argument("--dynamic", action="store_true",
                        help="symbolic batch, height and width (multiples of the model's input multiple)")
    parser.add_argument("--max-disp", type=int, default=192, help="maximum disparity (default 192)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing FILE")
    parser.add_argument("--torch-export", action="store_true", help="also report whether torch.export works")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..checkpoint import resolve_checkpoint
    from ..demo import motorcycle_inputs
    from ..export import export_onnx, onnx_parity, onnx_session, probe_torch_export
    from ..registry import create_model

    require("export", "acvstereo export")
    checkpoint = resolve_checkpoint(args.model, args.checkpoint)
    model = create_model(args.model, max_disp=args.max_disp, checkpoint=checkpoint).eval()
    path = export_onnx(model, args.output, height=args.height, width=args.width, dynamic=args.dynamic,
                       overwrite=args.overwrite)
    print(f"wrote {path} ({path.stat().st_size / 2**20:.1f} MiB, {'dynamic' if args.dynamic else 'static'} "
          f"{args.height}x{args.width}, {args.model} weights from {checkpoint})")
    if args.torch_export:
        print(probe_torch_export(model, args.height, args.width)[1])
    report = onnx_parity(model, onnx_session(path), *motorcycle_inputs(args.height, args.width))
    print(f"onnxruntime check on the Motorcycle pair at {args.height}x{args.width}: {report}")
    return 0 if report.passed else 1
