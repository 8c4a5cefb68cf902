"""Numerical precision of inference: the exact fp32 path and the fast paths.

``fp32`` (default) reproduces the released numbers. ``fp32-fast`` keeps fp32 arithmetic but runs every
convolution in channels-last layout, the 3D ones always in oneDNN (1.2–1.9× faster on a 2-core CPU,
docs/benchmarks.md; relative differences ~1e-5 from ``fp32``, so a few Top-K near-ties flip). ``bf16`` runs convolutions,
linear layers and attention under ``torch.autocast`` in bfloat16, in the same layout (oneDNN's fast
kernels on CPUs with AMX / AVX-512-BF16, and on CUDA); ``fp16`` is the CUDA-only variant.
Precision-sensitive steps (softmax over disparities, soft-argmin / top-k regression, F2I selection,
propagation weights) are marked with :func:`full_precision` and always run in float32.
Where the hardware lacks a fast reduced precision the request falls back to ``fp32-fast`` with a
one-line warning.
"""
from __future__ import annotations

import contextlib
import functools
import os
import platform
import types
import warnings
from pathlib import Path
from typing import Any, Callable, TypeVar

import torch
from torch import nn

from .conv_weight_grad import conv3x3_forward, routes_weight_grad
from .fusion import CONVOLUTION_TYPES, fold_batchnorm, fuse_conv_activation
from .modules.layout import channels_last_format

__all__ = [
    "training_precision",
    "PRECISIONS",
    "cpu_supports_bf16",
    "describe_hardware",
    "resolve_precision",
    "available_precisions",
    "autocast",
    "prepare_model",
    "full_precision",
]

# name -> autocast dtype (None: fp32 arithmetic)
PRECISIONS: dict[str, torch.dtype | None] = {
    "fp32": None, "fp32-fast": None, "bf16": torch.bfloat16, "fp16": torch.float16,
}
# /proc/cpuinfo flag -> what it is called in reports
_CPU_BF16_FLAGS = {"amx_bf16": "AMX", "avx512_bf16": "AVX-512-BF16"}

F = TypeVar("F", bound=Callable[..., Any])


def _cpuinfo_field(name: str, path: str = "/proc/cpuinfo") -> str:
    """The first ``name : value`` line of ``/proc/cpuinfo`` (empty where there is none)."""
    try:
        text = Path(path).read_text()
    except OSError:
        return ""
    line = next((line for line in text.splitlines() if line.split(":", 1)[0].strip() == name), "")
    return line.partition(":")[2].strip()


def _cpuinfo_flags(path: str = "/proc/cpuinfo") -> set[str]:
    return set(_cpuinfo_field("flags", path).split())


def cpu_supports_bf16() -> bool:
    """Whether this CPU computes bfloat16 natively (AMX-BF16 or AVX-512-BF16)."""
    probes = (getattr(torch.cpu, "_is_amx_tile_supported", None),
              getattr(torch.cpu, "_is_avx512_bf16_supported", None))
    if any(probe is not None and probe() for probe in probes):
        return True
    return bool(_cpuinfo_flags() & set(_CPU_BF16_FLAGS))


def describe_hardware(device: torch.device | str = "cpu") -> str:
    """What ``device`` is, for logs and model cards: the GPU's name, or the CPU's model, the cores
    this process may use, ATen's kernel level and whether bf16 is native, e.g.
    ``"AMD EPYC, 2 cores (AVX2; no AMX / AVX-512-BF16)"``."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    if device.type != "cpu":
        return device.type
    flags = _cpuinfo_flags()
    native = [label for flag, label in _CPU_BF16_FLAGS.items() if flag in flags]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (f"{_cpuinfo_field('model name') or platform.processor() or 'unknown CPU'}, {cores} cores "
            f"({torch.backends.cpu.get_cpu_capability()}; {', '.join(native) or 'no AMX / AVX-512-BF16'})")


def _check_name(precision: str) -> None:
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")


def resolve_precision(precision: str, device: torch.device | str = "cpu") -> str:
    """The precision that will actually run on ``device`` for the requested one.

    Unknown names raise ``ValueError``; a reduced precision the device cannot run fast (bf16 on a
    CPU without AMX/AVX-512-BF16, fp16 on a CPU) falls back to ``"fp32-fast"`` with a warning.
    """
    _check_name(precision)
    kind = torch.device(device).type
    if PRECISIONS[precision] is None or kind == "cuda":
        return precision
    if kind == "cpu" and precision == "bf16" and cpu_supports_bf16():
        return precision
    warnings.warn(
        f"precision {precision} has no fast path on this {kind} (needs CUDA, or a CPU with AMX / "
        f"AVX-512-BF16 for bf16): running fp32-fast (fp32 in oneDNN's channels-last layout)",
        RuntimeWarning, stacklevel=2,
    )
    return "fp32-fast"


def training_precision(amp: str, device: torch.device) -> tuple[str, bool, str]:
    """``(amp, channels_last, description)`` that a run with config ``amp`` uses on ``device``.

    ``auto`` is bf16 where bf16 is computed natively (CUDA, or a CPU with AMX / AVX-512-BF16) and fp32
    elsewhere. Reduced precisions, and fp32 on a CPU, run in the channels-last layout, whose oneDNN
    kernels are the fast ones (what ``prepare_model(..., "bf16")`` does for inference; in fp32 a
    Fast-ACVNet step at batch 2, 256x512 on 2 AVX2 cores of an AMD EPYC without native bf16 took
    2.38 → 1.93 s, medians of three alternating runs); an explicit ``bf16`` on a CPU without native
    bf16 is emulated (slower than fp32; the config check warns).
    """
    native = device.type == "cuda" or cpu_supports_bf16()
    if amp == "auto":
        amp = "bf16" if native else "none"
    if amp == "none":
        channels_last = device.type == "cpu"
        layout = " + channels-last" if channels_last else ""
        return amp, channels_last, f"fp32{layout} on {device.type}" + ("" if native else " (no native bf16 here)")
    kind = "native" if native else "emulated"
    return amp, True, f"{amp} autocast ({kind}) + channels-last on {device.type}"


def available_precisions(device: torch.device | str = "cpu") -> list[str]:
    """The precisions that run as asked on ``device``, i.e. those :func:`resolve_precision` keeps."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return [name for name in PRECISIONS if resolve_precision(name, device) == name]


def autocast(precision: str, device: torch.device | str = "cpu") -> contextlib.AbstractContextManager:
    """The autocast context of an already resolved ``precision`` (a no-op for fp32)."""
    dtype = PRECISIONS[precision]
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=torch.device(device).type, dtype=dtype)


def _channels_last(x: torch.Tensor) -> torch.Tensor:
    layout = channels_last_format(x.dim())
    return x if layout is None else x.contiguous(memory_format=layout)


def _channels_last_input(module: nn.Module, inputs: tuple) -> tuple:
    return tuple(_channels_last(x) if torch.is_tensor(x) else x for x in inputs)


def prepare_model(model: nn.Module, precision: str) -> nn.Module:
    """Put ``model`` in the layout of ``precision`` (in place; returns it).

    For the fast paths every (transposed) 2D and 3D convolution gets channels-last weights and inputs
    (oneDNN's blocked kernels are faster in that layout: measured on fp32-fast, 1.37x from the 3D
    convolutions and 1.16x more from the 2D ones on Fast-ACVNet at 384x1248; bf16's several times);
    exact ``fp32`` is untouched. A model in eval mode also gets its BatchNorms folded into the
    convolutions before them and the activations after its convolutions fused into them
    (:mod:`acvstereo.fusion`): prepared that way it is for inference only. Strided depthwise 2D
    convolutions run in fp32 while they record gradients under CPU bf16 autocast (training). A model
    in train mode on a CPU without AVX-512 gets the weight gradient of its wide 3x3 2D and
    thin-output 3x3x3 convolutions as matrix products (:mod:`acvstereo.conv_weight_grad`; oneDNN's
    AVX2 kernels for it are the slow ones; AVX-512 CPUs have other kernels, not measured).
    """
    _check_name(precision)
    if precision == "fp32":
        return model
    if not model.training:
        fold_batchnorm(model)
        fuse_conv_activation(model)
    route_weight_grads = model.training and "avx512f" not in _cpuinfo_flags()
    for module in model.modules():
        if isinstance(module, CONVOLUTION_TYPES):
            module.weight.data = _channels_last(module.weight.data)
            module.register_forward_pre_hook(_channels_last_input)
        if _is_strided_depthwise(module):
            module.forward = types.MethodType(_fp32_while_training_on_cpu, module)
        elif route_weight_grads and routes_weight_grad(module):
            module.forward = types.MethodType(conv3x3_forward, module)
    return model


def _is_strided_depthwise(module: nn.Module) -> bool:
    return (
        type(module) is nn.Conv2d and module.groups == module.in_channels > 1
        and any(step > 1 for step in module.stride)
    )


def _fp32_while_training_on_cpu(self: nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
    """A strided depthwise Conv2d's forward: in fp32 when it records gradients under CPU bf16
    autocast. oneDNN's bf16 backward of these is slow (MobileNetV2's stride-2 3x3 over
    ``[2, 96, 128, 256]``, forward + backward: 41 ms in bf16, 15 ms in fp32 with the casts); a
    Fast-ACVNet training step at batch 2, 256x512 on 2 AMX cores takes 1.07 → 0.99 s. Anywhere else
    it is the plain forward."""
    if not (torch.is_grad_enabled() and torch.is_autocast_enabled("cpu") and x.device.type == "cpu"):
        return nn.Conv2d.forward(self, x)
    with torch.autocast("cpu", enabled=False):
        return nn.Conv2d.forward(self, x.float()).to(torch.get_autocast_dtype("cpu"))


def _as_float32(value: Any) -> Any:
    if torch.is_tensor(value) and value.is_floating_point() and value.dtype != torch.float32:
        return value.float()
    return value


def full_precision(function: F) -> F:
    """Decorator: run ``function`` in float32 even under autocast (floating tensor arguments are cast).

    Used for the precision-sensitive steps: softmax over disparities, regression, top-k selection.
    Outside autocast it calls ``function`` unchanged.
    """

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        devices = [kind for kind in ("cpu", "cuda") if torch.is_autocast_enabled(kind)]
        if not devices:
            return function(*args, **kwargs)
        args = tuple(_as_float32(a) for a in args)
        kwargs = {k: _as_float32(v) for k, v in kwargs.items()}
        with contextlib.ExitStack() as stack:
            for kind in devices:
                stack.enter_context(torch.autocast(device_type=kind, enabled=False))
            return function(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
