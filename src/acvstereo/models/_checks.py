"""Input checks shared by the stereo models: clear one-line errors instead of deep torch tracebacks."""
from __future__ import annotations

import torch

__all__ = ["check_stereo_pair", "padded_size"]


def padded_size(height: int, width: int, multiple: int) -> tuple[int, int]:
    """The smallest ``(H, W)`` at least ``(height, width)`` with both sides divisible by ``multiple``."""
    return -(-height // multiple) * multiple, -(-width // multiple) * multiple


def _describe(tensor: object) -> str:
    if isinstance(tensor, torch.Tensor):
        return f"a tensor of shape {list(tensor.shape)}"
    return f"a {type(tensor).__name__}"


def check_stereo_pair(left: torch.Tensor, right: torch.Tensor, multiple: int) -> None:
    """Raise ``ValueError`` unless ``left``/``right`` are equal-shape ``[B,3,H,W]`` float tensors with
    H and W divisible by ``multiple``; the message says what to change (e.g. the padded size)."""
    for side, image in (("left", left), ("right", right)):
        if not isinstance(image, torch.Tensor) or image.dim() != 4:
            raise ValueError(f"the {side} image must be a [B,3,H,W] tensor, got {_describe(image)}")
        if image.shape[1] != 3:
            raise ValueError(
                f"the {side} image must have 3 (RGB) channels in dim 1, got shape {list(image.shape)}"
            )
        if not image.is_floating_point():
            raise ValueError(
                f"the {side} image must be a float tensor (ImageNet-normalised), got {image.dtype}"
            )
    if left.shape != right.shape:
        raise ValueError(
            f"left and right images differ in shape: {list(left.shape)} vs {list(right.shape)}"
        )
    height, width = left.shape[-2:]
    if height % multiple or width % multiple:
        pad_h, pad_w = padded_size(height, width, multiple)
        raise ValueError(
            f"image size {height}x{width} is not divisible by {multiple}: pad to {pad_h}x{pad_w} "
            f"(acvstereo.StereoMatcher pads and crops back automatically)"
        )
