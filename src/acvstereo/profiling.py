"""Model profiles: parameters, FLOPs, peak memory and the per-stage runtime breakdown of the paper's
runtime table (feature extraction, cost volume construction, cost aggregation, disparity prediction).

FLOPs are counted with ``torch.utils.flop_counter.FlopCounterMode`` on the meta device (no memory,
no compute), in eval mode. Two conventions:

* ``"torch"``: FlopCounterMode's own (2 FLOPs per multiply-add; a transposed convolution costs per
  *input* element);
* ``"paper"``: the convention of the paper's tables, multiply-adds (MACs) with transposed
  convolutions counted per *output* element (as ``thop`` does). With it, GwcNet at 960x512 counts
  974 G (paper 976.4 G) and PSMNet 960 G (paper 961.9 G).

Stages are the ones the models mark (``modules.stages``: features, volumes, attention, aggregation,
regression, up-sampling); the paper's four group them (:data:`PAPER_STAGES`): cost volume
construction is the volumes and the attention that filters them, disparity prediction the regression
and up-sampling. The little untagged glue (input checks) counts as feature extraction.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from .modules.stages import OTHER, StageClock
from .registry import create_model

__all__ = [
    "STAGE_NAMES", "PAPER_STAGES", "ModelProfile", "count_parameters", "count_flops", "fine_stage_breakdown",
    "stage_breakdown", "peak_memory", "profile_model", "parse_size",
]

# The paper's runtime-table stages as groups of the stages the models mark.
PAPER_STAGES: dict[str, tuple[str, ...]] = {
    "feature_extraction": ("features", OTHER),
    "cost_volume": ("volumes", "attention"),
    "aggregation": ("aggregation",),
    "prediction": ("regression", "upsampling"),
}
STAGE_NAMES = tuple(PAPER_STAGES)


@dataclass
class ModelProfile:
    """One model's profile at ``height`` x ``width`` (batch 1)."""

    model: str
    height: int
    width: int
    parameters: int
    flops: int  # FlopCounterMode convention
    paper_macs: int  # the paper tables' convention
    peak_memory_bytes: int | None = None  # CUDA only
    device: str = "cpu"
    stage_ms: dict[str, float] = field(default_factory=dict)
    total_ms: float | None = None

    def to_dict(self) -> dict:
        """A JSON-ready dict."""
        return asdict(self)


def parse_size(text: str) -> tuple[int, int]:
    """``"HxW"`` → ``(H, W)``; ``ValueError`` with the expected form otherwise."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(part.strip().isdigit() and int(part) > 0 for part in parts):
        raise ValueError(f"size must look like HxW with positive integers (e.g. 512x960), got {text!r}")
    return int(parts[0]), int(parts[1])


def count_parameters(model: nn.Module) -> int:
    """The number of parameters (learned scalars) of ``model``."""
    return sum(parameter.numel() for parameter in model.parameters())


def _conv_macs_by_output(x_shape, w_shape, _bias, _stride, _padding, _dilation, transposed, *args,
                         out_shape=None, **kwargs) -> int:
    # 2 x (MACs per output element) x output elements, for plain and transposed convolutions alike.
    return 2 * x_shape[0] * torch.Size(w_shape).numel() * torch.Size(out_shape[2:]).numel()


def count_flops(name: str, height: int, width: int, *, convention: str = "torch", **model_kwargs) -> int:
    """Eval-mode FLOPs of registered model ``name`` on a ``1x3xHxW`` pair, counted on the meta device.

    ``convention="paper"`` returns multiply-adds with transposed convolutions counted per output
    element (see the module docstring).
    """
    if convention not in ("torch", "paper"):
        raise ValueError(f"convention must be 'torch' or 'paper', got {convention!r}")
    with torch.device("meta"):
        model = create_model(name, **model_kwargs).eval()
        left, right = torch.empty(1, 3, height, width), torch.empty(1, 3, height, width)
    aten = torch.ops.aten
    mapping = {aten.convolution: _conv_macs_by_output, aten._convolution: _conv_macs_by_output}
    counter = FlopCounterMode(display=False, custom_mapping=mapping if convention == "paper" else {})
    with counter, torch.no_grad():
        model(left, right)
    total = counter.get_total_flops()
    return total // 2 if convention == "paper" else total


def fine_stage_breakdown(
    model: nn.Module, left: torch.Tensor, right: torch.Tensor, *, repeats: int = 3, warmup: int = 1
) -> tuple[dict[str, float], float]:
    """Mean milliseconds of ``model(left, right)`` under ``no_grad`` in each stage the model marks
    (``modules.stages.STAGES`` and ``other``), and in all; ``ValueError`` for a model that marks none."""
    totals: dict[str, float] = {}
    total_ms = 0.0
    with torch.no_grad():
        for run in range(warmup + repeats):
            with StageClock(left.device) as clock:
                model(left, right)
            if run >= warmup:
                totals = {stage: totals.get(stage, 0.0) + ms for stage, ms in clock.ms.items()}
                total_ms += sum(clock.ms.values())
    if repeats and totals[OTHER] == total_ms:
        raise ValueError(f"{type(model).__name__} marks no stages (acvstereo.modules.stages)")
    return {stage: ms / repeats for stage, ms in totals.items()}, total_ms / repeats


def stage_breakdown(
    model: nn.Module, left: torch.Tensor, right: torch.Tensor, *, repeats: int = 3, warmup: int = 1
) -> tuple[dict[str, float], float]:
    """Mean milliseconds of ``model(left, right)`` in each of the paper's stages (:data:`STAGE_NAMES`)."""
    fine, total_ms = fine_stage_breakdown(model, left, right, repeats=repeats, warmup=warmup)
    return {stage: sum(fine[part] for part in parts) for stage, parts in PAPER_STAGES.items()}, total_ms


def peak_memory(model: nn.Module, left: torch.Tensor, right: torch.Tensor) -> int | None:
    """Peak CUDA memory (bytes) of one ``no_grad`` forward; None on other devices."""
    if left.device.type != "cuda":
        return None
    torch.cuda.reset_peak_memory_stats(left.device)
    with torch.no_grad():
        model(left, right)
    torch.cuda.synchronize(left.device)
    return torch.cuda.max_memory_allocated(left.device)


def profile_model(
    name: str, height: int = 512, width: int = 960, *, device: str = "cpu", timing: bool = True,
    repeats: int = 3, max_disp: int = 192,
) -> ModelProfile:
    """Parameters, FLOPs (both conventions), and with ``timing`` the peak memory and the per-stage
    runtime of registered model ``name`` (random weights, eval mode, a random normalised pair)."""
    model = create_model(name, max_disp=max_disp).eval()
    multiple = model.input_multiple
    if height % multiple or width % multiple:
        raise ValueError(f"{name} needs a size divisible by {multiple}, got {height}x{width}")
    profile = ModelProfile(
        model=name, height=height, width=width, parameters=count_parameters(model),
        flops=count_flops(name, height, width, max_disp=max_disp),
        paper_macs=count_flops(name, height, width, convention="paper", max_disp=max_disp), device=device,
    )
    if timing:
        model = model.to(device)
        generator = torch.Generator().manual_seed(0)
        left, right = (torch.randn(1, 3, height, width, generator=generator).to(device) for _ in range(2))
        profile.stage_ms, profile.total_ms = stage_breakdown(model, left, right, repeats=repeats)
        profile.peak_memory_bytes = peak_memory(model, left, right)
    return profile
