"""How well a stereo folder's ground truth agrees with its own images, and where a model's errors lie.

For each scene and band of true disparity: the constant disparity offset (steps of 0.1 px) at which
the right view, warped by ground truth + offset, matches the left view best (mean absolute colour
difference over the pixels with ground truth in the band); 0 means ground truth and images agree.
With ``--checkpoint`` (or the bundled weights, ``--model``) also the model's median signed error in
each band. A data check, not a unit test:

    .venv/bin/python scripts/ground_truth_offset.py --names kitti15_000000 kitti15_000001 kitti12_000000
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from acvstereo import StereoMatcher
from acvstereo.io import read_disparity, read_image
from acvstereo.modules.compact_volume import warp_right_features

BANDS = ((0, 20), (20, 40), (40, 1000))
OFFSETS = np.round(np.arange(-1.5, 1.51, 0.1), 1)


def photometric_error(left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, mask: torch.Tensor) -> float:
    """Mean absolute difference of ``left`` and ``right`` warped by ``disparity`` over ``mask``
    (images ``[1, 3, H, W]`` in [0, 1]; pixels warped outside the right view are left out)."""
    width = disparity.shape[-1]
    warped = warp_right_features(right, disparity[None, None])[:, :, 0]
    source = torch.arange(width, dtype=disparity.dtype) - disparity
    inside = mask & (source > 1) & (source < width - 2)
    return (warped - left).abs().mean(1)[0][inside].mean().item()


def best_offset(left: torch.Tensor, right: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> float:
    """The offset of :data:`OFFSETS` whose ``gt + offset`` warps ``right`` onto ``left`` best."""
    errors = [photometric_error(left, right, gt + offset, mask) for offset in OFFSETS]
    return float(OFFSETS[int(np.argmin(errors))])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", default="../shared/data/real_train")
    parser.add_argument("--names", nargs="+", required=True)
    parser.add_argument("--model", default="fast_acvnet")
    parser.add_argument("--checkpoint", help="a checkpoint instead of the bundled weights")
    parser.add_argument("--no-model", action="store_true", help="only the ground-truth offsets")
    args = parser.parse_args()
    matcher = None if args.no_model else StereoMatcher(args.model, checkpoint=args.checkpoint)
    header = " | ".join(f"{lo}-{hi if hi < 1000 else ''} px" for lo, hi in BANDS)
    print(f"scene: ground-truth offset / model median error per true-disparity band ({header})")
    for name in args.names:
        left_image = read_image(f"{args.root}/left/{name}.png")
        right_image = read_image(f"{args.root}/right/{name}.png")
        gt, valid = read_disparity(f"{args.root}/disp/{name}.png")
        left, right = (torch.from_numpy(np.array(view)).float().permute(2, 0, 1)[None] / 255
                       for view in (left_image, right_image))
        truth, known = torch.from_numpy(np.nan_to_num(gt)).float(), torch.from_numpy(valid)
        error = None if matcher is None else matcher.predict(left_image, right_image).disparity - gt
        cells = []
        for lo, hi in BANDS:
            band = known & (truth >= lo) & (truth < hi)
            if band.sum() < 100:
                cells.append("-")
                continue
            cell = f"{best_offset(left, right, truth, band):+.1f}"
            if error is not None:
                cell += f" / {np.median(error[band.numpy()]):+.2f}"
            cells.append(cell)
        print(f"{name}: " + " | ".join(cells), flush=True)


if __name__ == "__main__":
    main()
