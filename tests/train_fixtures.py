"""Shared pieces of the training tests: a tiny stand-in stereo model and dataset (a helper module
written into a temporary folder, also the torchrun / subprocess entry point), its config and helpers."""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

HELPER_SOURCE = '''
"""Stand-in stereo model and dataset (tests/train_fixtures.py); ``python helper.py CFG OUT [RESUME [DELAY]]``."""
import sys
import time

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import Dataset

from acvstereo.registry import register_model
from acvstereo.train import load_config, run_training


class TinyStereo(nn.Module):
    """Soft-argmin over 8 disparity candidates at 1/4; returns [full-res, 1/4] in training."""

    def __init__(self, max_disp):
        super().__init__()
        self.features = nn.Sequential(nn.Conv2d(3, 8, 3, padding=1), nn.BatchNorm2d(8), nn.ReLU())
        self.cost = nn.Conv2d(16, 8, 3, padding=1)
        self.register_buffer("values", torch.linspace(0, max_disp - 4, 8))

    def forward(self, left, right):
        left, right = F.avg_pool2d(left, 4), F.avg_pool2d(right, 4)
        logits = self.cost(torch.cat([self.features(left), self.features(right)], 1))
        low = (logits.softmax(1) * self.values[None, :, None, None]).sum(1)
        full = F.interpolate(low[:, None], scale_factor=4, mode="bilinear", align_corners=False)[:, 0]
        return [full, low] if self.training else [full]


@register_model("tiny_test", input_multiple=4)
def tiny_test(*, max_disp=192, attention_only=False, freeze_attention=False):
    return TinyStereo(max_disp)


class ShiftedPairs(Dataset):
    """Noise pairs with one disparity each (all pixels valid); a random crop from torch's global RNG."""

    def __init__(self, count, height=32, width=64, delay=0.0, same=False):
        self.count, self.height, self.width, self.delay, self.same = count, height, width, delay, same

    def __len__(self):
        return self.count

    def __getitem__(self, index):
        time.sleep(self.delay)
        g = torch.Generator().manual_seed(0 if self.same else index)
        shift = int(torch.randint(4, 24, (1,), generator=g))
        texture = torch.randn(3, self.height + 8, self.width + 40, generator=g)
        left, right = texture[:, :, shift:], texture[:, :, :-shift]
        y, x = (0, 0) if self.same else (int(torch.randint(0, 9, (1,))), int(torch.randint(0, 9, (1,))))
        crop = (slice(None), slice(y, y + self.height), slice(x, x + self.width))
        gt = torch.full((self.height, self.width), float(shift))
        return left[crop].contiguous(), right[crop].contiguous(), gt, gt > 0


if __name__ == "__main__":
    config_path, out_dir, *rest = sys.argv[1:]
    resume = rest[0] if rest and rest[0] != "-" else None
    delay = float(rest[1]) if len(rest) > 1 else 0.0
    run_training(load_config(config_path), out_dir, resume,
                 train_set=ShiftedPairs(24, delay=delay), val_set=ShiftedPairs(2))
'''

TINY_CONFIG = {
    "model": "tiny_test",
    "max_disp": 32,
    "batch_size": 4,
    "seed": 3,
    "freeze_bn": True,
    "log_every_steps": 1,
    "save_every_steps": 2,
    "steps_per_epoch": 6,
    "stages": [{"name": "one", "epochs": 2, "lr": 0.01, "lr_milestones": [1], "loss_weights": [1.0, 0.3]}],
}


@pytest.fixture(scope="module")
def helper(tmp_path_factory) -> object:
    """The helper module, imported once (registers ``tiny_test``); ``helper.path`` is its file."""
    path = tmp_path_factory.mktemp("helper") / "train_helper.py"
    path.write_text(HELPER_SOURCE)
    if "train_helper" not in sys.modules:
        spec = importlib.util.spec_from_file_location("train_helper", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules["train_helper"] = module
    module = sys.modules["train_helper"]
    module.path = path
    return module


def write_config(folder: Path, **changes) -> Path:
    raw = json.loads(json.dumps(TINY_CONFIG))
    raw.update(changes)
    path = folder / "config.yaml"
    folder.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(raw))
    return path


def train_records(out: Path, kind: str = "train") -> dict[int, dict]:
    """Step -> record of ``metrics.jsonl``; records after a resume replace earlier ones."""
    records = {}
    for line in (out / "metrics.jsonl").read_text().splitlines():
        entry = json.loads(line)
        if entry.get("kind") == kind:
            records[entry["step"]] = entry
    return records


def subprocess_env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def run_helper(helper, *args, timeout=240) -> subprocess.CompletedProcess:
    result = subprocess.run([sys.executable, str(helper.path), *map(str, args)], capture_output=True,
                            text=True, timeout=timeout, env=subprocess_env())
    assert result.returncode == 0, result.stderr[-3000:]
    return result


class Interrupted(RuntimeError):
    pass


class InterruptAfter(torch.utils.data.Dataset):
    """``dataset``, raising :class:`Interrupted` from its ``fetches + 1``-th item on (a crash)."""

    def __init__(self, dataset, fetches):
        self.dataset, self.left = dataset, fetches

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, index):
        self.left -= 1
        if self.left < 0:
            raise Interrupted("interrupted")
        return self.dataset[index]
