"""The bundled weights matched at several input scales: per-domain bad-2 and EPE on the held-out scenes.

    .venv/bin/python scripts/compare_inference_scales.py --scales 1 1.5 2 auto --max-scale 2

The scenes are the bundled recipe's validation sets (its ``val_data`` with a ``names`` list: the
Middlebury, ETH3D and KITTI frames never trained on) and the demo's Motorcycle pair. Each pair goes
through ``StereoMatcher.predict(..., scale=S)`` (``auto``: ``scale="auto", max_scale=--max-scale``),
whose disparity comes back at the input size, and is scored on every pixel with ground truth
(per-image means within a domain, as the training's validation). Prints a markdown table.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from acvstereo import StereoMatcher  # noqa: E402
from acvstereo.demo import load_motorcycle  # noqa: E402
from acvstereo.io import read_disparity, read_image  # noqa: E402
from acvstereo.metrics import score  # noqa: E402
from acvstereo.train.config import load_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def held_out_pairs() -> dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """Domain label -> (left, right, ground truth with NaN where unknown) of each held-out scene."""
    domains: dict[str, list] = {}
    for data in load_config("bundled_fast_acvnet").val_data or []:
        names = data.options.get("names")
        if not names:
            continue
        root = REPO / data.root  # an absolute root stays itself
        for name in names:
            disparity, valid = read_disparity(root / "disp" / f"{name}.png")
            domains.setdefault(data.label, []).append((read_image(root / "left" / f"{name}.png"),
                                                       read_image(root / "right" / f"{name}.png"),
                                                       np.where(valid, disparity, np.nan)))
    domains["motorcycle"] = [load_motorcycle()]
    return domains


def scores(matcher: StereoMatcher, pairs: list, scale: str, max_scale: float) -> tuple[float, float]:
    """Mean EPE and bad-2 % over ``pairs`` matched at ``scale`` (the demo's :func:`~acvstereo.metrics.score`)."""
    kwargs = {"scale": "auto", "max_scale": max_scale} if scale == "auto" else {"scale": float(scale)}
    each = [score(matcher.predict(left, right, **kwargs).disparity, truth, 0.0) for left, right, truth in pairs]
    return float(np.mean([s.epe for s in each])), float(np.mean([s.bad2 for s in each]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", nargs="+", default=["1", "1.5", "2"], help="numbers, or auto")
    parser.add_argument("--max-scale", type=float, default=2.0, help="max_scale of the auto entry")
    parser.add_argument("--checkpoint", help="weights (default: the bundled ones)")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    matcher = StereoMatcher(checkpoint=args.checkpoint)
    domains = held_out_pairs()
    print(f"| scale | {' | '.join(f'{label} ({len(pairs)})' for label, pairs in domains.items())} |")
    print(f"|---|{'---:|' * len(domains)}")
    for scale in args.scales:
        label = f"auto, max_scale {args.max_scale:g}" if scale == "auto" else scale
        cells = [scores(matcher, pairs, scale, args.max_scale) for pairs in domains.values()]
        print(f"| {label} | {' | '.join(f'{bad2:.2f} % / {epe:.3f} px' for epe, bad2 in cells)} |", flush=True)


if __name__ == "__main__":
    main()
