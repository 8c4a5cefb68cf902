"""The vectorised cost volumes against the released per-disparity Python loops."""
from __future__ import annotations

import pytest
import torch

from acvstereo.modules import volumes
from acvstereo.modules.chunking import row_chunks
from acvstereo.modules.layout import channels_last_format, is_channels_last
from acvstereo.modules.volumes import (
    concat_volume,
    groupwise_correlation_volume,
    l2_normalize_groups,
    shifted_right_view,
)


def _loop_gwc(left, right, num_disp, num_groups):
    batch, channels, height, width = left.shape
    out = left.new_zeros(batch, num_groups, num_disp, height, width)
    for d in range(num_disp):
        product = left[..., d:] * (right[..., :-d] if d else right)
        out[:, :, d, :, d:] = product.view(batch, num_groups, channels // num_groups, height, -1).mean(2)
    return out


def _loop_concat(left, right, num_disp):
    batch, channels, height, width = left.shape
    out = left.new_zeros(batch, 2 * channels, num_disp, height, width)
    for d in range(num_disp):
        out[:, :channels, d] = left
        out[:, channels:, d, :, d:] = right[..., :-d] if d else right
    return out


def _features(channels=16, height=5, width=11, batch=2):
    generator = torch.Generator().manual_seed(0)
    return (torch.randn(batch, channels, height, width, generator=generator),
            torch.randn(batch, channels, height, width, generator=generator))


@pytest.mark.parametrize("num_disp", [1, 4, 11, 14])
def test_groupwise_correlation_equals_loop(num_disp):
    left, right = _features()
    torch.testing.assert_close(groupwise_correlation_volume(left, right, num_disp, 4), _loop_gwc(left, right, num_disp, 4))


def test_groupwise_correlation_in_row_chunks_equals_loop(monkeypatch):
    monkeypatch.setattr(volumes, "_CHUNK_ELEMENTS", 16 * 11 * 6 * 2)  # two rows per chunk
    left, right = _features()
    torch.testing.assert_close(groupwise_correlation_volume(left, right, 6, 8), _loop_gwc(left, right, 6, 8))


def test_row_chunks_are_small_and_one_chunk_for_a_symbolic_height():
    eager = row_chunks(96, volumes._CHUNK_ELEMENTS // 4, volumes._CHUNK_ELEMENTS)
    assert len(eager) == 24 and eager[0] == slice(0, 4) and eager[-1] == slice(92, 96)
    assert row_chunks(5, 10, 3) == [slice(i, i + 1) for i in range(5)]  # at least one row per chunk
    counts = []

    class Rows(torch.nn.Module):
        def forward(self, x):
            chunks = row_chunks(x.shape[0], 10, 30)
            counts.append(len(chunks))
            return torch.cat([x[rows] * 2 for rows in chunks])

    x = torch.randn(8, 10)
    torch.export.export(Rows(), (x,), strict=False)  # static: the chunks unroll
    torch.export.export(Rows(), (x,), dynamic_shapes={"x": {0: torch.export.Dim("rows", min=2)}}, strict=False)
    assert counts == [3, 1]


@pytest.mark.parametrize("num_disp", [6, 14])  # 14 > the width: the last planes are all zero
def test_groupwise_correlation_per_disparity_when_exporting(monkeypatch, num_disp):
    monkeypatch.setattr(torch.compiler, "is_exporting", lambda: True)
    left, right = _features()
    expected = _loop_gwc(left, right, num_disp, 8)
    assert torch.equal(groupwise_correlation_volume(left, right, num_disp, 8), expected)


def test_groupwise_correlation_rejects_uneven_groups():
    left, right = _features(channels=10)
    with pytest.raises(ValueError, match="10 feature channels cannot be split into 4 groups"):
        groupwise_correlation_volume(left, right, 3, 4)


@pytest.mark.parametrize("num_disp", [1, 7, 13])
def test_concat_volume_equals_loop(num_disp):
    left, right = _features(channels=6)
    torch.testing.assert_close(concat_volume(left, right, num_disp), _loop_concat(left, right, num_disp))


def test_shifted_right_view_is_right_shifted_by_d():
    _, right = _features(channels=3)
    view = shifted_right_view(right, 5)
    assert view.shape == (2, 3, 5, 11, 5)
    for d in range(5):
        torch.testing.assert_close(view[..., d:, d], right[..., : 11 - d])
        assert torch.all(view[..., :d, d] == 0)


def test_l2_normalize_groups_gives_unit_groups():
    features, _ = _features(channels=12)
    normalised = l2_normalize_groups(features, 3)
    norms = normalised.view(2, 3, 4, 5, 11).norm(dim=2)
    torch.testing.assert_close(norms, torch.ones_like(norms), atol=1e-4, rtol=0)
    expected = features.view(2, 3, 4, 5, 11) / (features.view(2, 3, 4, 5, 11).norm(dim=2, keepdim=True) + 1e-5)
    torch.testing.assert_close(normalised, expected.view(2, 12, 5, 11))


@pytest.mark.parametrize("width,num_disp", [(11, 4), (11, 16), (52, 12), (100, 24)])
@pytest.mark.parametrize("layout", ["channels_last", "bf16"])
def test_fast_path_correlation_is_the_loop_as_matrix_products(width, num_disp, layout):
    left, right = _features(channels=16, width=width)
    expected = _loop_gwc(left, right, num_disp, 4)
    if layout == "channels_last":
        left, right = (t.contiguous(memory_format=torch.channels_last) for t in (left, right))
        tolerance = 1e-6
    else:
        left, right = left.bfloat16(), right.bfloat16()
        expected = _loop_gwc(left.float(), right.float(), num_disp, 4)
        tolerance = 2e-2
    volume = groupwise_correlation_volume(left, right, num_disp, 4)
    assert volume.shape == expected.shape
    # widths with a divisor near the tile width (52, 100) need no padding: the volume is channels-last
    assert volume.is_contiguous(memory_format=torch.channels_last_3d) == (layout == "channels_last" and width > 11)
    torch.testing.assert_close(volume.float(), expected, atol=tolerance, rtol=0)


def test_fast_path_correlation_has_gradients():
    left, right = (t.double().requires_grad_() for t in _features(channels=4, height=2, width=9, batch=1))
    assert torch.autograd.gradcheck(lambda a, b: volumes._groupwise_tiled_matmul(a, b, 5, 2), (left, right))


def test_is_channels_last_tells_the_fast_path_layouts():
    image, volume = torch.randn(1, 3, 4, 5), torch.randn(1, 3, 2, 4, 5)
    assert not is_channels_last(image) and not is_channels_last(volume)
    assert is_channels_last(image.contiguous(memory_format=torch.channels_last))
    assert is_channels_last(volume.contiguous(memory_format=torch.channels_last_3d))
    assert not is_channels_last(torch.randn(1, 1, 4, 5).contiguous(memory_format=torch.channels_last))  # both
    assert not is_channels_last(torch.randn(3, 4))


def test_channels_last_format_names_the_layout_of_4d_and_5d_tensors():
    assert channels_last_format(4) is torch.channels_last
    assert channels_last_format(5) is torch.channels_last_3d
    assert channels_last_format(3) is None and channels_last_format(6) is None
