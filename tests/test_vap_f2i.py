"""Hand-made checks of the Fast-ACV pieces: VAP, F2I, compact volume, top-2 regression, superpixels."""
from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from acvstereo.modules import compact_volume
from acvstereo.modules.compact_volume import compact_concat_volume, warp_right_features
from acvstereo.modules.f2i import FineToImportantSampler, top_k_indices
from acvstereo.modules.superpixel import superpixel_upsample
from acvstereo.modules.topk_regression import attention_regression, hypothesis_confidence, topk_regression
from acvstereo.modules.vap import (
    NEIGHBOUR_OFFSETS,
    VolumeAttentionPropagation,
    disparity_moments,
    sample_neighbours,
)


def _one_hot_logits(disparity: torch.Tensor, num_disp: int, sharpness: float = 30.0) -> torch.Tensor:
    """``[B, H, W]`` integer disparities -> sharp logits ``[B, 1, D, H, W]``."""
    return sharpness * F.one_hot(disparity, num_disp).permute(0, 3, 1, 2).unsqueeze(1).float()


def test_sample_neighbours_follows_released_diagonal_order_with_replicate_border():
    grid = torch.arange(12.0).view(1, 1, 3, 4)
    samples = sample_neighbours(grid)
    assert samples.shape == (1, 5, 1, 3, 4)
    y, x = 1, 1
    for m, (dy, dx) in enumerate(NEIGHBOUR_OFFSETS):
        assert samples[0, m, 0, y, x] == grid[0, 0, y + dy, x + dx]
    assert NEIGHBOUR_OFFSETS == ((-1, -1), (0, 0), (1, 1), (1, -1), (-1, 1))
    assert samples[0, 0, 0, 0, 0] == grid[0, 0, 0, 0]  # (-1, -1) at the corner: replicated


def test_disparity_moments_of_known_distributions():
    probabilities = torch.zeros(1, 8, 1, 2)
    probabilities[0, 3, 0, 0] = 1.0  # one-hot at 3
    probabilities[0, 2, 0, 1] = probabilities[0, 6, 0, 1] = 0.5  # two points at 2 and 6
    mean, variance = disparity_moments(probabilities)
    torch.testing.assert_close(mean.flatten(), torch.tensor([3.0, 4.0]))
    torch.testing.assert_close(variance.flatten(), torch.tensor([0.0, 4.0]))


def test_vap_keeps_a_uniform_one_hot_volume():
    disparity = torch.full((1, 6, 8), 5)
    logits = _one_hot_logits(disparity, 12)
    features = torch.randn(1, 4, 6, 8)
    propagated, confidence = VolumeAttentionPropagation()(
        logits, features, features, torch.tensor([-0.3]), torch.tensor([1.5])
    )
    torch.testing.assert_close(propagated, logits)
    torch.testing.assert_close(confidence, torch.full((1, 1, 6, 8), 1 / (1 + math.exp(-1.5))))


def test_vap_pixel_takes_its_sharp_confident_neighbours_disparity():
    num_disp, y, x = 12, 3, 8
    logits = _one_hot_logits(torch.full((1, 6, 12), 3), num_disp)
    logits[0, 0, :, y, x] = 0.0  # flat, hence high variance and low confidence
    features = torch.full((1, 4, 6, 12), 5.0)  # every in-image match scores 25
    propagated, confidence = VolumeAttentionPropagation()(
        logits, features, features, torch.tensor([-3.0]), torch.tensor([0.0])
    )
    assert confidence[0, 0, y, x] < 1e-6 < confidence[0, 0, 0, 0]
    assert propagated[0, 0, :, y, x].argmax() == 3
    torch.testing.assert_close(propagated[0, 0, :, y, x], logits[0, 0, :, 0, 0], atol=1e-3, rtol=0)


def test_f2i_returns_the_known_top_k_set_ascending():
    logits = torch.tensor([0.0, 5.0, 1.0, 7.0, 2.0, 6.0, 3.0, 4.0]).view(1, 1, 8, 1, 1)
    hyp = FineToImportantSampler(k=3)(logits)
    assert hyp.indices.flatten().tolist() == [1, 3, 5]
    assert hyp.disparities.dtype == torch.float32 and hyp.disparities.flatten().tolist() == [1.0, 3.0, 5.0]
    expected = F.softmax(logits, dim=2).flatten()[[1, 3, 5]]
    torch.testing.assert_close(hyp.probabilities.flatten(), expected)


def test_f2i_on_a_flat_distribution_still_picks_k_distinct_levels():
    hyp = FineToImportantSampler(k=24)(torch.zeros(1, 1, 48, 2, 3))
    indices = hyp.indices[0, 0, :, 0, 0]
    assert len(set(indices.tolist())) == 24 and torch.all(indices[1:] > indices[:-1])


def test_f2i_rejects_k_larger_than_the_range():
    with pytest.raises(ValueError, match="k=9"):
        FineToImportantSampler(k=9)(torch.zeros(1, 1, 8, 1, 1))


def test_top_k_indices_largest_first():
    values = torch.tensor([[0.1, 0.9, 0.5, 0.7]])
    assert top_k_indices(values, 2, dim=1).tolist() == [[1, 3]]


def test_warp_integer_and_fractional_shift_with_zero_padding():
    ramp = (torch.arange(8.0) + 1).view(1, 1, 1, 8).expand(1, 2, 3, 8)
    disparities = torch.stack([torch.full((3, 8), 2.0), torch.full((3, 8), 1.5)]).unsqueeze(0)
    warped = warp_right_features(ramp, disparities)
    assert warped.shape == (1, 2, 2, 3, 8)
    columns = torch.arange(8.0)
    shifted = torch.where(columns >= 2, columns - 2 + 1, torch.zeros(()))
    torch.testing.assert_close(warped[0, 1, 0, 2], shifted)
    half = torch.where(columns >= 2, columns - 1.5 + 1, torch.zeros(()))
    half[1] = 0.5  # x - d = -0.5: halfway between the zero padding and column 0 (value 1)
    torch.testing.assert_close(warped[0, 0, 1, 1], half)


def test_compact_concat_volume_weights_both_halves():
    left = torch.randn(1, 3, 2, 6)
    right = torch.randn(1, 3, 2, 6)
    hypotheses = torch.tensor([0.0, 1.0]).view(1, 2, 1, 1).expand(1, 2, 2, 6)
    weights = torch.tensor([0.25, 0.5]).view(1, 1, 2, 1, 1).expand(1, 1, 2, 2, 6)
    volume = compact_concat_volume(left, right, hypotheses, weights)
    assert volume.shape == (1, 6, 2, 2, 6)
    torch.testing.assert_close(volume[:, :3, 1], 0.5 * left)
    torch.testing.assert_close(volume[:, 3:, 0], 0.25 * right)
    torch.testing.assert_close(volume[:, 3:, 1, :, 1:], 0.5 * right[..., :-1])
    torch.testing.assert_close(volume[:, 3:, 1, :, 0], torch.zeros(1, 3, 2), atol=1e-6, rtol=0)



@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize("weighted", [True, False])
def test_channels_last_compact_volume_is_the_sampled_one(dtype, weighted):
    generator = torch.Generator().manual_seed(0)
    left, right = torch.randn(2, 4, 3, 10, generator=generator), torch.randn(2, 4, 3, 10, generator=generator)
    hypotheses = torch.randint(0, 12, (2, 5, 3, 10), generator=generator).sort(1).values.float()
    weights = torch.rand(2, 1, 5, 3, 10, generator=generator) if weighted else None
    expected = compact_concat_volume(left, right, hypotheses, weights)
    fast_left, fast_right = (t.to(dtype).contiguous(memory_format=torch.channels_last) for t in (left, right))
    with torch.no_grad():
        volume = compact_concat_volume(fast_left, fast_right, hypotheses, weights)
    assert volume.is_contiguous(memory_format=torch.channels_last_3d) and volume.dtype == dtype
    tolerance = 1e-4 if dtype == torch.float32 else 2e-2  # grid_sample's integer positions are off by rounding
    torch.testing.assert_close(volume.float(), expected, atol=tolerance, rtol=tolerance)
    with torch.no_grad():  # fractional hypotheses (VAP's) keep the sampling
        fractional = compact_concat_volume(fast_left.float(), fast_right.float(), hypotheses + 0.5, weights)
    assert not fractional.is_contiguous(memory_format=torch.channels_last_3d)

def test_top2_regression():
    cost = torch.tensor([0.0, 4.0, 1.0, 4.0 + math.log(3.0)]).view(1, 4, 1, 1)
    hypotheses = torch.tensor([2.0, 5.0, 6.0, 9.0]).view(1, 4, 1, 1)
    pred = topk_regression(cost, hypotheses, 2)
    assert pred.shape == (1, 1, 1, 1)
    torch.testing.assert_close(pred.flatten(), torch.tensor([0.25 * 5.0 + 0.75 * 9.0]))


def test_attention_regression_uses_softmax_of_the_gathered_logits():
    logits = torch.tensor([9.0, 0.0, 1.0, 5.0, 1.0]).view(1, 1, 5, 1, 1)
    indices = torch.tensor([1, 2, 4]).view(1, 1, 3, 1, 1)
    hypotheses = indices.squeeze(1).float()
    disparity, probabilities = attention_regression(logits, indices, hypotheses)
    expected = F.softmax(torch.tensor([0.0, 1.0, 1.0]), dim=0)
    torch.testing.assert_close(probabilities.flatten(), expected)
    torch.testing.assert_close(disparity.flatten(), (expected * torch.tensor([1.0, 2.0, 4.0])).sum().view(1))


def test_hypothesis_confidence_counts_mass_near_the_estimate():
    probabilities = torch.tensor([0.1, 0.2, 0.3, 0.4]).view(1, 4, 1, 1)
    hypotheses = torch.tensor([1.0, 5.0, 6.0, 20.0]).view(1, 4, 1, 1)
    confidence = hypothesis_confidence(probabilities, hypotheses, torch.full((1, 1, 1, 1), 5.5))
    torch.testing.assert_close(confidence.flatten(), torch.tensor([0.5]))


def test_superpixel_upsampling_of_a_constant_map_is_constant_inside():
    weights = F.softmax(torch.randn(1, 9, 16, 24), dim=1)
    up = superpixel_upsample(torch.full((1, 1, 4, 6), 7.0), weights)
    assert up.shape == (1, 16, 24)
    torch.testing.assert_close(up[:, 4:-4, 4:-4], torch.full((1, 8, 16), 7.0))
    assert torch.all(up <= 7.0 + 1e-5)  # zeros outside the image only pull border pixels down


def test_superpixel_upsampling_with_centre_weights_is_nearest():
    low = torch.randn(1, 1, 3, 5)
    weights = torch.zeros(1, 9, 12, 20)
    weights[:, 4] = 1.0
    expected = F.interpolate(low, scale_factor=4, mode="nearest").squeeze(1)
    torch.testing.assert_close(superpixel_upsample(low, weights), expected)


@pytest.mark.parametrize("weighted", [True, False])
def test_inference_compact_volume_is_built_in_place_with_the_same_numbers(monkeypatch, weighted):
    monkeypatch.setattr(compact_volume, "_HYPOTHESES_PER_CHUNK", 3)  # 10 hypotheses: a short last chunk
    generator = torch.Generator().manual_seed(0)
    left, right = torch.randn(2, 4, 5, 12, generator=generator), torch.randn(2, 4, 5, 12, generator=generator)
    hypotheses = 8 * torch.rand(2, 10, 5, 12, generator=generator)  # fractional: the sampling path
    weights = torch.rand(2, 1, 10, 5, 12, generator=generator) if weighted else None
    expected = compact_concat_volume(left, right, hypotheses, weights)  # recording gradients: cat path
    with torch.no_grad():
        assert torch.equal(compact_concat_volume(left, right, hypotheses, weights), expected)


def test_channels_last_compact_volume_gradients_are_the_sampled_ones():
    generator = torch.Generator().manual_seed(0)
    left, right = torch.randn(2, 4, 3, 10, generator=generator), torch.randn(2, 4, 3, 10, generator=generator)
    hypotheses = torch.randint(0, 12, (2, 5, 3, 10), generator=generator).sort(1).values.float()
    weights = torch.rand(2, 1, 5, 3, 10, generator=generator)
    upstream = torch.randn(2, 8, 5, 3, 10, generator=generator)
    grads = []
    for layout in (torch.contiguous_format, torch.channels_last):
        inputs = [left.contiguous(memory_format=layout).requires_grad_(), right.contiguous(memory_format=layout).requires_grad_(),
                  weights.clone().requires_grad_()]
        volume = compact_concat_volume(inputs[0], inputs[1], hypotheses, inputs[2])
        assert volume.is_contiguous(memory_format=torch.channels_last_3d) == (layout == torch.channels_last)
        grads.append(torch.autograd.grad(volume, inputs, upstream))
    for sampled, selected in zip(*grads):
        torch.testing.assert_close(selected, sampled, atol=1e-4, rtol=1e-4)
