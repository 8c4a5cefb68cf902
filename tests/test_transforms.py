"""Tests of acvstereo.data.transforms: crops, padding, photometric, occlusion, normalisation."""
from __future__ import annotations

import pytest
import torch

from acvstereo.data import transforms as T
from acvstereo.errors import InputError


def _sample(height: int = 20, width: int = 30):
    """A sample whose maps encode their coordinates, so misaligned crops show."""
    rows = torch.arange(height, dtype=torch.float32).view(-1, 1).expand(height, width)
    cols = torch.arange(width, dtype=torch.float32).view(1, -1).expand(height, width)
    coords = rows * 1000 + cols
    left = torch.stack([coords, coords + 1, coords + 2])
    right = left + 0.5
    return left, right, coords.clone(), (coords.long() % 3 == 0)


def _generator(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _assert_aligned(out):
    left, right, disparity, valid = out
    assert torch.equal(left[0], disparity) and torch.equal(right[0], disparity + 0.5)
    assert torch.equal(valid, disparity.long() % 3 == 0)


@pytest.mark.parametrize("crop", [T.RandomCrop(8, 12, generator=_generator()), T.CenterCrop(8, 12),
                                  T.BottomRightCrop(8, 12), T.RandomCrop(8, 12, kitti_rule=True)])
def test_crops_keep_maps_aligned(crop):
    out = crop(*_sample())
    assert [tuple(o.shape) for o in out] == [(3, 8, 12), (3, 8, 12), (8, 12), (8, 12)]
    _assert_aligned(out)


def test_fixed_crop_origins():
    assert T.CenterCrop(8, 12)(*_sample())[2][0, 0] == 6 * 1000 + 9
    assert T.BottomRightCrop(8, 12)(*_sample())[2][-1, -1] == 19 * 1000 + 29


def test_crop_larger_than_sample_is_an_error():
    with pytest.raises(InputError, match="cannot crop 8x40"):
        T.RandomCrop(8, 40)(*_sample())


def test_crop_pads_samples_smaller_than_it_when_asked():
    out = T.RandomCrop(24, 40, pad_if_smaller=True, generator=_generator())(*_sample())
    left, right, disparity, valid = out
    assert left.shape == (3, 24, 40) and valid.shape == (24, 40)
    assert valid[20:].sum() == 0 and valid[:, 30:].sum() == 0 and (disparity[20:] == 0).all()
    _assert_aligned(tuple(o[..., :20, :30] for o in out))
    center = T.CenterCrop(8, 40, pad_if_smaller=True)(*_sample())
    assert center[0].shape == (3, 8, 40) and center[2][0, 0] == 6 * 1000


def test_random_crop_is_deterministic_by_seed():
    first = T.RandomCrop(8, 12, generator=_generator(3))(*_sample())[2]
    again = T.RandomCrop(8, 12, generator=_generator(3))(*_sample())[2]
    assert torch.equal(first, again)
    origins = {T.RandomCrop(8, 12, generator=_generator(s))(*_sample())[2][0, 0].item() for s in range(20)}
    assert len(origins) > 5


def test_kitti_crop_rule_statistics():
    # H=100, crop 10: top uniform over [0, 90] with p = 3/11, else over [30, 90].
    crop = T.RandomCrop(10, 4, kitti_rule=True, generator=_generator(1))
    tops = torch.tensor([crop.origin(100, 4)[0] for _ in range(6000)], dtype=torch.float32)
    assert tops.min() >= 0 and tops.max() <= 90
    expected_low = 3 / 11 * 30 / 91
    assert abs((tops < 30).float().mean().item() - expected_low) < 0.02
    plain = T.RandomCrop(10, 4, generator=_generator(1))
    plain_tops = torch.tensor([plain.origin(100, 4)[0] for _ in range(6000)], dtype=torch.float32)
    assert abs((plain_tops < 30).float().mean().item() - 30 / 91) < 0.03


def test_pad_top_right_and_unpad():
    pad = T.PadTopRight(24, 40)
    left, right, disparity, valid = pad(*_sample())
    assert left.shape == (3, 24, 40) and valid.shape == (24, 40)
    assert pad.padding(20, 30) == (4, 0, 0, 10)
    assert left[:, :4].abs().sum() == 0 and left[:, :, 30:].abs().sum() == 0 and not valid[:4].any()
    _assert_aligned(tuple(pad.unpad(o, 20, 30) for o in (left, right, disparity, valid)))
    with pytest.raises(InputError, match="larger"):
        T.PadTopRight(16, 40)(*_sample())


@pytest.mark.parametrize("anchor, expected", [("top_left", (12, 0, 2, 0)), ("top_right", (12, 0, 0, 2)),
                                              ("bottom_right", (0, 12, 0, 2))])
def test_pad_to_multiple(anchor, expected):
    pad = T.PadToMultiple(16, anchor=anchor, value=-1.0)
    assert pad.padding(20, 30) == expected
    left, right, disparity, valid = pad(*_sample())
    assert left.shape == (3, 32, 32) and disparity.shape == (32, 32)
    assert (left == -1).sum() == 3 * (32 * 32 - 20 * 30) and (disparity == 0).sum() >= 32 * 32 - 20 * 30
    _assert_aligned(tuple(pad.unpad(o, 20, 30) for o in (left, right, disparity, valid)))


def test_pad_rejects_bad_arguments():
    with pytest.raises(InputError, match="unknown pad anchor"):
        T.PadToMultiple(16, anchor="middle")
    with pytest.raises(InputError, match="positive integer"):
        T.PadToMultiple(0)


def _image_sample(seed: int = 0):
    g = _generator(seed)
    left, right = torch.rand(3, 16, 24, generator=g), torch.rand(3, 16, 24, generator=g)
    disparity = torch.rand(16, 24, generator=g) * 10
    return left, right, disparity, disparity > 5


def test_photometric_keeps_range_and_is_asymmetric():
    sample = _image_sample()
    left, right, disparity, valid = T.AsymmetricPhotometric(generator=_generator(5))(*sample)
    assert left.min() >= 0 and left.max() <= 1 and right.min() >= 0 and right.max() <= 1
    assert not torch.allclose(left, sample[0]) and not torch.allclose(right, sample[1])
    assert torch.equal(disparity, sample[2]) and torch.equal(valid, sample[3])
    # Same input in both views, different factors per view.
    same = T.AsymmetricPhotometric(generator=_generator(5))(sample[0], sample[0], disparity, valid)
    assert not torch.allclose(same[0], same[1])


def test_photometric_is_deterministic_by_seed():
    first = T.AsymmetricPhotometric(generator=_generator(9))(*_image_sample())
    again = T.AsymmetricPhotometric(generator=_generator(9))(*_image_sample())
    assert all(torch.equal(a, b) for a, b in zip(first, again))


def test_photometric_identity_factors():
    sample = _image_sample()
    identity = T.AsymmetricPhotometric((1, 1), (1, 1), (1, 1), (1, 1))(*sample)
    assert torch.allclose(identity[0], sample[0], atol=1e-6) and torch.allclose(identity[1], sample[1], atol=1e-6)


def test_right_occlusion_only_touches_right_image():
    g = _generator(7)
    left, right = torch.rand(3, 240, 320, generator=g), torch.rand(3, 240, 320, generator=g)
    disparity, valid = torch.zeros(240, 320), torch.ones(240, 320, dtype=torch.bool)
    out = T.RightOcclusion(p=1.0, generator=_generator(2))(left, right, disparity, valid)
    assert torch.equal(out[0], left) and torch.equal(out[2], disparity) and torch.equal(out[3], valid)
    changed = (out[1] != right).any(dim=0)
    rows, cols = changed.any(dim=1).nonzero(), changed.any(dim=0).nonzero()
    height, width = rows.max() - rows.min() + 1, cols.max() - cols.min() + 1
    assert 2 * 35 - 2 <= height <= 2 * 100 and 2 * 25 - 2 <= width <= 2 * 75
    filled = out[1][:, rows.min():rows.max() + 1, cols.min():cols.max() + 1]
    assert torch.allclose(filled, right.mean(dim=(1, 2)).view(3, 1, 1).expand_as(filled))
    assert torch.equal(T.RightOcclusion(p=0.0)(left, right, disparity, valid)[1], right)


def test_right_occlusion_probability():
    occlude = T.RightOcclusion(p=0.3, generator=_generator(4))
    sample = _image_sample()
    hits = sum(not torch.equal(occlude(*sample)[1], sample[1]) for _ in range(400))
    assert 0.2 < hits / 400 < 0.4


def test_normalize_and_compose():
    left = torch.full((3, 2, 2), 0.5)
    out = T.Compose([T.Normalize(), T.PadTopRight(4, 4)])(left, left, torch.ones(2, 2), torch.ones(2, 2, dtype=bool))
    expected = (0.5 - torch.tensor(T.IMAGENET_MEAN)) / torch.tensor(T.IMAGENET_STD)
    assert torch.allclose(out[0][:, -1, 0], expected) and out[0][:, 0, 0].abs().sum() == 0
    assert out[2].shape == (4, 4)


def _ramp_sample(height: int = 40, width: int = 60):
    """A left image that is a horizontal ramp and a constant disparity, all valid except one hole."""
    ramp = torch.linspace(0, 1, width).expand(height, width)
    left = torch.stack([ramp, ramp, ramp])
    disparity = torch.full((height, width), 8.0)
    valid = torch.ones(height, width, dtype=torch.bool)
    valid[10:14, 20:24] = False
    return left, left.clone(), torch.where(valid, disparity, torch.zeros_like(disparity)), valid


@pytest.mark.parametrize("factor", [0.5, 0.8, 1.5])
def test_random_scale_scales_size_and_disparity(factor):
    left, right, disparity, valid = T.RandomScale((factor, factor))(*_ramp_sample())
    assert left.shape == (3, round(40 * factor), round(60 * factor)) and valid.shape == left.shape[1:]
    assert torch.allclose(disparity[valid], torch.tensor(8.0 * round(60 * factor) / 60), atol=1e-4)
    assert (disparity[~valid] == 0).all() and 0 < (~valid).sum() < 0.05 * valid.numel()
    assert left.min() >= 0 and left.max() <= 1


def _sparse_slanted_sample(height: int = 60, width: int = 90):
    """Ground truth on every sixth pixel (rows 0, 3, …; columns 0, 2, …) of a plane 10 + 0.1·x,
    like KITTI's scattered LiDAR points: no 2×2 block of it is fully known."""
    cols = torch.arange(width, dtype=torch.float32).expand(height, width)
    valid = (torch.arange(height).view(-1, 1) % 3 == 0) & (torch.arange(width) % 2 == 0)
    disparity = torch.where(valid, 10 + 0.1 * cols, torch.zeros_like(cols))
    image = torch.rand(3, height, width, generator=_generator(1))
    return image, image.clone(), disparity, valid


@pytest.mark.parametrize("factor", [0.8, 1.25])
def test_random_scale_keeps_sparse_ground_truth(factor):
    _, _, disparity, valid = T.RandomScale((factor, factor))(*_sparse_slanted_sample())
    height, width = valid.shape
    known_sources = 20 * 45
    assert valid.sum() >= 0.9 * min(known_sources, height * width)
    scale_x = width / 90
    source_x = (torch.arange(width) + 0.5) / scale_x - 0.5
    plane = ((10 + 0.1 * source_x) * scale_x).expand(height, width)
    # A point moves by at most half a target pixel: its value is off the plane by at most 0.1 / 2.
    assert (disparity[valid] - plane[valid]).abs().max() <= 0.05 + 1e-4
    assert (disparity[~valid] == 0).all()


def test_random_scale_keeps_the_nearer_surface_where_sparse_points_merge():
    disparity = torch.tensor([[5.0, 9.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    valid = disparity > 0
    image = torch.zeros(3, 2, 4)
    _, _, small, small_valid = T.RandomScale((0.5, 0.5))(image, image, disparity, valid)
    assert small_valid.tolist() == [[True, False]] and small[0, 0] == pytest.approx(4.5)


def test_random_scale_draws_within_its_range_and_rejects_bad_ranges():
    scale = T.RandomScale((0.8, 1.25), generator=_generator(3))
    widths = {scale(*_ramp_sample())[0].shape[-1] for _ in range(30)}
    assert min(widths) >= 48 and max(widths) <= 75 and len(widths) > 5
    with pytest.raises(InputError, match="scale range"):
        T.RandomScale((1.2, 0.9))


def test_random_scale_with_a_minimum_size_scales_small_samples_up_to_it():
    # A 40x60 sample at factor 0.5 would be 20x30: with min_size (32, 64) it becomes 43x64.
    left, _, disparity, valid = T.RandomScale((0.5, 0.5), min_size=(32, 64))(*_ramp_sample())
    assert left.shape == (3, 43, 64)
    assert torch.allclose(disparity[valid], torch.tensor(8.0 * 64 / 60), atol=1e-4)
    # Where the drawn factor already fits, the minimum changes nothing (the same draws).
    plain = T.RandomScale((0.8, 1.25), generator=_generator(4))
    fitted = T.RandomScale((0.8, 1.25), generator=_generator(4), min_size=(16, 16))
    for _ in range(5):
        assert all(torch.equal(a, b) for a, b in zip(plain(*_ramp_sample()), fitted(*_ramp_sample())))


def test_vertical_flip_flips_everything_or_nothing():
    sample = _sample()
    flipped = T.RandomVerticalFlip(p=1.0)(*sample)
    assert all(torch.equal(a.flip(-2), b) for a, b in zip(sample, flipped))
    _assert_aligned(flipped)
    assert all(torch.equal(a, b) for a, b in zip(sample, T.RandomVerticalFlip(p=0.0)(*sample)))


def test_camera_jitter_is_mild_shared_and_mostly_symmetric():
    sample = _image_sample()
    left, right, disparity, valid = T.CameraJitter(generator=_generator(2))(sample[0], sample[0], *sample[2:])
    assert left.min() >= 0 and left.max() <= 1 and torch.equal(disparity, sample[2])
    assert not torch.allclose(left, sample[0], atol=0.02)  # the shared change is visible ...
    assert (left - right).abs().mean() < 0.05  # ... the views differ only slightly
    strong = T.AsymmetricPhotometric(generator=_generator(2))(sample[0], sample[0], *sample[2:])
    assert (left - right).abs().mean() < (strong[0] - strong[1]).abs().mean()
    again = T.CameraJitter(generator=_generator(2))(sample[0], sample[0], *sample[2:])
    assert torch.equal(again[0], left)
