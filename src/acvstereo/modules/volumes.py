"""Cost volumes built from left/right feature maps, vectorised over disparities.

The released code fills volumes with a Python loop over the D disparities. Here the right features are
zero-padded on the left by D-1 columns and viewed through ``Tensor.unfold`` so that one strided view
holds ``right(x - d)`` for every d. The group-wise correlation takes its products in small row chunks
(a few MB, so they stay in cache: with 256 MB chunks this build was 4.6x slower than the released
loop) and on the unflipped view (a negative stride defeats vectorisation), flipping the reduced
result instead.
The arithmetic per element is the reference's (product, then mean over the group), so the numbers are
the same. Exported graphs build the group-wise correlation one disparity at a time instead (a graph
holds no row loop over a symbolic height, and the whole-volume product would be 8× the volume).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from .chunking import row_chunks

__all__ = [
    "shifted_right_view",
    "groupwise_correlation_volume",
    "concat_volume",
    "l2_normalize_groups",
]

# Elements of the per-chunk product tensor [B, C, rows, W, D] (16 MB fp32: cache-sized).
_CHUNK_ELEMENTS = 4 * 1024 * 1024


def _reversed_shift_view(right: torch.Tensor, num_disp: int) -> torch.Tensor:
    """A view ``[B, C, H, W, D]`` whose ``[..., x, j]`` is ``right[..., x - (D - 1 - j)]``."""
    return F.pad(right, (num_disp - 1, 0)).unfold(3, num_disp, 1)


def shifted_right_view(right: torch.Tensor, num_disp: int) -> torch.Tensor:
    """A view ``[B, C, H, W, D]`` whose ``[..., x, d]`` is ``right[..., x - d]`` (zero where x < d)."""
    return _reversed_shift_view(right, num_disp).flip(-1)


def groupwise_correlation_volume(
    left: torch.Tensor, right: torch.Tensor, num_disp: int, num_groups: int
) -> torch.Tensor:
    """Group-wise correlation (GwcNet): ``[B, G, D, H, W]``, mean over each group's channels.

    ``volume[:, g, d, y, x] = mean_c left[g, c, y, x] * right[g, c, y, x - d]``, zero where x < d.
    """
    batch, channels, height, width = left.shape
    if channels % num_groups:
        raise ValueError(f"{channels} feature channels cannot be split into {num_groups} groups")
    per_group = channels // num_groups
    if torch.compiler.is_exporting():
        return _groupwise_per_disparity(left, right, num_disp, num_groups)
    shifted = _reversed_shift_view(right, num_disp)
    out = left.new_empty(batch, num_groups, num_disp, height, width)
    for rows in row_chunks(height, channels * width * num_disp, _CHUNK_ELEMENTS):
        product = left[:, :, rows, :, None] * shifted[:, :, rows]
        product = product.view(batch, num_groups, per_group, product.shape[2], width, num_disp)
        out[:, :, :, rows] = product.mean(dim=2).flip(-1).permute(0, 1, 4, 2, 3)
    return out


def _groupwise_per_disparity(left: torch.Tensor, right: torch.Tensor, num_disp: int, num_groups: int) -> torch.Tensor:
    """The same volume, one disparity at a time (the released loop), for exported graphs.

    A graph cannot loop over a symbolic height, and the whole-volume product is 8× the volume
    (1.8 GB for ACVNet at 384×1248); ``num_disp`` is fixed, so this loop unrolls into the graph and
    holds one disparity's product at a time.
    """
    batch, channels, height, width = left.shape
    padded = F.pad(right, (num_disp - 1, 0))  # right(x - d) = padded[x + num_disp - 1 - d], zero for x < d
    planes = []
    for d in range(num_disp):
        start = num_disp - 1 - d
        product = left * padded[..., start : start + width]
        planes.append(product.view(batch, num_groups, channels // num_groups, height, width).mean(dim=2))
    return torch.stack(planes, dim=2)


def l2_normalize_groups(features: torch.Tensor, num_groups: int, eps: float = 1e-5) -> torch.Tensor:
    """Divide each group of channels by its L2 norm plus ``eps`` (the released Fast-ACVNet rule)."""
    batch, channels, height, width = features.shape
    grouped = features.view(batch, num_groups, channels // num_groups, height, width)
    grouped = grouped / (torch.norm(grouped, 2, dim=2, keepdim=True) + eps)
    return grouped.view(batch, channels, height, width)


def concat_volume(
    left: torch.Tensor, right: torch.Tensor, num_disp: int, *, zero_left_invalid: bool = False
) -> torch.Tensor:
    """Concatenation volume ``[B, 2C, D, H, W]`` as released ACVNet builds it.

    The left half holds ``left`` at every d (the released ACVNet does *not* zero it where x < d;
    GwcNet and PSMNet do: ``zero_left_invalid=True``); the right half holds ``right(x - d)``, zero
    where x < d.
    """
    shifted = shifted_right_view(right, num_disp).permute(0, 1, 4, 2, 3)
    left_half = left.unsqueeze(2).expand(-1, -1, num_disp, -1, -1)
    if zero_left_invalid:
        columns = torch.arange(left.shape[-1], device=left.device)
        valid = columns.view(1, -1) >= torch.arange(num_disp, device=left.device).view(-1, 1)
        left_half = left_half * valid.view(1, 1, num_disp, 1, -1).to(left.dtype)
    return torch.cat((left_half, shifted), dim=1)
