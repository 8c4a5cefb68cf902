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

The fast precisions (features in channels-last layout or in a reduced precision: not the exact
path) take the correlation as matrix products instead: for a tile of T columns and its window of
T + D - 1 right columns, ``left_tile @ right_window`` holds every product the tile needs (and some
it does not: (T + D - 1) / D of the work), and the band of D diagonals is a strided view of it.
Measured on a 2-core AMX CPU, bf16: ACVNet's 40-group volume at 384x1248 0.36 → 0.18 s, Fast-ACVNet's
24 → 2.6 ms; the sums are regrouped, so not the exact path.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from .chunking import row_chunks
from .layout import is_channels_last

__all__ = [
    "shifted_right_view",
    "groupwise_correlation_volume",
    "concat_volume",
    "l2_normalize_groups",
]

# Elements of the per-chunk product tensor [B, C, rows, W, D] (16 MB fp32: cache-sized).
_CHUNK_ELEMENTS = 4 * 1024 * 1024
# Columns per matrix-product tile of the fast path (16-64 measured alike; 128 is 1.5x slower).
_TILE = 32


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
    if _is_fast_path(left):
        return _groupwise_tiled_matmul(left, right, num_disp, num_groups)
    shifted = _reversed_shift_view(right, num_disp)
    out = left.new_empty(batch, num_groups, num_disp, height, width)
    for rows in row_chunks(height, channels * width * num_disp, _CHUNK_ELEMENTS):
        product = left[:, :, rows, :, None] * shifted[:, :, rows]
        product = product.view(batch, num_groups, per_group, product.shape[2], width, num_disp)
        out[:, :, :, rows] = product.mean(dim=2).flip(-1).permute(0, 1, 4, 2, 3)
    return out


def _is_fast_path(features: torch.Tensor) -> bool:
    """Features of a model prepared for a fast precision: channels-last (``prepare_model``'s layout)
    or reduced precision (autocast). The exact path's features are contiguous float32."""
    return features.dtype != torch.float32 or is_channels_last(features)


def _tile_width(width: int) -> int:
    """A tile width dividing ``width`` near ``_TILE`` (no padded columns), else ``_TILE``."""
    divisors = [t for t in range(_TILE // 2, 2 * _TILE + 1) if width % t == 0]
    return min(divisors, key=lambda t: abs(t - _TILE)) if divisors else _TILE


def _groupwise_tiled_matmul(left: torch.Tensor, right: torch.Tensor, num_disp: int, num_groups: int) -> torch.Tensor:
    """The group-wise correlation as one batched matrix product per tile of columns, written once
    into the layout of the features (channels-last features: a ``channels_last_3d`` volume)."""
    batch, channels, height, width = left.shape
    per_group, tile = channels // num_groups, _tile_width(width)
    tiles = -(-width // tile)
    padded_width, window = tiles * tile, tile + num_disp - 1
    left_tiles = F.pad(left / per_group, (0, padded_width - width)).view(
        batch, num_groups, per_group, height, tiles, tile
    )
    # Tile n's right window, reversed: reversed_right[..., j] = right[..., n * tile + tile - 1 - j],
    # so that entry [t, j] of the product pairs left column n * tile + t with disparity
    # d = j - (tile - 1 - t): the D disparities of row t start at column tile - 1 - t, ascending.
    reversed_right = F.pad(right, (num_disp - 1, padded_width - width)).flip(-1).view(
        batch, num_groups, per_group, height, padded_width + num_disp - 1
    )
    windows = reversed_right.unfold(4, window, tile).flip(4)  # flip: window of tile n is the n-th from the end
    products = torch.matmul(left_tiles.permute(0, 1, 3, 4, 5, 2), windows.permute(0, 1, 3, 4, 2, 5))
    strides = products.stride()
    band = products.as_strided(  # [B, G, H, tiles, T, D]
        (batch, num_groups, height, tiles, tile, num_disp),
        (*strides[:4], strides[4] - strides[5], strides[5]),
        products.storage_offset() + (tile - 1) * strides[5],
    )
    layout = torch.channels_last_3d if is_channels_last(left) else torch.contiguous_format
    out = torch.empty(
        batch, num_groups, num_disp, height, padded_width, dtype=products.dtype, device=left.device,
        memory_format=layout,
    )
    out.permute(0, 1, 3, 4, 2).view(batch, num_groups, height, tiles, tile, num_disp).copy_(band)
    return out if padded_width == width else out[..., :width]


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
