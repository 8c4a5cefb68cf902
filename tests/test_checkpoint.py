"""Checkpoint reading, loading, architecture detection and safe refusal of bad files."""
from __future__ import annotations

import pickle

import pytest
import torch

from acvstereo import create_model
from acvstereo.checkpoint import (
    CheckpointError,
    detect_architecture,
    load_checkpoint,
    read_checkpoint,
    read_state_dict,
    save_checkpoint,
    state_dict_signature,
)


@pytest.fixture(scope="module")
def small_ckpt(reference_dir):
    return reference_dir / "fixtures" / "acvnet_small.ckpt"


@pytest.fixture(scope="module")
def released_state(small_ckpt):
    return torch.load(small_ckpt, map_location="cpu", weights_only=True)["model"]


@pytest.fixture()
def small_model():
    with torch.device("meta"):
        model = create_model("acvnet_small")
    return model.to_empty(device="cpu")


def _assert_loaded(model, released_state):
    state = model.state_dict()
    for key in ("feature_extraction.firstconv.0.0.weight", "dres2_att.attention_block.qkv_3d.bias",
                "classif2.0.1.running_var"):
        torch.testing.assert_close(state[key], released_state[f"module.{key}"])


def test_released_format_loads_and_keeps_other_entries(small_model, small_ckpt, released_state):
    extra = load_checkpoint(small_model, small_ckpt)
    _assert_loaded(small_model, released_state)
    assert extra["epoch"] == 23 and "optimizer" in extra


def test_create_model_with_checkpoint(small_ckpt, released_state):
    _assert_loaded(create_model("acvnet_small", checkpoint=str(small_ckpt)), released_state)


@pytest.mark.parametrize("prefix", ["", "module."])
def test_bare_state_dict_loads(tmp_path, small_model, released_state, prefix):
    bare = {prefix + key[len("module."):]: value for key, value in released_state.items()}
    path = tmp_path / "bare.pth"
    torch.save(bare, path)
    load_checkpoint(small_model, path)
    _assert_loaded(small_model, released_state)


def test_state_dict_entry_loads(tmp_path, small_model, released_state):
    path = tmp_path / "lightning_style.ckpt"
    torch.save({"state_dict": released_state, "epoch": 3}, path)
    load_checkpoint(small_model, path)
    _assert_loaded(small_model, released_state)


def test_read_state_dict_strips_the_dataparallel_prefix(small_ckpt):
    state = read_state_dict(small_ckpt)
    assert "feature_extraction.firstconv.0.0.weight" in state
    assert not any(key.startswith("module.") for key in state)


def test_save_checkpoint_round_trip_is_atomic(tmp_path, small_ckpt, released_state):
    source = create_model("acvnet_small", checkpoint=str(small_ckpt))
    path = save_checkpoint(tmp_path / "run" / "ours.ckpt", source, epoch=5)
    assert sorted(p.name for p in path.parent.iterdir()) == ["ours.ckpt"]  # no temporary left over
    assert read_checkpoint(path)["epoch"] == 5
    target = create_model("acvnet_small", checkpoint=str(path))
    _assert_loaded(target, released_state)


def test_save_checkpoint_failure_keeps_the_old_file(tmp_path):
    path = tmp_path / "keep.ckpt"
    save_checkpoint(path, {"w": torch.ones(2)})
    with pytest.raises(Exception):
        save_checkpoint(path, {"w": torch.ones(2)}, bad=lambda: None)  # a lambda cannot be pickled
    torch.testing.assert_close(read_state_dict(path)["w"], torch.ones(2))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.ckpt"]


def test_safetensors_file_loads(tmp_path, small_model, released_state):
    from safetensors.torch import save_file

    path = tmp_path / "weights.safetensors"
    save_file({k[len("module."):]: v.contiguous() for k, v in released_state.items()}, str(path))
    load_checkpoint(small_model, path)
    _assert_loaded(small_model, released_state)


def test_detect_architecture(reference_dir, small_ckpt, released_state):
    assert detect_architecture(small_ckpt) == "acvnet_small"
    assert detect_architecture(reference_dir / "fixtures" / "acvnet.ckpt") == "acvnet"
    assert detect_architecture(released_state) == "acvnet_small"
    assert detect_architecture({"w": torch.zeros(3)}) is None


def test_state_dict_signature_is_keys_and_shapes():
    signature = state_dict_signature({"a": torch.zeros(2, 3), "b": torch.zeros(())})
    assert signature == frozenset({("a", (2, 3)), ("b", ())})


def test_wrong_architecture_is_one_short_error(small_ckpt):
    with pytest.raises(CheckpointError) as info:
        create_model("acvnet", checkpoint=str(small_ckpt))
    message = str(info.value)
    assert "'acvnet_small'" in message and "'acvnet'" in message
    assert "keys missing" in message and "unexpected" in message
    assert "\n" not in message and len(message) < 400 and "dres1_att" not in message


def test_non_strict_loading_takes_matching_keys_only(small_ckpt, released_state):
    torch.manual_seed(0)
    model = create_model("acvnet")
    before = model.state_dict()["dres1_att_.0.0.weight"].clone()
    load_checkpoint(model, small_ckpt, strict=False)
    state = model.state_dict()
    torch.testing.assert_close(state["classif2.2.weight"], released_state["module.classif2.2.weight"])
    torch.testing.assert_close(state["dres1_att_.0.0.weight"], before)


def test_truncated_file_is_refused(tmp_path, small_ckpt):
    path = tmp_path / "truncated.ckpt"
    path.write_bytes(small_ckpt.read_bytes()[:100_000])
    with pytest.raises(CheckpointError, match="truncated or not a checkpoint"):
        read_checkpoint(path)


@pytest.mark.parametrize("content", [b"this is a text file, not weights\n", bytes(range(256)) * 8])
def test_non_checkpoint_file_is_refused(tmp_path, content):
    path = tmp_path / "notes.ckpt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError):
        read_checkpoint(path)


class _WritesMarker:
    """Unpickling this object would create a file: what a malicious checkpoint could do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.mark.parametrize("writer", ["torch", "pickle"])
def test_pickle_that_runs_code_is_refused(tmp_path, writer):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.ckpt"
    payload = {"model": {"w": torch.zeros(1)}, "hook": _WritesMarker(marker)}
    if writer == "torch":
        torch.save(payload, path)
    else:
        with open(path, "wb") as handle:
            pickle.dump(payload, handle, protocol=2)
    with pytest.raises(CheckpointError, match="refused"):
        read_checkpoint(path)
    assert not marker.exists()


def test_empty_and_missing_files_are_refused(tmp_path):
    empty = tmp_path / "empty.ckpt"
    empty.touch()
    with pytest.raises(CheckpointError, match="empty"):
        read_checkpoint(empty)
    with pytest.raises(CheckpointError, match="not found"):
        read_checkpoint(tmp_path / "missing.ckpt")


def test_checkpoint_without_state_dict_is_refused(tmp_path):
    path = tmp_path / "config.ckpt"
    torch.save({"epoch": 3, "lr": 0.001}, path)
    with pytest.raises(CheckpointError, match="no state dict"):
        read_checkpoint(path)
    torch.save({"model": {"w": "text"}}, path)
    with pytest.raises(CheckpointError, match="not tensors"):
        read_state_dict(path)
