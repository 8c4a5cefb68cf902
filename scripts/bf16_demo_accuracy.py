"""Accuracy cost of the bf16 path with the bundled weights on the real demo pair (not a unit test).

Runs the Motorcycle pair of ``acvstereo demo`` through the exact fp32 path and the bf16 path and
prints both EPEs and their difference. ``--emulate`` runs bf16 on a CPU without AMX / AVX-512-BF16
(autocast emulates it: same rounding, much slower), where ``StereoMatcher`` would fall back to fp32.

    .venv/bin/python scripts/bf16_demo_accuracy.py [--emulate]
"""
from __future__ import annotations

import argparse

import acvstereo.precision
from acvstereo import StereoMatcher
from acvstereo.demo import load_motorcycle
from acvstereo.metrics import score


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--emulate", action="store_true", help="run bf16 even without native CPU support")
    args = parser.parse_args()
    if args.emulate:
        acvstereo.precision.cpu_supports_bf16 = lambda: True
    left, right, ground_truth = load_motorcycle()
    epe = {}
    for precision in ("fp32", "bf16"):
        matcher = StereoMatcher(precision=precision)
        epe[precision] = score(matcher.predict(left, right).disparity, ground_truth, 0.0).epe
        print(f"{precision} (ran {matcher.precision}): EPE {epe[precision]:.4f} px")
    print(f"bf16 - fp32: {epe['bf16'] - epe['fp32']:+.4f} px")


if __name__ == "__main__":
    main()
