"""Benchmark: ACVNet eval with our vectorised cost volumes vs the released per-disparity Python loops.

Times one ``acvnet`` eval forward at 1x3x384x1248 (KITTI size) on CPU with 2 threads, for the same
weights and input, once with ``acvstereo.modules.volumes`` and once with the reference loops below;
also times the two volume builders alone on the 1/4-resolution features. Prints times and ratios
measured in this one run, and checks that both variants give the same disparities.

    .venv/bin/python scripts/bench_acvnet_volumes.py [--height 384 --width 1248 --threads 2]
"""
from __future__ import annotations

import argparse
import time
from contextlib import contextmanager

import torch

from acvstereo import create_model
from acvstereo.models import acvnet as acvnet_module
from acvstereo.modules.patch_attention import attention_filtered_volume
from acvstereo.modules.volumes import concat_volume, groupwise_correlation_volume


def loop_groupwise_correlation(left: torch.Tensor, right: torch.Tensor, num_disp: int, num_groups: int) -> torch.Tensor:
    """The released ``build_gwc_volume``: one group-wise correlation per disparity."""
    batch, channels, height, width = left.shape
    volume = left.new_zeros(batch, num_groups, num_disp, height, width)
    for d in range(num_disp):
        product = left[:, :, :, d:] * right[:, :, :, : width - d]
        volume[:, :, d, :, d:] = product.view(batch, num_groups, channels // num_groups, height, width - d).mean(dim=2)
    return volume.contiguous()


def loop_concat_volume(left: torch.Tensor, right: torch.Tensor, num_disp: int) -> torch.Tensor:
    """The released ``build_concat_volume``: left at every d, right shifted by d."""
    batch, channels, height, width = left.shape
    volume = left.new_zeros(batch, 2 * channels, num_disp, height, width)
    for d in range(num_disp):
        volume[:, :channels, d] = left
        volume[:, channels:, d, :, d:] = right[:, :, :, : width - d]
    return volume.contiguous()


def loop_attention_concat_volume(
    logits: torch.Tensor, left: torch.Tensor, right: torch.Tensor, num_disp: int
) -> torch.Tensor:
    """Released order: build the whole concatenation volume with the loop, then filter it."""
    return attention_filtered_volume(logits, loop_concat_volume(left, right, num_disp))


# Volume builders the model module may import, and their reference-loop stand-ins.
_LOOP_VERSIONS = {
    "groupwise_correlation_volume": loop_groupwise_correlation,
    "concat_volume": loop_concat_volume,
    "attention_concat_volume": loop_attention_concat_volume,
}


@contextmanager
def loop_volumes():
    """Make the ACVNet model module build its volumes with the reference loops."""
    saved = {name: getattr(acvnet_module, name) for name in _LOOP_VERSIONS if hasattr(acvnet_module, name)}
    if len(saved) < 2:
        raise RuntimeError(f"acvstereo.models.acvnet builds volumes with unknown functions (found {sorted(saved)})")
    for name in saved:
        setattr(acvnet_module, name, _LOOP_VERSIONS[name])
    try:
        yield
    finally:
        for name, function in saved.items():
            setattr(acvnet_module, name, function)


def best_time(function, repeats: int) -> tuple[float, object]:
    """Fastest wall time of ``repeats`` calls, and the last result."""
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return min(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--height", type=int, default=384)
    parser.add_argument("--width", type=int, default=1248)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1, help="model forwards per variant (best is kept)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = create_model("acvnet").eval()
    left, right = torch.randn(2, 1, 3, args.height, args.width).unbind(0)

    with torch.no_grad():
        model(left[..., :64, :128], right[..., :64, :128])  # warm-up (allocator, kernels)
        ours, (pred_ours,) = best_time(lambda: model(left, right), args.repeats)
        with loop_volumes():
            loop, (pred_loop,) = best_time(lambda: model(left, right), args.repeats)

        features_left = model.feature_extraction(left)
        features_right = model.feature_extraction(right)
        concat_left, concat_right = model.concatconv(features_left), model.concatconv(features_right)
        num_disp = model.max_disp // 4

        def build(gwc, concat):
            return gwc(features_left, features_right, num_disp, 40), concat(concat_left, concat_right, num_disp)

        vol_ours, (gwc_a, cat_a) = best_time(
            lambda: build(groupwise_correlation_volume, concat_volume), 3
        )
        vol_loop, (gwc_b, cat_b) = best_time(lambda: build(loop_groupwise_correlation, loop_concat_volume), 3)

    print(f"acvnet eval 1x3x{args.height}x{args.width}, {args.threads} threads, random weights")
    print(f"  full forward   ours {ours:8.3f} s   reference loop {loop:8.3f} s   ratio loop/ours {loop / ours:5.2f}x")
    print(f"  volumes only   ours {vol_ours:8.3f} s   reference loop {vol_loop:8.3f} s   ratio loop/ours {vol_loop / vol_ours:5.2f}x")
    print(f"  max |disparity difference| {float((pred_ours - pred_loop).abs().max()):.2e}; "
          f"volumes equal: {torch.equal(cat_a, cat_b) and torch.allclose(gwc_a, gwc_b, atol=1e-6)}")


if __name__ == "__main__":
    main()
