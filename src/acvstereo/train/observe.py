"""What a training run shows: TensorBoard scalars and images, ``metrics.jsonl``, one line per epoch.

Only the main process (rank 0) writes; on the others every method is a no-op.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, TypeVar

import numpy as np
import torch

from ..extras import require

__all__ = ["RunLog", "DataWait", "format_epoch_summary", "disparity_panels"]

T = TypeVar("T")


def disparity_panels(prediction: torch.Tensor, gt: torch.Tensor) -> dict[str, np.ndarray]:
    """``HxWx3`` uint8 pictures of a prediction: colour disparity, ground truth (same scale), error map."""
    from ..visualize import colorize, error_map

    pred, truth = prediction.detach().float().cpu().numpy(), gt.detach().float().cpu().numpy()
    valid = truth > 0
    vmax = float(truth[valid].max()) if valid.any() else float(pred.max())
    return {
        "disparity": colorize(pred, vmin=0.0, vmax=vmax),
        "ground_truth": colorize(truth, vmin=0.0, vmax=vmax),
        "error": error_map(pred, truth),
    }


def _fmt(value: float, spec: str) -> str:
    return "n/a" if value is None or math.isnan(value) else format(value, spec)


class DataWait:
    """How much of a loop's wall time goes to waiting for its next batch: iterate through
    :meth:`timed`, then read :meth:`fraction` (from the first request to now)."""

    def __init__(self) -> None:
        self.waited_s = 0.0
        self._started: float | None = None

    def timed(self, batches: Iterable[T]) -> Iterator[T]:
        """``batches``, with the time each ``next`` takes added to :attr:`waited_s`."""
        self._started = time.perf_counter()
        iterator = iter(batches)
        while True:
            asked = time.perf_counter()
            try:
                batch = next(iterator)
            except StopIteration:
                return
            finally:
                self.waited_s += time.perf_counter() - asked
            yield batch

    def fraction(self) -> float:
        """Waited seconds over the seconds since iteration began (0 before it began)."""
        elapsed = 0.0 if self._started is None else time.perf_counter() - self._started
        return self.waited_s / elapsed if elapsed > 0 else 0.0


def format_epoch_summary(
    stage: str, epoch: int, epochs: int, step: int, train: Mapping[str, float],
    val: Mapping[str, float] | None, lr: float, seconds: float,
    others: Mapping[str, Mapping[str, float]] | None = None,
) -> str:
    """The one-line epoch summary, e.g. ``[full] epoch 3/64 step 300 loss 1.23 EPE 2.1 ...``;
    further validation sets (``others``: label -> metrics) add their EPE and bad-2."""
    line = (f"[{stage}] epoch {epoch}/{epochs} step {step} loss {_fmt(train.get('loss'), '.4f')} "
            f"EPE {_fmt(train.get('epe'), '.3f')} lr {lr:.2e}")
    if "data_wait" in train:
        line += f" data wait {100 * train['data_wait']:.1f}%"
    if val:
        line += f" | val EPE {_fmt(val.get('epe'), '.3f')} D1 {_fmt(val.get('d1'), '.2f')}%"
    for label, metrics in (others or {}).items():
        line += f" | {label} EPE {_fmt(metrics.get('epe'), '.3f')} bad2 {_fmt(metrics.get('thres2'), '.2f')}%"
    return f"{line} | {seconds:.1f} s"


class RunLog:
    """TensorBoard + ``metrics.jsonl`` + printed summaries of one run (rank 0 only).

    On resume, ``purge_step`` drops TensorBoard events logged after the checkpoint, and the jsonl
    file gets a ``{"event": "resume"}`` record: entries after it supersede those of the same steps.
    """

    def __init__(self, out_dir: Path, enabled: bool, purge_step: int | None = None) -> None:
        self.enabled = enabled
        self.writer = None
        self.jsonl = None
        if not enabled:
            return
        require("train", "TensorBoard logging")
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=str(out_dir / "tensorboard"), purge_step=purge_step)
        self.jsonl = open(out_dir / "metrics.jsonl", "a", encoding="utf-8")
        if purge_step is not None:
            self.record({"event": "resume", "step": purge_step})

    def record(self, entry: Mapping[str, Any]) -> None:
        """Append one JSON record (and flush, so a killed run keeps what it logged)."""
        if self.jsonl is not None:
            self.jsonl.write(json.dumps({"time": round(time.time(), 3), **entry}) + "\n")
            self.jsonl.flush()

    def scalars(self, prefix: str, values: Mapping[str, float], step: int) -> None:
        """TensorBoard scalars ``prefix/name`` and a jsonl record of them."""
        if not self.enabled:
            return
        for name, value in values.items():
            self.writer.add_scalar(f"{prefix}/{name}", value, step)
        self.record({"kind": prefix, "step": step, **values})

    def images(self, tag: str, panels: Mapping[str, np.ndarray], step: int) -> None:
        """TensorBoard ``HxWx3`` images ``tag/name``."""
        if self.enabled:
            for name, image in panels.items():
                self.writer.add_image(f"{tag}/{name}", image, step, dataformats="HWC")

    def line(self, text: str) -> None:
        """Print a summary line (through tqdm, so progress bars stay intact)."""
        if self.enabled:
            from tqdm import tqdm

            tqdm.write(text)
            self.record({"event": "summary", "text": text})

    def close(self) -> None:
        """Flush and close the files."""
        if self.writer is not None:
            self.writer.close()
        if self.jsonl is not None:
            self.jsonl.close()
