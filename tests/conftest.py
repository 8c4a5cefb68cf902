"""Shared test fixtures: the reference directory (../shared/reference or $ACVSTEREO_REFERENCE_DIR)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

REPO_ROOT = Path(__file__).resolve().parents[1]

# Fixture pass rule (reference README): every output has >= 99 % of pixels within 1e-3 px.
PARITY_TOLERANCE_PX = 1e-3
PARITY_MIN_FRACTION = 0.99
# The fixtures were produced with 2 threads (reference README). Reduction order follows the thread
# count, and on the chaotic random-weight noise cases a different order moves outputs past 1e-3 px
# (fast_acvnet_plus train mode: 8 % of pixels within tolerance at 1 thread, bit-exact at 2).
REFERENCE_THREADS = 2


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


def assert_parity(outputs: list[torch.Tensor], references: list[torch.Tensor], label: str) -> list[float]:
    """Check the pass rule on every output; return the per-output fractions."""
    assert len(outputs) == len(references), f"{label}: {len(outputs)} outputs, reference has {len(references)}"
    fractions = [parity_fraction(o, r) for o, r in zip(outputs, references)]
    assert all(f >= PARITY_MIN_FRACTION for f in fractions), f"{label}: parity fractions {fractions}"
    return fractions


