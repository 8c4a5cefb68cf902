"""Transforms over a stereo sample ``(left, right, disparity, valid)``.

Images are float ``[3,H,W]`` tensors, disparity float ``[H,W]``, valid bool ``[H,W]``; every
transform takes and returns the four. Random transforms draw from their ``generator``
(``torch.Generator``) when one is given, for reproducible runs in one process; with None they use
torch's global generator, which ``DataLoader`` seeds differently in every worker.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import torch
import torch.nn.functional as F
import torchvision.transforms.functional as TF

from ..errors import InputError
from ..predict import IMAGENET_MEAN, IMAGENET_STD

__all__ = [
    "Compose",
    "RandomCrop",
    "CenterCrop",
    "BottomRightCrop",
    "PadTopRight",
    "PadToMultiple",
    "AsymmetricPhotometric",
    "CameraJitter",
    "RandomScale",
    "RandomVerticalFlip",
    "RightOcclusion",
    "Normalize",
]

Sample = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]
PAD_ANCHORS = ("top_right", "top_left", "bottom_right")


def _uniform(low: float, high: float, generator: torch.Generator | None) -> float:
    return low + (high - low) * torch.rand((), generator=generator).item()


def _randint(low: int, high: int, generator: torch.Generator | None) -> int:
    """Uniform integer in [low, high], both included (like Python's ``random.randint``)."""
    return int(torch.randint(low, high + 1, (), generator=generator).item())


class Compose:
    """Apply transforms one after the other."""

    def __init__(self, transforms: Sequence[Callable[..., Sample]]) -> None:
        self.transforms = list(transforms)

    def __call__(self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, valid: torch.Tensor) -> Sample:
        for transform in self.transforms:
            left, right, disparity, valid = transform(left, right, disparity, valid)
        return left, right, disparity, valid


# ----------------------------------------------------------------------------- crops

class _Crop:
    """Crop all four maps to ``height × width`` at the origin chosen by :meth:`origin`.

    A sample smaller than the crop is an error, unless ``pad_if_smaller``: then it is first padded on
    the bottom and right (images 0, disparity 0, valid False) so that mixed-size real data can share
    one crop size; the padding carries no ground truth, so the loss ignores it.
    """

    def __init__(self, height: int, width: int, pad_if_smaller: bool = False) -> None:
        self.height, self.width = int(height), int(width)
        self.pad_if_smaller = pad_if_smaller

    def origin(self, height: int, width: int) -> tuple[int, int]:
        raise NotImplementedError

    def __call__(self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, valid: torch.Tensor) -> Sample:
        height, width = left.shape[-2:]
        if height < self.height or width < self.width:
            if not self.pad_if_smaller:
                raise InputError(f"cannot crop {self.height}x{self.width} (HxW) from a {height}x{width} "
                                 f"sample (pad_if_smaller pads such samples)")
            pad = (0, max(self.width - width, 0), 0, max(self.height - height, 0))
            left, right = (F.pad(image, pad) for image in (left, right))
            disparity, valid = F.pad(disparity, pad, value=0.0), F.pad(valid, pad, value=False)
            height, width = left.shape[-2:]
        top, start = self.origin(height, width)
        rows, cols = slice(top, top + self.height), slice(start, start + self.width)
        return left[..., rows, cols], right[..., rows, cols], disparity[..., rows, cols], valid[..., rows, cols]


class RandomCrop(_Crop):
    """Random ``height × width`` crop; ``kitti_rule`` uses the released KITTI scripts' rows.

    KITTI rule: with probability 3/11 the top row is uniform over the full height, otherwise in
    ``[int(0.3·H), H − height]`` (the lower part of the frame, where KITTI has ground truth).
    """

    def __init__(self, height: int, width: int, kitti_rule: bool = False,
                 generator: torch.Generator | None = None, pad_if_smaller: bool = False) -> None:
        super().__init__(height, width, pad_if_smaller)
        self.kitti_rule = kitti_rule
        self.generator = generator

    def origin(self, height: int, width: int) -> tuple[int, int]:
        start = _randint(0, width - self.width, self.generator)
        last_top = height - self.height
        # Released code: ``random.randint(0, 10) >= 8`` picks the full range (3 of 11 values).
        if self.kitti_rule and _randint(0, 10, self.generator) < 8:
            return _randint(min(int(0.3 * height), last_top), last_top, self.generator), start
        return _randint(0, last_top, self.generator), start


class CenterCrop(_Crop):
    """Central ``height × width`` crop."""

    def origin(self, height: int, width: int) -> tuple[int, int]:
        return (height - self.height) // 2, (width - self.width) // 2


class BottomRightCrop(_Crop):
    """Bottom-right ``height × width`` crop (Scene Flow evaluation: 512 × 960)."""

    def origin(self, height: int, width: int) -> tuple[int, int]:
        return height - self.height, width - self.width


class RandomScale:
    """Resize the sample by a factor drawn log-uniformly from ``scale`` (disparities scale with it).

    Images are resized bilinearly (antialiased when shrinking). Disparity is resampled as a
    valid-weighted bilinear average where all of a pixel's sources are known, so unknown pixels
    never leak into known ones; every other resampled pixel is known where a known source pixel
    lands nearest to it (the nearer surface where several do). Sparse ground truth (KITTI's LiDAR,
    ~20 % of the pixels) would otherwise keep only its dense patches: a quarter of its points, the
    cars' fitted models rather than the scattered background. Apply before the crop.

    ``min_size`` (H, W): a sample the drawn factor would make smaller than that is scaled just enough
    to reach it (RAFT-Stereo's augmentor does so for its crop), so that a crop of that size needs no
    padding.
    """

    def __init__(self, scale: tuple[float, float] = (0.8, 1.25), generator: torch.Generator | None = None,
                 min_size: tuple[int, int] | None = None) -> None:
        low, high = float(scale[0]), float(scale[1])
        if not 0 < low <= high:
            raise InputError(f"scale range must be 0 < low <= high, got {scale}")
        self.log_range = (math.log(low), math.log(high))
        self.generator = generator
        self.min_size = min_size

    def __call__(self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, valid: torch.Tensor) -> Sample:
        factor = math.exp(_uniform(*self.log_range, self.generator))
        height, width = left.shape[-2:]
        if self.min_size is not None:
            factor = max(factor, self.min_size[0] / height, self.min_size[1] / width)
        size = (max(round(height * factor), 1), max(round(width * factor), 1))
        if size == (height, width):
            return left, right, disparity, valid
        left, right = (F.interpolate(image[None], size=size, mode="bilinear", align_corners=False,
                                     antialias=factor < 1)[0].clamp(0, 1) for image in (left, right))
        weight = valid.float()
        known = torch.where(valid, disparity, torch.zeros_like(disparity))
        sums = F.interpolate(torch.stack([known * weight, weight])[None], size=size, mode="bilinear",
                             align_corners=False)[0]
        interpolated = sums[1] > 1 - 1e-4
        scale_x = size[1] / width
        scattered, landed = _scatter_known(disparity * scale_x, valid, size)
        new_disparity = torch.where(interpolated, sums[0] / sums[1].clamp_min(1e-6) * scale_x,
                                    torch.where(landed, scattered, torch.zeros_like(scattered)))
        return left, right, new_disparity, interpolated | landed


def _scatter_known(disparity: torch.Tensor, valid: torch.Tensor, size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Every known pixel of ``disparity`` moved to the nearest pixel of a ``size`` grid (pixel centres
    scaled, as bilinear resizing aligns them), the largest disparity where several land on one;
    returns the map and where something landed."""
    (height, width), (new_h, new_w) = disparity.shape, size
    ys, xs = valid.nonzero(as_tuple=True)
    ys = ((ys + 0.5) * (new_h / height) - 0.5).round().long().clamp_(0, new_h - 1)
    xs = ((xs + 0.5) * (new_w / width) - 0.5).round().long().clamp_(0, new_w - 1)
    flat = torch.full((new_h * new_w,), -math.inf, dtype=disparity.dtype)
    flat.scatter_reduce_(0, ys * new_w + xs, disparity[valid], reduce="amax")
    landed = flat > -math.inf
    return flat.view(new_h, new_w), landed.view(new_h, new_w)


class RandomVerticalFlip:
    """Flip both views and the disparity upside down with probability ``p``.

    Rectified rows stay paired, so the geometry is unchanged (a horizontal flip would not be: it turns
    the left view into a right one).
    """

    def __init__(self, p: float = 0.5, generator: torch.Generator | None = None) -> None:
        self.p, self.generator = p, generator

    def __call__(self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, valid: torch.Tensor) -> Sample:
        if _uniform(0.0, 1.0, self.generator) >= self.p:
            return left, right, disparity, valid
        return left.flip(-2), right.flip(-2), disparity.flip(-2), valid.flip(-2)


# ----------------------------------------------------------------------------- padding

class _Pad:
    """Pad all four maps (images with ``value``, disparity 0, valid False) on the ``anchor`` sides."""

    def __init__(self, anchor: str, value: float = 0.0) -> None:
        if anchor not in PAD_ANCHORS:
            raise InputError(f"unknown pad anchor {anchor!r}: expected one of {', '.join(PAD_ANCHORS)}")
        self.anchor, self.value = anchor, value

    def extra(self, height: int, width: int) -> tuple[int, int]:
        raise NotImplementedError

    def padding(self, height: int, width: int) -> tuple[int, int, int, int]:
        """``(top, bottom, left, right)`` padding of a ``height × width`` input."""
        extra_h, extra_w = self.extra(height, width)
        vertical, horizontal = self.anchor.split("_")
        top, bottom = (extra_h, 0) if vertical == "top" else (0, extra_h)
        left, right = (extra_w, 0) if horizontal == "left" else (0, extra_w)
        return top, bottom, left, right

    def __call__(self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, valid: torch.Tensor) -> Sample:
        top, bottom, start, end = self.padding(*left.shape[-2:])
        pad = (start, end, top, bottom)
        left, right = (F.pad(image, pad, value=self.value) for image in (left, right))
        return left, right, F.pad(disparity, pad, value=0.0), F.pad(valid, pad, value=False)

    def unpad(self, output: torch.Tensor, height: int, width: int) -> torch.Tensor:
        """Crop a padded output (last two dims) back to the original ``height × width``."""
        top, _, start, _ = self.padding(height, width)
        return output[..., top:top + height, start:start + width]


class PadTopRight(_Pad):
    """Pad top and right to a fixed ``height × width`` (KITTI evaluation: 384 × 1248, zeros, applied
    after :class:`Normalize`)."""

    def __init__(self, height: int = 384, width: int = 1248, value: float = 0.0) -> None:
        super().__init__("top_right", value)
        self.height, self.width = int(height), int(width)

    def extra(self, height: int, width: int) -> tuple[int, int]:
        if height > self.height or width > self.width:
            raise InputError(f"cannot pad a {height}x{width} sample to {self.height}x{self.width}: it is larger")
        return self.height - height, self.width - width


class PadToMultiple(_Pad):
    """Pad to the next multiple of ``multiple`` on the ``anchor`` sides (Middlebury evaluation:
    ``top_left`` with black pixels, before :class:`Normalize`)."""

    def __init__(self, multiple: int, anchor: str = "top_right", value: float = 0.0) -> None:
        super().__init__(anchor, value)
        if int(multiple) < 1:
            raise InputError(f"pad multiple must be a positive integer, got {multiple}")
        self.multiple = int(multiple)

    def extra(self, height: int, width: int) -> tuple[int, int]:
        return -height % self.multiple, -width % self.multiple


# ----------------------------------------------------------------------------- photometric

class AsymmetricPhotometric:
    """Independent colour changes of each view (released Fast-ACVNet augmentation), in this order:
    brightness U(0.5, 2), gamma U(0.8, 1.2), contrast U(0.8, 1.2), saturation U(0, 1.4).

    Images must be in [0, 1] (apply before :class:`Normalize`); results stay in [0, 1].
    """

    def __init__(self, brightness: tuple[float, float] = (0.5, 2.0), gamma: tuple[float, float] = (0.8, 1.2),
                 contrast: tuple[float, float] = (0.8, 1.2), saturation: tuple[float, float] = (0.0, 1.4),
                 generator: torch.Generator | None = None) -> None:
        self.adjustments = ((TF.adjust_brightness, brightness), (TF.adjust_gamma, gamma),
                            (TF.adjust_contrast, contrast), (TF.adjust_saturation, saturation))
        self.generator = generator

    def _jitter(self, image: torch.Tensor) -> torch.Tensor:
        for adjust, (low, high) in self.adjustments:
            image = adjust(image, _uniform(low, high, self.generator))
        return image

    def __call__(self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, valid: torch.Tensor) -> Sample:
        return self._jitter(left), self._jitter(right), disparity, valid


class CameraJitter:
    """Mild colour changes as two cameras of one rig differ: a shared change of both views
    (brightness, contrast, gamma, saturation, per-channel gain) and a much smaller independent one
    per view (brightness and per-channel gain within ``asymmetry``), then sensor noise. RGB images.

    ``strength`` scales the shared ranges (brightness 1 ± 0.3·s, contrast and gamma 1 ± 0.2·s,
    saturation 1 ± 0.3·s, channel gains 1 ± 0.05·s). Images in [0, 1] (before :class:`Normalize`).
    """

    def __init__(self, strength: float = 1.0, asymmetry: float = 0.03, noise: float = 0.01,
                 generator: torch.Generator | None = None) -> None:
        self.strength, self.asymmetry, self.noise = strength, asymmetry, noise
        self.generator = generator

    def _around_one(self, spread: float) -> float:
        return _uniform(1 - spread, 1 + spread, self.generator)

    def _gains(self, spread: float) -> torch.Tensor:
        return torch.tensor([self._around_one(spread) for _ in range(3)]).view(3, 1, 1)

    def __call__(self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, valid: torch.Tensor) -> Sample:
        s = self.strength
        brightness, contrast = self._around_one(0.3 * s), self._around_one(0.2 * s)
        gamma, saturation = self._around_one(0.2 * s), self._around_one(0.3 * s)
        gains = self._gains(0.05 * s)
        views = []
        for image in (left, right):
            image = TF.adjust_saturation(image, saturation) * gains * self._gains(self.asymmetry)
            image = TF.adjust_contrast(image.clamp(0, 1), contrast)
            image = (image * brightness * self._around_one(self.asymmetry)).clamp(0, 1) ** gamma
            if self.noise > 0:
                image = image + self.noise * torch.randn(image.shape, generator=self.generator)
            views.append(image.clamp(0, 1))
        return views[0], views[1], disparity, valid


class RightOcclusion:
    """With probability ``p``, fill a random rectangle of the right image with its mean colour.

    Half-sizes U(35, 100) rows × U(25, 75) columns, as in the released code (whose first image
    axis is the row axis); the centre keeps the rectangle inside the frame when it fits.
    """

    def __init__(self, p: float = 0.5, half_height: tuple[float, float] = (35, 100),
                 half_width: tuple[float, float] = (25, 75), generator: torch.Generator | None = None) -> None:
        self.p, self.half_height, self.half_width = p, half_height, half_width
        self.generator = generator

    def _span(self, size: int, half_range: tuple[float, float]) -> slice:
        half = int(_uniform(*half_range, self.generator))
        centre = int(_uniform(min(half, size - half), max(half, size - half), self.generator))
        return slice(max(centre - half, 0), centre + half)

    def __call__(self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, valid: torch.Tensor) -> Sample:
        if _uniform(0.0, 1.0, self.generator) >= self.p:
            return left, right, disparity, valid
        rows = self._span(right.shape[-2], self.half_height)
        cols = self._span(right.shape[-1], self.half_width)
        right = right.clone()
        right[..., rows, cols] = right.mean(dim=(-2, -1), keepdim=True)
        return left, right, disparity, valid


class Normalize:
    """ImageNet mean/std normalisation of both views (the models' input convention)."""

    def __init__(self, mean: Sequence[float] = IMAGENET_MEAN, std: Sequence[float] = IMAGENET_STD) -> None:
        self.mean = torch.tensor(mean, dtype=torch.float32).view(-1, 1, 1)
        self.std = torch.tensor(std, dtype=torch.float32).view(-1, 1, 1)

    def __call__(self, left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, valid: torch.Tensor) -> Sample:
        return (left - self.mean) / self.std, (right - self.mean) / self.std, disparity, valid
