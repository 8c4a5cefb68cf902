"""Exact-path eval time with ``modules.conv3d``'s inference routes vs PyTorch's stock Conv3d dispatch.

One process per model, 2 threads, random (seeded) weights, ``torch.inference_mode``. The two
variants alternate run by run (A, B, A, B, ...) after a warm-up of each, so machine drift hits both
alike; prints medians, the ratio, and whether the disparities are bit-identical (they must be).

    .venv/bin/python scripts/bench_conv3d_routes.py [--models fast_acvnet,fast_acvnet_plus]
        [--height 384 --width 1248 --repeats 5]
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch import nn

from acvstereo.modules.conv3d import Conv3d
from acvstereo.registry import create_model

ROUTED = Conv3d._conv_forward


def _use_routes(enabled: bool) -> None:
    Conv3d._conv_forward = ROUTED if enabled else nn.Conv3d._conv_forward


def _timed(model: nn.Module, left: torch.Tensor, right: torch.Tensor) -> tuple[float, torch.Tensor]:
    start = time.perf_counter()
    out = model(left, right)[0]
    return time.perf_counter() - start, out


def compare(name: str, height: int, width: int, repeats: int) -> None:
    torch.manual_seed(0)
    model = create_model(name).eval()
    left, right = torch.randn(1, 3, height, width), torch.randn(1, 3, height, width)
    times: dict[bool, list[float]] = {True: [], False: []}
    outputs = {}
    with torch.inference_mode():
        for run in range(repeats + 1):
            for routes in (True, False):
                _use_routes(routes)
                seconds, outputs[routes] = _timed(model, left, right)
                if run:  # run 0 warms up both variants
                    times[routes].append(seconds)
    _use_routes(True)
    ours, stock = (statistics.median(times[flag]) for flag in (True, False))
    print(f"{name:<18} {height}x{width}  routes {ours:.2f} s  stock dispatch {stock:.2f} s  "
          f"ratio {stock / ours:.2f}x  identical disparities: {torch.equal(outputs[True], outputs[False])}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="fast_acvnet,fast_acvnet_plus")
    parser.add_argument("--height", type=int, default=384)
    parser.add_argument("--width", type=int, default=1248)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(2)
    for name in args.models.split(","):
        compare(name.strip(), args.height, args.width, args.repeats)


if __name__ == "__main__":
    main()
