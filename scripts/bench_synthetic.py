"""Benchmark (not a unit test): synthetic pairs per second on one core, per generator.

Each generator renders the same ``--pairs`` seeds ``--repeats`` times after a warm-up (photos
loaded, caches filled); the best repeat is reported, as wall-clock and as process CPU time (the
latter is steadier on a busy machine). One thread for torch and OpenCV, as in a data-loader worker.

    .venv/bin/python scripts/bench_synthetic.py                      # 256x512, v1 and v2
    .venv/bin/python scripts/bench_synthetic.py --size 128x256 --pairs 4 --repeats 1
"""
from __future__ import annotations

import argparse
import json
import time

import cv2
import numpy as np
import torch

from acvstereo.commands.synth import parse_size
from acvstereo.data.synthetic import GENERATORS, generate_pair


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="256x512", help="HxW (default 256x512)")
    parser.add_argument("--max-disp", type=float, default=192, help="default 192")
    parser.add_argument("--pairs", type=int, default=8, help="pairs per repeat (default 8)")
    parser.add_argument("--repeats", type=int, default=3, help="repeats, the best is kept (default 3)")
    parser.add_argument("--generators", nargs="+", default=list(GENERATORS), choices=GENERATORS)
    parser.add_argument("--no-photometric", action="store_true", help="skip the camera model")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    return parser.parse_args()


def best_rates(generator: str, size: tuple[int, int], args: argparse.Namespace) -> dict[str, float]:
    """Best pairs/s over the repeats, by wall clock and by process CPU time."""
    options = {"generator": generator, "photometric": not args.no_photometric}
    generate_pair(np.random.default_rng(10**6), size, args.max_disp, **options)
    wall, cpu = [], []
    for _ in range(args.repeats):
        wall_start, cpu_start = time.perf_counter(), time.process_time()
        for seed in range(args.pairs):
            generate_pair(np.random.default_rng(seed), size, args.max_disp, **options)
        wall.append(time.perf_counter() - wall_start)
        cpu.append(time.process_time() - cpu_start)
    return {"pairs_per_s_wall": args.pairs / min(wall), "pairs_per_s_cpu": args.pairs / min(cpu)}


def main() -> None:
    args = parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    size = parse_size(args.size)
    results = {generator: best_rates(generator, size, args) for generator in args.generators}
    for generator, rates in results.items():
        print(f"{generator}: {rates['pairs_per_s_wall']:.1f} pairs/s wall, {rates['pairs_per_s_cpu']:.1f} "
              f"pairs/s CPU ({args.size}, one thread)")
    if {"v1", "v2"} <= results.keys():
        print(f"v2 / v1 (CPU): {results['v2']['pairs_per_s_cpu'] / results['v1']['pairs_per_s_cpu']:.2f}")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"size": args.size, "max_disp": args.max_disp, **results}, handle, indent=2)


if __name__ == "__main__":
    main()
