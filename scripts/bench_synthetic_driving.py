"""Benchmark (not a unit test): CPU ms per training sample of the bundled recipe's synthetic sets,
and sha256 fingerprints of their outputs (the generator is frozen: a change must keep every bit).

Each of the recipe's synthetic training sets (``bundled_fast_acvnet``: the v2 clutter and the driving
layout) is built as the trainer builds it (:func:`build_dataset`, seeded per sample by
:class:`SeededSamples`) and ``--samples`` items spread over its range are loaded; the CPU time of
this single-threaded process is reported (steady on a busy machine, unlike wall time).
``--fingerprint PATH`` writes, per item, the sha256 of the generated left, right, disparity and
occlusion arrays and of the transformed sample (left, right, disparity, valid); ``--check PATH``
compares with such a file and fails on any difference. ``--against SRC`` times this tree and the
``src`` folder of another (e.g. a ``git worktree`` of an earlier commit) in subprocesses, alternating
``--rounds`` times so that a drifting machine hits both alike, and reports each side's best.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_synthetic_driving.py --fingerprint before.json
    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_synthetic_driving.py --check before.json
    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_synthetic_driving.py --against ../then/src --rounds 3
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from acvstereo.train.config import SYNTHETIC, load_config
from acvstereo.train.data import SeededSamples, build_dataset, isolated_rng


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=12, help="items per dataset (default 12)")
    parser.add_argument("--repeats", type=int, default=1, help="timed passes, the best is kept (default 1)")
    parser.add_argument("--fingerprint", metavar="PATH", help="write the outputs' sha256 as JSON")
    parser.add_argument("--check", metavar="PATH", help="compare the outputs' sha256 with this JSON")
    parser.add_argument("--against", metavar="SRC", type=Path, help="also time this src folder, alternating")
    parser.add_argument("--rounds", type=int, default=3, help="alternations with --against (default 3)")
    parser.add_argument("--json", metavar="PATH", help="write the CPU ms per sample as JSON")
    return parser.parse_args()


def recipe_datasets() -> dict[str, SeededSamples]:
    """The recipe's synthetic training sets by layout, wrapped as the trainer wraps them."""
    config = load_config("bundled_fast_acvnet")
    return {data.options.get("layout", "clutter"): SeededSamples(build_dataset(data), config.seed)
            for data in config.train_data if data.name == SYNTHETIC}


def spread(count: int, total: int) -> list[int]:
    """``count`` indices spread evenly over ``range(total)``."""
    return [int(i) for i in np.linspace(0, total - 1, count).round()]


def cpu_ms_per_sample(dataset: SeededSamples, indices: list[int], repeats: int) -> float:
    """The best pass's process CPU time per item, in ms."""
    passes = []
    for _ in range(repeats):
        start = time.process_time()
        for index in indices:
            dataset[index]
        passes.append(time.process_time() - start)
    return 1000 * min(passes) / len(indices)


def _sha256(array: np.ndarray | torch.Tensor) -> str:
    array = np.ascontiguousarray(array.numpy() if isinstance(array, torch.Tensor) else array)
    return hashlib.sha256(array.dtype.str.encode() + str(array.shape).encode() + array.tobytes()).hexdigest()


def fingerprint(dataset: SeededSamples, index: int) -> dict[str, str]:
    """sha256 of the generated arrays of item ``index`` and of its transformed sample."""
    synthetic = dataset.dataset
    pair = synthetic.pair(index)
    digests = {name: _sha256(pair[name]) for name in ("left", "right", "disparity", "occlusion")}
    with isolated_rng(index):
        sample = synthetic[index]
    digests.update({f"sample_{name}": _sha256(value)
                    for name, value in zip(("left", "right", "disparity", "valid"), sample)})
    return digests


def measure_and_fingerprint(args: argparse.Namespace) -> None:
    """Time each dataset in this process; write or check the fingerprints."""
    times, prints = {}, {}
    for layout, dataset in recipe_datasets().items():
        indices = spread(args.samples, len(dataset))
        dataset[indices[0]]  # warm-up: photos loaded, caches filled
        times[layout] = cpu_ms_per_sample(dataset, indices, args.repeats)
        print(f"{layout}: {times[layout]:.1f} CPU ms per sample ({len(indices)} items, one thread)", flush=True)
        if args.fingerprint or args.check:
            prints[layout] = {str(index): fingerprint(dataset, index) for index in indices}
    if args.json:
        Path(args.json).write_text(json.dumps(times))
    if args.fingerprint:
        Path(args.fingerprint).write_text(json.dumps(prints, indent=1))
    if args.check:
        expected = json.loads(Path(args.check).read_text())
        differ = [f"{layout} item {index} {name}" for layout, items in expected.items()
                  for index, digests in items.items() for name, digest in digests.items()
                  if prints.get(layout, {}).get(index, {}).get(name) != digest]
        print("fingerprints: " + ("identical" if not differ else "DIFFER: " + ", ".join(differ)))
        sys.exit(1 if differ else 0)


def compare(args: argparse.Namespace) -> None:
    """Best CPU ms per sample of this tree and of ``--against``, timed alternately in subprocesses."""
    sides = {"now": Path(__file__).resolve().parents[1] / "src", "then": args.against.resolve()}
    best: dict[str, dict[str, float]] = {side: {} for side in sides}
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch) / "times.json"
        for _ in range(args.rounds):
            for side, source in sides.items():
                command = [sys.executable, __file__, "--samples", str(args.samples), "--repeats",
                           str(args.repeats), "--json", str(out)]
                env = {**os.environ, "PYTHONPATH": str(source), "OMP_NUM_THREADS": "1"}
                subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL)
                for layout, ms in json.loads(out.read_text()).items():
                    best[side][layout] = min(best[side].get(layout, ms), ms)
    for layout, then in best["then"].items():
        now = best["now"][layout]
        print(f"{layout}: then {then:.1f}, now {now:.1f} CPU ms per sample (best of {args.rounds}): "
              f"{then / now:.2f}x faster")


def main() -> None:
    args = parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    compare(args) if args.against else measure_and_fingerprint(args)


if __name__ == "__main__":
    main()
