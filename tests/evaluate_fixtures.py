"""Tiny datasets in the benchmarks' layouts and the checks shared by the ``acvstereo evaluate`` tests.

Each layout is written from synthetic pairs; the tests compare what ``evaluate`` reports with
``acvstereo.metrics`` computed on the model's outputs for inputs prepared independently here.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image

from acvstereo import create_model, metrics, save_checkpoint
from acvstereo.cli import main
from acvstereo.data.synthetic import generate_pair
from acvstereo.io import to_float_rgb, write_kitti_disparity, write_pfm, write_png_rgb

MEAN = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)


@pytest.fixture(scope="module")
def model_and_checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    model = create_model("fast_acvnet").eval()
    path = tmp_path_factory.mktemp("ckpt") / "random.ckpt"
    save_checkpoint(path, model)
    return model, path


def synthetic_pair(seed: int, size: tuple[int, int]) -> dict:
    return generate_pair(np.random.default_rng(seed), size, max_disp=48)


def write_views(left_path: Path, right_path: Path, pair: dict) -> None:
    for path, key in ((left_path, "left"), (right_path, "right")):
        path.parent.mkdir(parents=True, exist_ok=True)
        write_png_rgb(path, pair[key])


def write_ground_truth_pfm(path: Path, disparity: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_pfm(path, disparity)


def write_kitti_frame(folder: Path, names: tuple[str, str, str, str], frame: str, pair: dict,
                       disparity: np.ndarray) -> None:
    """Views and ``occ``/``noc`` ground truth (``noc``: occluded pixels dropped) of one KITTI frame."""
    left, right, occ, noc = (folder / name / frame for name in names)
    write_views(left, right, pair)
    for path, values in ((occ, disparity), (noc, np.where(pair["occlusion"], 0.0, disparity))):
        path.parent.mkdir(parents=True, exist_ok=True)
        write_kitti_disparity(path, values)


def read_views(left_path: Path, right_path: Path) -> tuple[torch.Tensor, torch.Tensor]:
    return tuple(torch.from_numpy(to_float_rgb(p)).permute(2, 0, 1) for p in (left_path, right_path))


def normalised(image: torch.Tensor) -> torch.Tensor:
    return (image - MEAN) / STD


def run_model(model, left: torch.Tensor, right: torch.Tensor) -> np.ndarray:
    with torch.no_grad():
        return model(left[None], right[None])[-1][0].numpy()


def evaluate_cli(tmp_path: Path, checkpoint: Path, dataset: str, root: Path, *extra: str) -> dict:
    out = tmp_path / f"{dataset}.json"
    args = ["evaluate", "--dataset", dataset, "--root", str(root), "--model", "fast_acvnet",
            "--checkpoint", str(checkpoint), "--json", str(out), "--csv", str(tmp_path / f"{dataset}.csv"),
            "--threads", "1", *extra]
    assert main(args) == 0
    return json.loads(out.read_text())


def assert_summary(summary: dict, tallies: list[metrics.ErrorTally], keys: tuple[str, ...]) -> None:
    acc = metrics.MetricAccumulator()
    for tally in tallies:
        acc.add(tally)
    expected = acc.per_image_mean()
    assert summary["n_images"] == len(tallies)
    for key in ("epe", "d1", "thres1", "thres2", "thres3", *keys):
        assert summary[key] == pytest.approx(expected[key], abs=1e-6), key
    assert summary["pixel_weighted"]["epe"] == pytest.approx(acc.pixel_weighted()["epe"], abs=1e-6)


def kitti_pad_inputs(left: torch.Tensor, right: torch.Tensor, size: tuple[int, int]) -> tuple[torch.Tensor, ...]:
    height, width = left.shape[-2:]
    pad = (0, size[1] - width, size[0] - height, 0)  # right, then top; zeros after normalising
    return F.pad(normalised(left), pad), F.pad(normalised(right), pad)


def kitti2012_tree(tmp_path):
    """A one-frame KITTI 2012 training tree (colour views, disp_occ, disp_noc): root, training, frame, pair."""
    root, frame = tmp_path / "kitti12", "000180_10.png"
    pair = synthetic_pair(2, (64, 128))
    training = root / "training"
    write_kitti_frame(training, ("colored_0", "colored_1", "disp_occ", "disp_noc"), frame, pair, pair["disparity"])
    return root, training, frame, pair


def middlebury_style_scene(scene: Path, gt_dir: Path, pair: dict) -> np.ndarray:
    write_views(scene / "im0.png", scene / "im1.png", pair)
    gt = pair["disparity"].copy()
    gt[:5, :5] = np.inf  # missing ground truth
    write_ground_truth_pfm(gt_dir / "disp0GT.pfm", gt)
    nocc = np.where(pair["occlusion"], 128, 255).astype(np.uint8)
    write_png_rgb(gt_dir / "mask0nocc.png", nocc)
    return nocc == 255


class NoInference(torch.nn.Module):
    """A model that must not run: the files are checked before any inference."""

    input_multiple = 32

    def __init__(self) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1))

    def forward(self, left, right):
        raise AssertionError("the model ran before the dataset's files were checked")


def kitti2015_tree(root: Path, frames: dict[str, tuple[str, ...]]) -> Path:
    """KITTI 2015 training frames (name -> the optional folders it has: disp_noc_0, obj_map)."""
    training = root / "training"
    for seed, (frame, optional) in enumerate(frames.items()):
        pair = synthetic_pair(10 + seed, (48, 96))
        write_kitti_frame(training, ("image_2", "image_3", "disp_occ_0", "disp_noc_0"), frame, pair, pair["disparity"])
        if "disp_noc_0" not in optional:
            (training / "disp_noc_0" / frame).unlink()
        if "obj_map" in optional:
            (training / "obj_map").mkdir(exist_ok=True)
            obj = np.zeros((48, 96), np.uint8)
            obj[:, 40:] = 1
            Image.fromarray(obj).save(training / "obj_map" / frame)
    return root
