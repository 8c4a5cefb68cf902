"""Model profiles: parameters, FLOPs, peak memory and the per-stage runtime breakdown of the paper's
runtime table (feature extraction, cost volume construction, cost aggregation, disparity prediction).

FLOPs are counted with ``torch.utils.flop_counter.FlopCounterMode`` on the meta device (no memory,
no compute), in eval mode. Two conventions:

* ``"torch"``: FlopCounterMode's own (2 FLOPs per multiply-add; a transposed convolution costs per
  *input* element);
* ``"paper"``: the convention of the paper's tables, multiply-adds (MACs) with transposed
  convolutions counted per *output* element (as ``thop`` does). With it, GwcNet at 960x512 counts
  974 G (paper 976.4 G) and PSMNet 960 G (paper 961.9 G).

Stages come from a model's ``stage_modules()`` (``CostVolumeNet``) or, for ACVNet and the
Fast-ACVNet family, from the submodule names listed here. Time spent inside a stage's modules is
that stage's; time between modules (functional code such as correlation volumes) goes to the next
stage that starts, and time after the last module to the last stage (the released models' soft-argmin
and up-sampling are functional code after their cost heads).
"""
from __future__ import annotations

import fnmatch
import time
from dataclasses import asdict, dataclass, field

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from .registry import create_model

__all__ = [
    "STAGE_NAMES", "ModelProfile", "count_parameters", "count_flops", "stage_modules",
    "stage_breakdown", "peak_memory", "profile_model", "parse_size",
]

STAGE_NAMES = ("feature_extraction", "cost_volume", "aggregation", "prediction")

# Top-level submodule name patterns of each stage, for models without ``stage_modules()``.
_RELEASED_STAGES: dict[str, dict[str, tuple[str, ...]]] = {
    "ACVNet": {
        "feature_extraction": ("feature_extraction", "concatconv"),
        "cost_volume": ("patch", "patch_l*", "dres1_att*", "dres2_att*", "classif_att*"),
        "aggregation": ("dres0", "dres1", "dres2", "dres3"),
        "prediction": ("classif0", "classif1", "classif2"),
    },
    "_FastACVFamily": {
        "feature_extraction": ("feature", "feature_up", "stem_2", "stem_4", "stem_8"),
        "cost_volume": ("patch", "corr_feature_att_8", "hourglass_att", "propagation", "sampler",
                        "conv", "desc", "corr_stem", "corr_feature_att_4", "concat_feature"),
        "aggregation": ("concat_stem", "concat_feature_att_4", "hourglass"),
        "prediction": ("spx_4", "spx_2", "spx"),
    },
}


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


def stage_modules(model: nn.Module) -> dict[str, list[nn.Module]]:
    """The modules of each stage of :data:`STAGE_NAMES`; ``ValueError`` for a model without stages."""
    if hasattr(model, "stage_modules"):
        return {stage: [module] for stage, module in model.stage_modules().items()}
    for cls in type(model).__mro__:
        patterns = _RELEASED_STAGES.get(cls.__name__)
        if patterns is not None:
            return {
                stage: [child for child_name, child in model.named_children()
                        if any(fnmatch.fnmatchcase(child_name, pattern) for pattern in names)]
                for stage, names in patterns.items()
            }
    raise ValueError(f"{type(model).__name__} does not expose its stages (no stage_modules())")


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def stage_breakdown(
    model: nn.Module, left: torch.Tensor, right: torch.Tensor, *, repeats: int = 3, warmup: int = 1
) -> tuple[dict[str, float], float]:
    """Mean per-stage and total milliseconds of ``model(left, right)`` under ``no_grad``."""
    device = left.device
    marks: list[tuple[float, str | None]] = []

    def enter(stage: str):
        def hook(*_):
            _synchronize(device)
            marks.append((time.perf_counter(), stage))
        return hook

    def leave(*_):
        _synchronize(device)
        marks.append((time.perf_counter(), None))

    handles = []
    for stage, modules in stage_modules(model).items():
        for module in modules:
            handles.append(module.register_forward_pre_hook(enter(stage)))
            handles.append(module.register_forward_hook(leave))
    totals = dict.fromkeys(STAGE_NAMES, 0.0)
    total_ms = 0.0
    try:
        with torch.no_grad():
            for run in range(warmup + repeats):
                marks.clear()
                _synchronize(device)
                start = time.perf_counter()
                model(left, right)
                _synchronize(device)
                end = time.perf_counter()
                if run >= warmup:
                    _attribute(marks, start, end, totals)
                    total_ms += (end - start) * 1e3
    finally:
        for handle in handles:
            handle.remove()
    return {stage: ms / repeats for stage, ms in totals.items()}, total_ms / repeats


def _attribute(marks: list[tuple[float, str | None]], start: float, end: float, totals: dict[str, float]) -> None:
    """Add the milliseconds of one run to ``totals``: time inside a stage's module is that stage's,
    a gap between modules goes to the next stage that starts (at the end: to the last stage)."""
    previous, running, gap, last = start, None, 0.0, STAGE_NAMES[0]
    for moment, stage in [*marks, (end, None)]:
        span = (moment - previous) * 1e3
        if running is None:
            gap += span
        else:
            totals[running] += span
        if stage is not None:
            totals[stage] += gap
            gap, last = 0.0, stage
        running, previous = stage, moment
    totals[last] += gap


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
