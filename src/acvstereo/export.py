"""Export to ONNX (and a ``torch.export`` probe), and running exported graphs with onnxruntime.

The exported graph is the eval model with confidence: inputs ``left``/``right`` (ImageNet-normalised
``[B,3,H,W]`` float32), outputs ``disparity`` and ``confidence`` (``[B,H,W]``). It is traced with
the ``torch.export``-based ONNX exporter (opset 18: ``GridSample``, ``TopK`` for sort,
``GatherElements``); the TorchScript exporter cannot export ``Tensor.unfold`` over a padded input,
which the cost volumes use. With ``dynamic=True`` batch, height and width are symbolic (height and
width must stay multiples of the model's ``input_multiple``); such a graph cannot loop over row
chunks, so it holds ACVNet's full-resolution probability volume at once, which a static-size graph
does not (``modules.chunking``).

``acvstereo export onnx`` checks every graph it writes against the PyTorch model on a real image pair
(the demo's Motorcycle pair, resized to the export size). Exact agreement is not expected: the Fast
models' F2I top-k keeps 24 of 48 candidates, and near-ties between candidates flip under any other
summation order. The check fails only where a user of the graph would notice: a mean |difference|
above 0.01 px, or more than 0.5 % of the pixels off by more than 0.5 px, unless that much is rounding:
where the graph is beyond the tolerance, the model is also run in float64, and the check passes if the
graph is no farther from that exact result than PyTorch's float32 result is, give or take the same
tolerance. Trained weights pass the first rule with room to spare; random weights with a nearly flat
attention (the reference fixtures') need the second, as their output moves by as much when the input
moves by 1e-6 (docs/benchmarks.md).
"""
from __future__ import annotations

import contextlib
import copy
import io
import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .errors import InputError
from .extras import require

__all__ = [
    "OPSET",
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "example_pair",
    "export_onnx",
    "onnx_session",
    "run_onnx",
    "Difference",
    "ParityReport",
    "float64_disparity",
    "onnx_parity",
    "probe_torch_export",
]

OPSET = 18
INPUT_NAMES = ("left", "right")
OUTPUT_NAMES = ("disparity", "confidence")
# Reported: the fraction of pixels within the fixtures' parity tolerance.
PARITY_TOLERANCE_PX = 1e-3
# The export check fails beyond these: mean |difference| (px), or this fraction of pixels off by
# more than OFF_PX (px).
MAX_MEAN_DIFF_PX = 0.01
OFF_PX = 0.5
MAX_OFF_FRACTION = 0.005


class _EvalGraph(nn.Module):
    """The model as exported: ``(left, right) -> (disparity, confidence)``."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        disparity, confidence = self.model(left, right, return_confidence=True)
        return disparity, confidence


def example_pair(
    model: nn.Module, height: int, width: int, batch: int = 1
) -> tuple[torch.Tensor, torch.Tensor]:
    """A seeded random ``[batch,3,H,W]`` pair; ``ValueError`` unless the size suits the model."""
    multiple = int(getattr(model, "input_multiple", 1))
    if height <= 0 or width <= 0 or height % multiple or width % multiple:
        raise ValueError(f"export size {height}x{width} must be positive multiples of {multiple}")
    generator = torch.Generator().manual_seed(0)
    return tuple(torch.randn(batch, 3, height, width, generator=generator) for _ in INPUT_NAMES)


def _dynamic_shapes(model: nn.Module) -> dict[str, dict[int, object]]:
    multiple = int(getattr(model, "input_multiple", 1))
    batch = torch.export.Dim("batch", min=1, max=64)
    rows, cols = torch.export.Dim("rows", min=1, max=256), torch.export.Dim("cols", min=1, max=256)
    axes = {0: batch, 2: multiple * rows, 3: multiple * cols}
    return {name: axes for name in INPUT_NAMES}


@contextlib.contextmanager
def _quiet():
    """The exporter prints progress lines and deprecation warnings; keep the CLI output readable."""
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        yield


def export_onnx(
    model: nn.Module,
    path: str | os.PathLike,
    *,
    height: int = 384,
    width: int = 1248,
    dynamic: bool = False,
    overwrite: bool = False,
) -> Path:
    """Export ``model`` (put in eval mode) to the ONNX file ``path``; returns the path.

    ``height``/``width`` are the traced (static) input size; with ``dynamic`` they are only the
    example and the graph accepts any batch and multiple-of-``input_multiple`` size. An existing
    file is kept unless ``overwrite``; the file is written atomically.
    """
    require("export", "ONNX export", ("onnx", "onnxscript"))
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass --overwrite (overwrite=True) to replace it")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"output folder {path.parent} does not exist")
    model = model.eval()
    # A dynamic batch needs an example batch > 1 (the exporter specialises sizes 0 and 1).
    inputs = example_pair(model, height, width, batch=2 if dynamic else 1)
    graph = _EvalGraph(model)
    shapes = _dynamic_shapes(model) if dynamic else None
    descriptor, temporary = tempfile.mkstemp(suffix=".onnx", dir=path.parent)
    os.close(descriptor)
    try:
        with _quiet(), torch.no_grad():
            program = torch.onnx.export(
                graph, inputs, dynamo=True, opset_version=OPSET, input_names=list(INPUT_NAMES),
                output_names=list(OUTPUT_NAMES), dynamic_shapes=shapes, verbose=False,
            )
            program.save(temporary)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)
    return path


def onnx_session(path: str | os.PathLike, threads: int | None = None):
    """An onnxruntime CPU ``InferenceSession`` for ``path`` (``threads`` intra-op threads)."""
    require("export", "running an ONNX graph", ("onnxruntime",))
    import onnxruntime as ort

    if not Path(path).is_file():
        raise FileNotFoundError(f"ONNX file not found: {path}")
    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = int(threads)
        options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def run_onnx(session, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Run an exported graph: ImageNet-normalised ``[B,3,H,W]`` pair → ``(disparity, confidence)``.

    An input the graph does not take (a static graph given another size) is an ``InputError``.
    """
    from onnxruntime.capi.onnxruntime_pybind11_state import InvalidArgument

    feeds = {name: np.ascontiguousarray(t.detach().cpu().float().numpy()) for name, t in zip(INPUT_NAMES, (left, right))}
    try:
        disparity, confidence = session.run(list(OUTPUT_NAMES), feeds)
    except InvalidArgument as exc:
        raise InputError(
            f"the ONNX graph does not take a {'x'.join(map(str, left.shape))} input ({str(exc).splitlines()[0]}); "
            f"export it at that size or with --dynamic"
        ) from None
    return torch.from_numpy(disparity), torch.from_numpy(confidence)


@dataclass(frozen=True)
class Difference:
    """How far one disparity map is from another, over all pixels."""

    within: float  # fraction within PARITY_TOLERANCE_PX
    mean: float  # px
    max: float  # px
    off: float  # fraction off by more than OFF_PX

    @classmethod
    def between(cls, a: torch.Tensor, b: torch.Tensor) -> Difference:
        """The pixel-wise difference of two disparity maps of the same shape, summarised."""
        diff = (a.double() - b.double()).abs()
        return cls(within=(diff <= PARITY_TOLERANCE_PX).double().mean().item(), mean=diff.mean().item(),
                   max=diff.max().item(), off=(diff > OFF_PX).double().mean().item())

    @property
    def within_tolerance(self) -> bool:
        """Within what matters to a user: mean |diff| <= 0.01 px and <= 0.5 % of pixels off by > 0.5 px."""
        return self.mean <= MAX_MEAN_DIFF_PX and self.off <= MAX_OFF_FRACTION

    def __str__(self) -> str:
        return (f"{self.within:.2%} of pixels within {PARITY_TOLERANCE_PX:g} px, mean |diff| {self.mean:.2g} px, "
                f"max {self.max:.2g} px, {self.off:.2%} off by > {OFF_PX:g} px")


@dataclass(frozen=True)
class ParityReport:
    """An exported graph's disparities against PyTorch's on one pair. Where they differ beyond the
    tolerance, the graph and PyTorch (float32) are each compared with PyTorch computed in float64."""

    to_pytorch: Difference
    graph_to_float64: Difference | None = None
    pytorch_to_float64: Difference | None = None

    @property
    def as_exact_as_pytorch(self) -> bool:
        """The graph is no farther from the float64 result than PyTorch's own float32 result is, give or
        take the tolerance: the difference is rounding in an ill-conditioned model, not a fault."""
        graph, pytorch = self.graph_to_float64, self.pytorch_to_float64
        if graph is None or pytorch is None:
            return False
        return graph.mean <= pytorch.mean + MAX_MEAN_DIFF_PX and graph.off <= pytorch.off + MAX_OFF_FRACTION

    @property
    def passed(self) -> bool:
        return self.to_pytorch.within_tolerance or self.as_exact_as_pytorch

    def __str__(self) -> str:
        verdict = "ok" if self.passed else "FAILED"
        text = f"against PyTorch {self.to_pytorch}"
        if self.graph_to_float64 is not None:
            text += (f"; against PyTorch in float64: the graph {self.graph_to_float64}, PyTorch's float32 "
                     f"{self.pytorch_to_float64}")
        rule = (f"fails beyond a mean of {MAX_MEAN_DIFF_PX:g} px or {MAX_OFF_FRACTION:.1%} of pixels off by "
                f"> {OFF_PX:g} px, unless the graph is that close to being as near the float64 result as "
                f"PyTorch's float32")
        if self.as_exact_as_pytorch and not self.to_pytorch.within_tolerance:
            rule += ("; it is: this model's output moves that much under rounding alone (untrained or "
                     "random weights?)")
        return f"{text} ({verdict}: {rule})"


def float64_disparity(model: nn.Module, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor | None:
    """The eval ``model``'s disparity computed in float64 (on a copy), or ``None`` where a layer has no
    float64 kernel."""
    try:
        with torch.inference_mode():
            return copy.deepcopy(model).eval().double()(left.double(), right.double())[0]
    except (RuntimeError, NotImplementedError):
        return None


def onnx_parity(model: nn.Module, session, left: torch.Tensor, right: torch.Tensor) -> ParityReport:
    """Compare the graph's disparities with the eager eval ``model``'s on one input pair (and, where they
    differ beyond the tolerance, both with the model's float64 result)."""
    with torch.inference_mode():
        reference = model.eval()(left, right)[0]
    ours, _ = run_onnx(session, left, right)
    report = ParityReport(Difference.between(ours, reference))
    exact = None if report.passed else float64_disparity(model, left, right)
    if exact is None:
        return report
    return ParityReport(report.to_pytorch, Difference.between(ours, exact), Difference.between(reference, exact))


def probe_torch_export(model: nn.Module, height: int, width: int) -> tuple[bool, str]:
    """Whether ``torch.export.export`` captures the eval model at ``height x width``: ``(ok, message)``."""
    inputs = example_pair(model.eval(), height, width)
    try:
        with _quiet(), torch.no_grad():
            program = torch.export.export(_EvalGraph(model), inputs, strict=False)
    except Exception as exc:  # report any capture failure, whatever its type
        return False, f"torch.export failed: {type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
    nodes = sum(1 for node in program.graph.nodes if node.op == "call_function")
    return True, f"torch.export works: {nodes} ops captured"
