"""Eval time and peak memory of Fast-ACVNet and Fast-ACVNet+ at KITTI size, on CPU.

Each model runs in a fresh subprocess (so ``ru_maxrss`` is its own peak): 2 threads, eval mode,
``torch.inference_mode``, random weights, one warm-up then ``--repeats`` timed forwards.

    .venv/bin/python scripts/bench_fast_acvnet.py [--height 384 --width 1248 --repeats 3]
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

MODELS = ("fast_acvnet", "fast_acvnet_plus")


def _max_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def worker(name: str, height: int, width: int, repeats: int) -> dict:
    import torch

    from acvstereo.registry import create_model

    torch.set_num_threads(2)
    torch.manual_seed(0)
    model = create_model(name).eval()
    left, right = torch.randn(1, 3, height, width), torch.randn(1, 3, height, width)
    rss_before = _max_rss_mib()
    times = []
    with torch.inference_mode():
        for run in range(repeats + 1):
            start = time.perf_counter()
            model(left, right)
            if run:  # the first run is the warm-up
                times.append(time.perf_counter() - start)
    return {
        "model": name, "size": f"{height}x{width}", "median_s": statistics.median(times),
        "min_s": min(times), "rss_before_forward_mib": rss_before, "peak_rss_mib": _max_rss_mib(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--height", type=int, default=384)
    parser.add_argument("--width", type=int, default=1248)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--worker", choices=MODELS, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.height, args.width, args.repeats)))
        return
    results = []
    for name in MODELS:
        command = [sys.executable, __file__, "--worker", name, "--height", str(args.height),
                   "--width", str(args.width), "--repeats", str(args.repeats)]
        output = subprocess.run(command, check=True, capture_output=True, text=True).stdout
        results.append(json.loads(output.strip().splitlines()[-1]))
    for r in results:
        print(f"{r['model']:<18} {r['size']}  median {r['median_s']:.3f} s  (min {r['min_s']:.3f} s)  "
              f"peak RSS {r['peak_rss_mib']:.0f} MiB (after build {r['rss_before_forward_mib']:.0f} MiB)")
    fast, plus = results
    print(f"time ratio fast_acvnet_plus / fast_acvnet: {plus['median_s'] / fast['median_s']:.2f}")


if __name__ == "__main__":
    main()
