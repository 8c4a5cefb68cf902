"""Training data: seeded, resumable sample order, RNG state, dataset building, mixes, sample errors."""
from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
import torch

from acvstereo.train.config import ConfigError, DataConfig, config_from_dict
from acvstereo.train.checks import validate_config
from acvstereo.train.data import (
    MixedDataset,
    SeededSamples,
    as_sample,
    build_dataset,
    build_training_set,
    build_transform,
    isolated_rng,
)
from acvstereo.distributed import DistributedContext
from acvstereo.train.distributed import ResumableDistributedSampler
from acvstereo.train.rng import capture_rng, restore_rng
from acvstereo.train.trainer import Trainer

from train_fixtures import TINY_CONFIG, helper  # noqa: F401  (fixtures)


# ----------------------------------------------------------------------------- data order and RNG


def test_seeded_samples_depend_only_on_seed_epoch_index(helper):
    samples = SeededSamples(helper.ShiftedPairs(4), seed=1)
    torch.manual_seed(123)
    first = samples[2]
    torch.manual_seed(999)  # the global RNG does not matter ...
    assert all(torch.equal(a, b) for a, b in zip(first, samples[2]))
    samples.set_epoch(0, 1)  # ... the epoch does
    assert not torch.equal(first[0], samples[2][0])
    with isolated_rng(5):
        inside = torch.rand(1)
    with isolated_rng(5):
        assert torch.equal(inside, torch.rand(1))


def test_sampler_resumes_mid_epoch_and_splits_like_one_process():
    data = list(range(10))
    whole = ResumableDistributedSampler(data, num_replicas=1, rank=0, shuffle=True, seed=4)
    whole.set_position(2, 0)
    order = list(whole)
    whole.set_position(2, 3)
    assert list(whole) == order[3:] and len(whole) == 7
    shares = []
    for rank in range(2):
        part = ResumableDistributedSampler(data, num_replicas=2, rank=rank, shuffle=True, seed=4)
        part.set_position(2, 0)
        shares.append(list(part))
    # The first global batch of 4 is the union of the two ranks' first batches of 2.
    assert sorted(order[:4]) == sorted(shares[0][:2] + shares[1][:2])


def _draw_all() -> tuple:
    return torch.rand(3).tolist(), float(np.random.rand()), random.random()


def test_rng_state_round_trip_is_checkpoint_safe(tmp_path):
    state = capture_rng()
    expected = _draw_all()
    restore_rng(state)
    assert _draw_all() == expected
    torch.save(state, tmp_path / "rng.pt")
    restore_rng(torch.load(tmp_path / "rng.pt", weights_only=True))
    assert _draw_all() == expected


def test_dataset_from_config_normalises_and_crops():
    data = DataConfig(crop=[32, 48], photometric=True, occlusion_p=1.0, options={"n": 2, "size": [40, 64]})
    left, right, disparity = as_sample(build_dataset(data)[0])
    assert left.shape == (3, 32, 48) and disparity.shape == (32, 48)
    assert left.min() < 0  # ImageNet normalisation applied
    transform = build_transform(DataConfig())
    image = torch.full((3, 4, 4), 0.485)
    assert transform(image, image, torch.ones(4, 4), torch.ones(4, 4, dtype=torch.bool))[0][0].abs().max() < 1e-6


def test_training_sets_concatenate():
    one = DataConfig(options={"n": 2, "size": [16, 32]})
    two = DataConfig(options={"n": 3, "size": [16, 32], "seed": 9})
    assert len(build_training_set([one])) == 2 and len(build_training_set([one, two])) == 5


def test_weighted_training_sets_mix_at_their_ratio():
    small = DataConfig(weight=3.0, options={"n": 2, "size": [16, 32]})
    large = DataConfig(weight=1.0, options={"n": 400, "size": [16, 32], "seed": 9})
    mix = build_training_set([small, large], seed=5)
    assert isinstance(mix, MixedDataset) and len(mix) == 402
    sources = [mix.source(i) for i in range(len(mix))]
    share = sum(which == 0 for which, _ in sources) / len(sources)
    assert 0.68 < share < 0.82  # 3 : 1
    assert {sample for which, sample in sources if which == 0} == {0, 1}
    assert len({sample for which, sample in sources if which == 1}) > 50
    assert sources == [build_training_set([small, large], seed=5).source(i) for i in range(len(mix))]
    assert torch.equal(mix[7][0], mix.datasets[sources[7][0]][sources[7][1]][0])
    with pytest.raises(IndexError):
        mix.source(402)
    with pytest.raises(ValueError, match="one weight per dataset"):
        MixedDataset(mix.datasets, [1.0])


def _small_folder(root: Path, width: int = 40) -> Path:
    from acvstereo.io import write_kitti_disparity, write_png_rgb

    for side in ("left", "right"):
        (root / side).mkdir(parents=True, exist_ok=True)
        write_png_rgb(root / side / "narrow.png", np.zeros((24, width, 3), np.uint8))
    (root / "disp").mkdir(exist_ok=True)
    write_kitti_disparity(root / "disp" / "narrow.png", np.full((24, width), 3.0, np.float32))
    return root


def test_crop_larger_than_a_folder_sample_fails_when_the_config_is_checked(helper, tmp_path):
    root = _small_folder(tmp_path / "data")
    raw = {**TINY_CONFIG, "train_data": {"name": "folder", "root": str(root), "crop": [16, 48]}}
    with pytest.raises(ConfigError, match=r"train_data.0: sample 'narrow' is 24x40, smaller than the crop 16x48 "
                                          r"\(HxW\); set train_data.0.pad_if_smaller: true"):
        validate_config(config_from_dict(raw))
    scaled = {**raw, "train_data": {**raw["train_data"], "crop": [16, 36], "scale": [0.8, 1.2]}}
    with pytest.raises(ConfigError, match=r"24x40 \(19x32 at scale 0.8\)"):
        validate_config(config_from_dict(scaled))
    padded = {**raw, "train_data": {**raw["train_data"], "pad_if_smaller": True}}
    validate_config(config_from_dict(padded))
    left, _, disparity = as_sample(build_dataset(config_from_dict(padded).train_data[0])[0])
    assert left.shape == (3, 16, 48) and (disparity[:, 40:] == 0).all()
    # Scaled up to fill the crop instead: 24x40 at scale 0.8-1.2 becomes at least 29x48, no padding.
    fitted = {**raw, "train_data": {**raw["train_data"], "scale": [0.8, 1.2], "scale_fits_crop": True}}
    validate_config(config_from_dict(fitted))
    left, _, disparity = as_sample(build_dataset(config_from_dict(fitted).train_data[0])[0])
    assert left.shape == (3, 16, 48) and torch.allclose(disparity, torch.tensor(3.0 * 48 / 40), atol=1e-4)
    with pytest.raises(ConfigError, match=r"train_data.0.scale_fits_crop needs both scale and crop"):
        validate_config(config_from_dict({**raw, "train_data": {**raw["train_data"], "scale_fits_crop": True}}))


def test_describe_sample_names_the_file_through_mixes_and_concatenations(tmp_path):
    from acvstereo.data import StereoFolder
    from acvstereo.train.data import describe_sample

    folder = StereoFolder(_small_folder(tmp_path / "data"))
    mix = MixedDataset([folder, build_dataset(DataConfig(options={"n": 2, "size": [16, 32]}))], [1.0, 1.0])
    index = next(i for i in range(len(mix)) if mix.source(i)[0] == 0)
    assert describe_sample(mix, index).startswith("narrow: ") and describe_sample(mix, index).endswith("narrow.png")
    concat = torch.utils.data.ConcatDataset([mix.datasets[1], folder])
    assert describe_sample(concat, 2).startswith("narrow: ") and describe_sample(concat, 1) == "item 1 of SyntheticStereo"


class _BrokenSamples(torch.utils.data.Dataset):
    def __len__(self):
        return 8

    def __getitem__(self, index):
        from acvstereo.errors import InputError

        raise InputError("cannot crop 256x512 (HxW) from a 370x435 sample")


def test_a_data_error_in_a_worker_is_reported_with_its_own_message(helper, tmp_path):
    from acvstereo.errors import InputError

    config = config_from_dict({**TINY_CONFIG, "num_workers": 1, "steps_per_epoch": 1, "save_every_steps": 0,
                               "stages": [{"epochs": 1, "loss_weights": [1.0, 0.3]}]})
    trainer = Trainer(config, tmp_path / "run", DistributedContext(), train_set=_BrokenSamples())
    with pytest.raises(InputError) as caught:
        trainer.fit()
    message = str(caught.value)
    assert "Caught" not in message and "Traceback" not in message and len(message.splitlines()) == 1
    assert message.startswith("training sample ") and "(item " in message
    assert message.endswith("cannot crop 256x512 (HxW) from a 370x435 sample")


def test_as_sample_zeroes_invalid_pixels():
    item = (torch.zeros(3, 2, 2), torch.zeros(3, 2, 2), torch.full((2, 2), 5.0),
            torch.tensor([[True, False], [True, True]]))
    assert as_sample(item)[2].tolist() == [[5.0, 0.0], [5.0, 5.0]]
