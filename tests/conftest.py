"""Shared test fixtures: the reference directory (../shared/reference or $ACVSTEREO_REFERENCE_DIR)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from acvstereo.precision import _cpuinfo_field

REPO_ROOT = Path(__file__).resolve().parents[1]

# Fixture pass rule (reference README): every output has >= 99 % of pixels within 1e-3 px.
PARITY_TOLERANCE_PX = 1e-3
PARITY_MIN_FRACTION = 0.99
# The fixtures were produced with 2 threads (reference README). Reduction order follows the thread
# count, and on the chaotic random-weight noise cases a different order moves outputs past 1e-3 px
# (fast_acvnet_plus train mode: 8 % of pixels within tolerance at 1 thread, bit-exact at 2).
REFERENCE_THREADS = 2
# The fixtures' rule holds with the reduction order of the CPU kernels they were checked on: ATen's
# and oneDNN's AVX-512 kernels at 2 threads (Sapphire Rapids; the chaotic random-weight cases
# bit-exact). Other kernels sum in another order and flip Top-K near-ties: on an AVX2-only CPU (AMD
# EPYC, measured) fast_acvnet's real-crop eval output has 98.4 % of pixels within 1e-3 px and the
# train-mode noise outputs 8 % (median error 0.01 px). There an output that misses the rule must
# still meet OTHER_KERNELS_MEDIAN_PX (a wrong layer or weight gives median errors of pixels), and
# the test is reported as an expected failure with its numbers, never skipped. ATen's kernel level
# alone does not name those kernels: on an AMD EPYC with AVX-512 (Zen 4, measured) ATen also reports
# AVX512, but oneDNN and MKL take other code paths on AMD CPUs, and fast_acvnet's real-crop eval
# outputs have 98.9 % / 98.4 % of pixels within 1e-3 px; so the fixtures' kernels are Intel's AVX-512 ones.
FIXTURE_CPU_CAPABILITY = "AVX512"
FIXTURE_CPU_VENDOR = "GenuineIntel"
OTHER_KERNELS_MEDIAN_PX = 0.05


def reference_root() -> Path:
    return Path(os.environ.get("ACVSTEREO_REFERENCE_DIR", REPO_ROOT.parent / "shared" / "reference"))


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    root = reference_root()
    if not (root / "fixtures").is_dir():
        pytest.skip(f"reference fixtures not found at {root} (set ACVSTEREO_REFERENCE_DIR)")
    return root


@pytest.fixture(autouse=True)
def _torch_threads(request):
    """Restore torch's thread count after every test (in-process CLI calls set it); tests that use the
    reference fixtures run at the fixtures' thread count."""
    saved = torch.get_num_threads()
    if "reference_dir" in request.fixturenames:
        torch.set_num_threads(REFERENCE_THREADS)
    yield
    torch.set_num_threads(saved)


def parity_fraction(ours: torch.Tensor, reference: torch.Tensor) -> float:
    """Fraction of pixels of ``ours`` within the parity tolerance of ``reference``."""
    assert ours.shape == reference.shape, f"shape {tuple(ours.shape)} != {tuple(reference.shape)}"
    return ((ours.float() - reference.float()).abs() <= PARITY_TOLERANCE_PX).float().mean().item()


def cpu_kernels() -> str:
    """ATen's kernel level and the CPU's vendor, e.g. ``"AVX512 (AuthenticAMD)"``."""
    return f"{torch.backends.cpu.get_cpu_capability()} ({_cpuinfo_field('vendor_id') or 'unknown vendor'})"


def fixture_kernels() -> bool:
    """Whether this CPU runs the kernels the fixtures were checked with (see FIXTURE_CPU_CAPABILITY)."""
    return cpu_kernels() == f"{FIXTURE_CPU_CAPABILITY} ({FIXTURE_CPU_VENDOR})"


def assert_parity(outputs: list[torch.Tensor], references: list[torch.Tensor], label: str) -> list[float]:
    """Check the pass rule on every output; return the per-output fractions. On other kernels an
    output that misses it must have a median error within OTHER_KERNELS_MEDIAN_PX, and the test
    then ends as an expected failure."""
    assert len(outputs) == len(references), f"{label}: {len(outputs)} outputs, reference has {len(references)}"
    fractions = [parity_fraction(o, r) for o, r in zip(outputs, references)]
    if all(f >= PARITY_MIN_FRACTION for f in fractions):
        return fractions
    assert not fixture_kernels(), f"{label}: parity fractions {fractions}"
    medians = [(o.float() - r.float()).abs().median().item() for o, r in zip(outputs, references)]
    assert all(m <= OTHER_KERNELS_MEDIAN_PX for m in medians), \
        f"{label}: parity fractions {fractions}, median errors {medians} px"
    pytest.xfail(f"{label} on {cpu_kernels()} kernels, not the fixtures' {FIXTURE_CPU_CAPABILITY} "
                 f"({FIXTURE_CPU_VENDOR}): parity fractions {[round(f, 4) for f in fractions]}, "
                 f"median errors {[f'{m:.2g}' for m in medians]} px")
