"""Reading, checking and writing checkpoints, and the weights bundled with the package.

Accepted inputs: the authors' released format ``{'model': {'module.<key>': tensor}, 'epoch', ...}``,
a bare state dict (with or without the ``module.`` prefix), our own training checkpoints (same
``{'model': ...}`` layout), safetensors files, and the released PSMNet and GwcNet checkpoints, whose
keys are renamed to ours (``RELEASED_LAYOUTS``). Everything is loaded with
``torch.load(..., weights_only=True)``: no pickled code is ever run. A file that cannot be used is
one ``CheckpointError`` line that says which of these it is: not a checkpoint at all, truncated or
corrupt, a pickle that needs code, the weights of another architecture, or an incomplete state dict.

Naming an architecture needs only the registry's table (``models.registration``), never
``acvstereo.registry``, which builds on this module.
"""
from __future__ import annotations

import os
import pickle
import re
import tempfile
import zipfile
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Mapping

import torch
from torch import nn

from .models.registration import build_model, list_models

__all__ = [
    "CheckpointError",
    "bundled_checkpoint",
    "bundled_models",
    "resolve_checkpoint",
    "read_checkpoint",
    "read_state_dict",
    "load_checkpoint",
    "detect_architecture",
    "released_layout",
    "RELEASED_LAYOUTS",
    "save_checkpoint",
    "state_dict_signature",
]


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, unsafe, or does not fit the model."""


# ----------------------------------------------------------------------------- bundled weights

def _weights_dir() -> Path:
    return Path(str(resources.files("acvstereo"))) / "weights"


def bundled_checkpoint(model: str) -> Path:
    """Where the package keeps the bundled weights of ``model`` (``acvstereo/weights/<model>.safetensors``)."""
    return _weights_dir() / f"{model}.safetensors"


def bundled_models() -> list[str]:
    """Sorted names of the models whose weights ship with the package."""
    return sorted(path.stem for path in _weights_dir().glob("*.safetensors"))


def resolve_checkpoint(model: str, checkpoint: str | os.PathLike | None) -> Path:
    """The weights to load for ``model``: ``checkpoint`` if given, else the bundled weights.

    Every user-facing entry point (``StereoMatcher``, ``predict``, ``evaluate``, ``export``) resolves
    its weights here; a model without bundled weights is a ``CheckpointError`` naming those with.
    """
    if checkpoint is not None:
        return Path(checkpoint)
    bundled = bundled_checkpoint(model)
    if not bundled.is_file():
        raise CheckpointError(
            f"a checkpoint is required: no weights are bundled for {model!r} (bundled: "
            f"{', '.join(bundled_models()) or 'none'}); pass --checkpoint PATH (Python: checkpoint=PATH), "
            f"e.g. the authors' released checkpoint"
        )
    return bundled


# ----------------------------------------------------------------------------- reading

_ZIP, _PICKLE, _SAFETENSORS = "PyTorch zip", "PyTorch pickle", "safetensors"
# Leading bytes of files people pass by mistake, for the "not a checkpoint" message.
_OTHER_FORMATS = {b"\x89PNG": "a PNG image", b"\xff\xd8\xff": "a JPEG image", b"PF\n": "a PFM file",
                  b"Pf\n": "a PFM file"}
_PRINTABLE = frozenset(range(32, 127)) | frozenset(b"\t\n\r")
# How torch's weights-only unpickler names the global that a pickle would have to import and run.
_UNSAFE_GLOBAL = re.compile(r"Unsupported global: GLOBAL (\S+)")


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Load a checkpoint file safely and return the top-level dict (state dict under ``'model'``)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint is an empty file: {path}")
    kind = _file_format(path)
    if kind == _SAFETENSORS:
        return {"model": _read_safetensors(path)}
    return _top_level(_torch_load(path, kind), path)


def _file_format(path: Path) -> str:
    """Which checkpoint format the file's leading bytes announce; ``CheckpointError`` if none."""
    with open(path, "rb") as handle:
        head = handle.read(16)
    if head.startswith(b"PK\x03\x04"):
        return _ZIP
    if head[:1] == b"\x80" and head[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05"):
        return _PICKLE
    if head[8:9] == b"{":  # 8-byte header length, then the JSON header
        return _SAFETENSORS
    raise _not_a_checkpoint(path, _looks_like(head))


def _looks_like(head: bytes) -> str:
    known = next((kind for magic, kind in _OTHER_FORMATS.items() if head.startswith(magic)), None)
    return known or ("text" if set(head) <= _PRINTABLE else "unrecognised bytes")


def _not_a_checkpoint(path: Path, what: str) -> CheckpointError:
    return CheckpointError(
        f"{path} is not a checkpoint ({what}): expected a PyTorch file (torch.save) or a safetensors file"
    )


def _corrupt(path: Path, kind: str, reason: str) -> CheckpointError:
    return CheckpointError(f"{path} is a truncated or corrupt {kind} file ({reason}); save or download it again")


def _torch_load(path: Path, kind: str) -> Any:
    if kind == _ZIP:
        _check_zip(path)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        needed = _UNSAFE_GLOBAL.search(str(exc))
        if needed is None:
            raise _corrupt(path, kind, _first_sentence(exc)) from None
        raise CheckpointError(
            f"{path} needs code to be unpickled ({needed.group(1)}), which is refused for safety "
            f"(weights_only=True); re-save its state dict: torch.save(model.state_dict(), path)"
        ) from None
    except (RuntimeError, EOFError, IndexError, KeyError, OSError, ValueError) as exc:
        raise _corrupt(path, kind, _first_sentence(exc)) from None


def _check_zip(path: Path) -> None:
    """A zip that is cut off is corrupt; a whole zip without torch's ``data.pkl`` is something else."""
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    except zipfile.BadZipFile:
        raise _corrupt(path, _ZIP, "its zip directory is missing or damaged") from None
    if not any(name.endswith("/data.pkl") for name in names):
        raise _not_a_checkpoint(path, "a zip archive without PyTorch's data.pkl")


def _top_level(obj: Any, path: Path) -> dict[str, Any]:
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
        raise _corrupt(path, _SAFETENSORS, _first_sentence(exc)) from None


def _first_sentence(exc: BaseException, limit: int = 160) -> str:
    text = " ".join(str(exc).split()).split(". ")[0]
    return text[:limit] if text else f"{type(exc).__name__}: the data ends early"


# ----------------------------------------------------------------------------- state dicts

def _strip_prefix(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Drop the ``module.`` prefix that ``nn.DataParallel``/DDP adds to every key."""
    if state and all(k.startswith("module.") for k in state):
        return {k[len("module."):]: v for k, v in state.items()}
    return dict(state)


def _state_of(ckpt: Mapping[str, Any], path) -> dict[str, torch.Tensor]:
    state = ckpt["model"]
    if not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path}: the 'model' entry holds values that are not tensors")
    return _to_own_layout(_strip_prefix(state))


def read_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The bare state dict (no ``module.`` prefix) of a checkpoint file, in our key layout."""
    return _state_of(read_checkpoint(path), path)


def state_dict_signature(state: Mapping[str, torch.Tensor]) -> frozenset[tuple[str, tuple[int, ...]]]:
    """The set of (key, shape) pairs, which identifies an architecture."""
    return frozenset((k, tuple(v.shape)) for k, v in state.items())


@lru_cache(maxsize=None)
def _registered_signature(name: str) -> frozenset[tuple[str, tuple[int, ...]]]:
    with torch.device("meta"):
        model = build_model(name)
    return state_dict_signature(model.state_dict())


def _match_architecture(state: Mapping[str, torch.Tensor]) -> str | None:
    signature = state_dict_signature(state)
    return next((name for name in list_models() if _registered_signature(name) == signature), None)


# ----------------------------------------------------------------------------- released layouts

_Rule = tuple[str, str | Callable[[re.Match[str]], str]]


def _numbered(prefix: str, first: int) -> Callable[[re.Match[str]], str]:
    """A replacement that turns the released module number (from ``first``) into our list index."""
    return lambda match: f"{prefix}.{int(match[1]) - first}."


# The released PSMNet and GwcNet keep every module at the top of one class; ours groups them by
# stage (features: backbone + SPP; aggregation: stem, hourglasses, heads). Each rule renames a
# released module path (first matching rule wins); the tensors and their shapes are the same.
_BACKBONE: _Rule = (r"^feature_extraction\.(firstconv|layer[1-4])\.", r"feature_extraction.backbone.\1.")
_STEM: _Rule = (r"^dres([01])\.", r"aggregation.dres\1.")
_HOURGLASSES: _Rule = (r"^dres([2-4])\.", _numbered("aggregation.hourglasses", 2))
# Released SPP branches are Sequential(AvgPool2d, convbn, ReLU); ours pools functionally (the pool
# is clamped to small maps), so the convbn is entry 0, not 1.
_SPP: _Rule = (r"^feature_extraction\.branch([1-4])\.1\.", r"feature_extraction.spp.branch\1.0.")

RELEASED_LAYOUTS: dict[str, tuple[_Rule, ...]] = {
    # JiaRenChang/PSMNet models/stackhourglass.py: heads classif1..3.
    "psmnet": (_BACKBONE, _SPP, _STEM, _HOURGLASSES, (r"^classif([1-3])\.", _numbered("aggregation.heads", 1))),
    # xy-guo/GwcNet models/gwcnet.py (GwcNet-gc): heads classif0..3.
    "gwcnet": (_BACKBONE, _STEM, _HOURGLASSES, (r"^classif([0-3])\.", _numbered("aggregation.heads", 0))),
}


def _rename(key: str, rules: tuple[_Rule, ...]) -> str:
    for pattern, replacement in rules:
        renamed, count = re.subn(pattern, replacement, key, count=1)
        if count:
            return renamed
    return key


def _from_released(state: Mapping[str, torch.Tensor], name: str) -> dict[str, torch.Tensor] | None:
    """``state`` (no ``module.`` prefix) in our layout if it is a released ``name`` state dict, else None.

    BatchNorm counters that the checkpoint lacks (PyTorch < 0.4.1 had none) are set to 0, as
    BatchNorm itself does when it loads such an old state dict.
    """
    renamed = {_rename(key, RELEASED_LAYOUTS[name]): value for key, value in state.items()}
    if renamed.keys() == state.keys():
        return None
    expected = _registered_signature(name)
    for key, _ in expected:
        if key.endswith(".num_batches_tracked") and key not in renamed:
            renamed[key] = torch.zeros((), dtype=torch.long)
    return renamed if state_dict_signature(renamed) == expected else None


def _match_released(state: Mapping[str, torch.Tensor]) -> tuple[str, dict[str, torch.Tensor]] | None:
    """(model name, ``state`` in our layout) if ``state`` (no prefix) has a released layout, else None."""
    for name in RELEASED_LAYOUTS:
        renamed = _from_released(state, name)
        if renamed is not None:
            return name, renamed
    return None


def released_layout(state: Mapping[str, torch.Tensor]) -> str | None:
    """The registered model whose authors' key layout (``RELEASED_LAYOUTS``) ``state`` is in, or None
    for any other layout: ours, which the ACV family's released checkpoints share."""
    match = _match_released(_strip_prefix(state))
    return None if match is None else match[0]


def _to_own_layout(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    match = _match_released(state)
    return state if match is None else match[1]


def detect_architecture(path_or_state: str | os.PathLike | Mapping[str, torch.Tensor]) -> str | None:
    """The registered model name whose state-dict keys and shapes equal the checkpoint's (released
    layouts renamed to ours first), or None."""
    if isinstance(path_or_state, Mapping):
        state = _to_own_layout(_strip_prefix(path_or_state))
    else:
        state = read_state_dict(path_or_state)
    return _match_architecture(state)


def load_checkpoint(model: nn.Module, path: str | os.PathLike, *, strict: bool = True) -> dict[str, Any]:
    """Load weights from ``path`` into ``model`` and return the checkpoint's other entries.

    With ``strict`` (the default) keys and shapes must match exactly; otherwise one clear
    ``CheckpointError`` names the architecture the checkpoint belongs to, or says it is incomplete.
    ``strict=False`` loads the matching keys only (the reference's stage switches do this).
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
    if found is None and not (unexpected or wrong_shape):
        raise CheckpointError(
            f"{path} is incomplete: it has {len(state)} of the {len(own)} tensors of {expected!r} "
            f"({len(missing)} missing, e.g. {missing[0]!r})"
        )
    found_text = (
        f"it is a {found!r} checkpoint" if found else "its keys match no registered architecture"
    )
    hint = f"; use create_model({found!r}, checkpoint=...)" if found else ""
    raise CheckpointError(
        f"{path} does not fit {expected!r}: {found_text} ({len(missing)} keys missing, "
        f"{len(unexpected)} unexpected, {len(wrong_shape)} with other shapes){hint}"
    )


# ----------------------------------------------------------------------------- writing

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
