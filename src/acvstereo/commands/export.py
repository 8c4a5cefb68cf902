"""``acvstereo export onnx MODEL --checkpoint C -o FILE``: an ONNX graph, checked through onnxruntime."""
from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export", help="export a model to ONNX",
        description="Export the eval model (outputs: disparity, confidence) to ONNX, then check it "
                    "against PyTorch through onnxruntime on a random pair of the traced size.",
    )
    parser.add_argument("format", choices=("onnx",), help="export format")
    parser.add_argument("model", metavar="MODEL", help="registered model name")
    parser.add_argument("--checkpoint", required=True, help="checkpoint file (released format or ours)")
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
    from ..export import (PARITY_MIN_FRACTION, example_pair, export_onnx, onnx_parity, onnx_session,
                          probe_torch_export)
    from ..registry import create_model

    model = create_model(args.model, max_disp=args.max_disp, checkpoint=args.checkpoint).eval()
    path = export_onnx(model, args.output, height=args.height, width=args.width, dynamic=args.dynamic,
                       overwrite=args.overwrite)
    print(f"wrote {path} ({path.stat().st_size / 2**20:.1f} MiB, {'dynamic' if args.dynamic else 'static'} "
          f"{args.height}x{args.width})")
    if args.torch_export:
        print(probe_torch_export(model, args.height, args.width)[1])
    left, right = example_pair(model, args.height, args.width)
    fraction = onnx_parity(model, onnx_session(path), left, right)
    verdict = "ok" if fraction >= PARITY_MIN_FRACTION else "FAILED"
    print(f"onnxruntime parity: {fraction:.2%} of pixels within 1e-3 px of PyTorch ({verdict})")
    return 0 if verdict == "ok" else 1
