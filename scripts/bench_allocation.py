"""Exact-path eval time and peak memory with and without PyTorch's huge-page allocation.

``acvstereo`` sets ``THP_MEM_ALLOC_ENABLE=1`` when it is imported before torch
(``acvstereo.hugepages``); the variable is read once per process, so each variant runs in its own
subprocesses, alternating (off, on, off, on, ...) so machine drift hits both alike. Per model: the
median forward time of each variant, the ratio, the peak RSS of each, and whether the disparities
are bit-identical (they must be: only where memory comes from changes). Random (seeded) weights,
``torch.inference_mode``, 2 threads.

    .venv/bin/python scripts/bench_allocation.py [--models fast_acvnet,fast_acvnet_plus,acvnet]
        [--height 384 --width 1248 --rounds 3 --repeats 2]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys

VARIANTS = {"4 KiB pages": "0", "huge pages": "1"}


def child(name: str, height: int, width: int, repeats: int) -> None:
    import torch

    from acvstereo.benchmark import _peak_rss_mb, time_forward
    from acvstereo.registry import create_model

    torch.set_num_threads(2)
    torch.manual_seed(0)
    model = create_model(name).eval()
    left, right = torch.randn(1, 3, height, width), torch.randn(1, 3, height, width)
    with torch.inference_mode():
        timing = time_forward(lambda: model(left, right), repeats)
        disparity = model(left, right)[0]
    digest = hashlib.sha256(disparity.numpy().tobytes()).hexdigest()
    print(json.dumps({"times_s": timing["times_s"], "peak_rss_mb": _peak_rss_mb(), "digest": digest}))


def _run(name: str, value: str, args: argparse.Namespace) -> dict:
    environment = {**os.environ, "THP_MEM_ALLOC_ENABLE": value}
    command = [sys.executable, __file__, "--child", name, "--height", str(args.height), "--width",
               str(args.width), "--repeats", str(args.repeats)]
    done = subprocess.run(command, env=environment, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def compare(name: str, args: argparse.Namespace) -> None:
    runs: dict[str, list[dict]] = {variant: [] for variant in VARIANTS}
    for _ in range(args.rounds):
        for variant, value in VARIANTS.items():
            runs[variant].append(_run(name, value, args))
    medians = {v: statistics.median(t for run in runs[v] for t in run["times_s"]) for v in VARIANTS}
    peaks = {v: max(run["peak_rss_mb"] for run in runs[v]) for v in VARIANTS}
    identical = len({run["digest"] for variant in runs.values() for run in variant}) == 1
    small, huge = VARIANTS
    print(f"{name:<18} {args.height}x{args.width}  {small} {medians[small]:.2f} s / {peaks[small]:.0f} MB  "
          f"{huge} {medians[huge]:.2f} s / {peaks[huge]:.0f} MB  ratio {medians[small] / medians[huge]:.2f}x  "
          f"identical disparities: {identical}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="fast_acvnet,fast_acvnet_plus,acvnet")
    parser.add_argument("--height", type=int, default=384)
    parser.add_argument("--width", type=int, default=1248)
    parser.add_argument("--rounds", type=int, default=3, help="subprocesses per variant")
    parser.add_argument("--repeats", type=int, default=2, help="timed forwards per subprocess")
    parser.add_argument("--child", metavar="MODEL", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.height, args.width, args.repeats)
        return
    for name in args.models.split(","):
        compare(name.strip(), args)


if __name__ == "__main__":
    main()
