"""Checkpoint reading, loading, architecture detection and safe refusal of bad files."""
from __future__ import annotations

import pickle

import numpy as np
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
    with pytest.raises(CheckpointError, match="truncated or corrupt PyTorch zip file"):
        read_checkpoint(path)


NOT_A_CHECKPOINT = {
    "text": b"this is a text file, not weights\n",
    "a PNG image": b"\x89PNG\r\n\x1a\n" + bytes(range(256)),
    "unrecognised bytes": np.random.default_rng(0).bytes(4096),
}


@pytest.mark.parametrize("kind", sorted(NOT_A_CHECKPOINT))
def test_non_checkpoint_file_is_refused(tmp_path, kind):
    path = tmp_path / "notes.ckpt"
    path.write_bytes(NOT_A_CHECKPOINT[kind])
    with pytest.raises(CheckpointError, match=rf"notes.ckpt is not a checkpoint \({kind}\): expected a PyTorch"):
        read_checkpoint(path)


def _half(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return path


def test_truncated_pickle_and_safetensors_are_corrupt_not_unsafe(tmp_path):
    from safetensors.torch import save_file

    state = {"w": torch.ones(1000)}
    legacy = tmp_path / "legacy.pth"
    torch.save(state, legacy, _use_new_zipfile_serialization=False)
    with pytest.raises(CheckpointError, match="legacy.pth is a truncated or corrupt PyTorch pickle file"):
        read_checkpoint(_half(legacy))
    weights = tmp_path / "weights.safetensors"
    save_file(state, str(weights))
    with pytest.raises(CheckpointError, match="weights.safetensors is a truncated or corrupt safetensors file"):
        read_checkpoint(_half(weights))


def test_zip_archive_that_is_not_a_checkpoint(tmp_path):
    import zipfile

    path = tmp_path / "archive.ckpt"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("readme.txt", "hello")
    with pytest.raises(CheckpointError, match=r"is not a checkpoint \(a zip archive without PyTorch's data.pkl\)"):
        read_checkpoint(path)


class _TrainingConfig:
    """What a trainer might pickle next to the weights: an object of its own class."""


def test_pickle_of_a_custom_class_needs_code_and_is_refused(tmp_path):
    path = tmp_path / "with_config.ckpt"
    torch.save({"model": {"w": torch.zeros(1)}, "config": _TrainingConfig()}, path)
    with pytest.raises(CheckpointError, match=r"needs code to be unpickled \(\S*_TrainingConfig\), which is refused"):
        read_checkpoint(path)


def test_incomplete_safetensors_names_what_is_missing(tmp_path, small_model):
    from safetensors.torch import save_file

    state = {k: v.contiguous() for k, v in small_model.state_dict().items()}
    dropped = sorted(state)[:3]
    path = tmp_path / "partial.safetensors"
    save_file({k: v for k, v in state.items() if k not in dropped}, str(path))
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(small_model, path)
    assert str(info.value) == (f"{path} is incomplete: it has {len(state) - 3} of the {len(state)} tensors of "
                               f"'acvnet_small' (3 missing, e.g. {dropped[0]!r})")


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
    with pytest.raises(CheckpointError, match="needs code to be unpickled .*, which is refused for safety"):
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


@pytest.fixture(scope="module")
def bad_checkpoints(tmp_path_factory):
    """One file of every kind of bad checkpoint for ``fast_acvnet``, with its message's core."""
    from safetensors.torch import save_file

    folder = tmp_path_factory.mktemp("bad")
    (folder / "notes.ckpt").write_text("learning rate 1e-3\n")
    torch.save({"model": {"w": torch.ones(1000)}}, folder / "cut.ckpt")
    _half(folder / "cut.ckpt")
    torch.save({"model": {"w": torch.zeros(1)}, "config": _TrainingConfig()}, folder / "code.ckpt")
    save_checkpoint(folder / "plus.ckpt", create_model("fast_acvnet_plus"))
    state = {k: v.contiguous() for k, v in create_model("fast_acvnet").state_dict().items()}
    save_file({k: v for k, v in state.items() if k != "beta"}, str(folder / "partial.safetensors"))
    return folder, {
        "notes.ckpt": "is not a checkpoint (text)",
        "cut.ckpt": "is a truncated or corrupt PyTorch zip file",
        "code.ckpt": "needs code to be unpickled",
        "plus.ckpt": "it is a 'fast_acvnet_plus' checkpoint",
        "partial.safetensors": "(1 missing, e.g. 'beta')",
    }


@pytest.mark.parametrize("name", ["notes.ckpt", "cut.ckpt", "code.ckpt", "plus.ckpt", "partial.safetensors"])
def test_every_bad_checkpoint_is_one_line_and_exit_2(bad_checkpoints, name, tmp_path, capsys):
    from acvstereo.cli import main

    folder, messages = bad_checkpoints
    output = tmp_path / "never.onnx"
    argv = ["export", "onnx", "fast_acvnet", "--checkpoint", str(folder / name), "-o", str(output)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("acvstereo export: error: ") and err.count("\n") == 1, err
    assert messages[name] in err and "Traceback" not in err
    assert not output.exists()
