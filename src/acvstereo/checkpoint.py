"""Reading, checking and writing checkpoints.

Accepted inputs: the authors' released format ``{'model': {'module.<key>': tensor}, 'epoch', ...}``,
a bare state dict (with or without the ``module.`` prefix), our own training checkpoints (same
``{'model': ...}`` layout) and ``.safetensors`` files. Everything is loaded with
``torch.load(..., weights_only=True)``: no pickled code is ever run.
"""
from __future__ import annotations

import os
import pickle
import tempfile
import zipfile
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import nn

__all__ = [
    "CheckpointError",
    "read_checkpoint",
    "read_state_dict",
    "load_checkpoint",
    "detect_architecture",
    "save_checkpoint",
    "state_dict_signature",
]


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, unsafe, or does not fit the model."""


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Load a checkpoint file safely and return the top-level dict (state dict under ``'model'``)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint is an empty file: {path}")
    if path.suffix == ".safetensors":
        return {"model": _read_safetensors(path)}
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            f"{path} is not a plain-tensor checkpoint: it needs code to be unpickled, which is refused "
            f"for safety (weights_only=True). Re-save it as a state dict. ({_first_line(exc)})"
        ) from None
    except (RuntimeError, EOFError, IndexError, KeyError, zipfile.BadZipFile, OSError, ValueError) as exc:
        raise CheckpointError(
            f"{path} is not a readable PyTorch checkpoint (truncated or not a checkpoint): "
            f"{_first_line(exc)}"
        ) from None
    if isinstance(obj, Mapping) and "model" in obj and isinstance(obj["model"], Mapping):
        return dict(obj)
    if isinstance(obj, Mapping) and "state_dict" in obj and isinstance(obj["state_dict"], Mapping):
        return {**obj, "model": obj["state_dict"]}
    if isinstance(obj, Mapping) and obj and all(isinstance(v, torch.Tensor) for v in obj.values()):
        return {"model": dict(obj)}
    raise CheckpointError(f"{path} holds no state dict (expected tensors or a 'model' entry)")


def _read_safetensors(path: Path) -> dict[str, torch.Tensor]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        return load_file(str(path), device="cpu")
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{path} is not a readable safetensors file: {_first_line(exc)}") from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _strip_prefix(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Drop the ``module.`` prefix that ``nn.DataParallel``/DDP adds to every key."""
    if state and all(k.startswith("module.") for k in state):
        return {k[len("module."):]: v for k, v in state.items()}
    return dict(state)


def _state_of(ckpt: Mapping[str, Any], path) -> dict[str, torch.Tensor]:
    state = ckpt["model"]
    if not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path}: the 'model' entry holds values that are not tensors")
    return _strip_prefix(state)


def read_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The bare state dict (no ``module.`` prefix) of a checkpoint file."""
    return _state_of(read_checkpoint(path), path)


def state_dict_signature(state: Mapping[str, torch.Tensor]) -> frozenset[tuple[str, tuple[int, ...]]]:
    """The set of (key, shape) pairs, which identifies an architecture."""
    return frozenset((k, tuple(v.shape)) for k, v in state.items())


@lru_cache(maxsize=None)
def _registered_signature(name: str) -> frozenset[tuple[str, tuple[int, ...]]]:
    from .registry import create_model

    with torch.device("meta"):
        model = create_model(name)
    return state_dict_signature(model.state_dict())


def _match_architecture(state: Mapping[str, torch.Tensor]) -> str | None:
    from .registry import list_models

    signature = state_dict_signature(state)
    for name in list_models():
        if _registered_signature(name) == signature:
            return name
    return None


def detect_architecture(path_or_state: str | os.PathLike | Mapping[str, torch.Tensor]) -> str | None:
    """The registered model name whose state-dict keys and shapes equal the checkpoint's, or None."""
    if isinstance(path_or_state, Mapping):
        state = _strip_prefix(path_or_state)
    else:
        state = read_state_dict(path_or_state)
    return _match_architecture(state)


def load_checkpoint(model: nn.Module, path: str | os.PathLike, *, strict: bool = True) -> dict[str, Any]:
    """Load weights from ``path`` into ``model`` and return the checkpoint's other entries.

    With ``strict`` (the default) keys and shapes must match exactly; otherwise one clear
    ``CheckpointError`` names the architecture the checkpoint belongs to. ``strict=False`` loads the
    matching keys only (the reference's stage switches do this).
    """
    ckpt = read_checkpoint(path)
    state = _state_of(ckpt, path)
    own = model.state_dict()
    if strict:
        _check_fits(model, own, state, path)
        model.load_state_dict(state, strict=True)
    else:
        fitting = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
        model.load_state_dict(fitting, strict=False)
    return {k: v for k, v in ckpt.items() if k != "model"}


def _check_fits(model: nn.Module, own: Mapping, state: Mapping, path) -> None:
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    wrong_shape = [k for k in own if k in state and tuple(own[k].shape) != tuple(state[k].shape)]
    if not (missing or unexpected or wrong_shape):
        return
    expected = getattr(model, "model_name", type(model).__name__)
    found = _match_architecture(state)
    found_text = (
        f"it is a {found!r} checkpoint" if found else "its keys match no registered architecture"
    )
    hint = f"; use create_model({found!r}, checkpoint=...)" if found else ""
    raise CheckpointError(
        f"{path} does not fit {expected!r}: {found_text} ({len(missing)} keys missing, "
        f"{len(unexpected)} unexpected, {len(wrong_shape)} with other shapes){hint}"
    )


def save_checkpoint(path: str | os.PathLike, model: nn.Module | Mapping[str, torch.Tensor], **extra: Any) -> Path:
    """Write ``{'model': state_dict, **extra}`` atomically (temporary file in the same folder + rename).

    A crash while writing never leaves a truncated file at ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = model.state_dict() if isinstance(model, nn.Module) else dict(model)
    state = _strip_prefix(state)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            torch.save({"model": state, **extra}, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path
