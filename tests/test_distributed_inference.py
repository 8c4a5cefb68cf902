"""``predict`` and ``evaluate`` under ``torchrun`` with 2 CPU processes (gloo): the same outputs and
metrics as one process, each pair handled by exactly one process, a failing pair reported once."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from acvstereo.distributed import DistributedContext, shard, shard_size
from acvstereo.cli import main
from acvstereo.io import read_pfm
from predict_fixtures import MODEL, checkpoint, one_thread  # noqa: F401  (fixtures)
from test_cli_predict import write_folders

# One thread per process in both runs: oneDNN's results may depend on the thread count.
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def _acvstereo(*args, processes: int = 1) -> subprocess.CompletedProcess:
    launcher = ([sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={processes}"]
                if processes > 1 else [sys.executable])
    return subprocess.run([*launcher, "-m", "acvstereo", *map(str, args)], env=ENV, capture_output=True,
                          text=True, timeout=300)


@pytest.mark.parametrize("world", [1, 2, 3])
@pytest.mark.parametrize("count", [0, 1, 2, 5, 7])
def test_shards_cover_every_item_once(world, count):
    shares = [list(shard(iter(range(count)), DistributedContext(rank=r, world_size=world))) for r in range(world)]
    assert sorted(i for share in shares for i in share) == list(range(count))
    assert [len(s) for s in shares] == [shard_size(count, DistributedContext(rank=r, world_size=world))
                                        for r in range(world)]
    assert max(map(len, shares)) - min(map(len, shares)) <= 1


@pytest.fixture(scope="module")
def five_pairs(tmp_path_factory):
    return write_folders(tmp_path_factory.mktemp("pairs"), names=("a", "b", "c", "d", "e"))


def test_predict_under_torchrun_equals_one_process(tmp_path, checkpoint, five_pairs):
    model = ["--model", MODEL, "--checkpoint", checkpoint]
    single = _acvstereo("predict", *model, *five_pairs, "-o", tmp_path / "one", "--pfm")
    double = _acvstereo("predict", *model, *five_pairs, "-o", tmp_path / "two", "--pfm", processes=2)
    assert single.returncode == 0, single.stderr
    assert double.returncode == 0, double.stderr
    assert "wrote 5 pair(s)" in single.stdout
    assert double.stdout.count("wrote 5 pair(s)") == 1 and "by 2 processes (3, 2)" in double.stdout
    names = sorted(p.name for p in (tmp_path / "one").iterdir())
    assert names == [f"{n}.pfm" for n in "abcde"] == sorted(p.name for p in (tmp_path / "two").iterdir())
    for name in names:
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()


def test_a_failing_pair_is_reported_once_and_the_others_are_written(tmp_path, checkpoint, five_pairs):
    left, right = (tmp_path / side for side in ("left", "right"))
    for side, source in zip((left, right), five_pairs):
        side.mkdir()
        for image in source.iterdir():
            (side / image.name).write_bytes(image.read_bytes())
    (left / "d.png").write_bytes(b"not a png")  # d goes to rank 1 of 2 (a c e / b d)
    result = _acvstereo("predict", "--model", MODEL, "--checkpoint", checkpoint, left, right, "-o",
                        tmp_path / "out", "--pfm", processes=2)
    assert result.returncode != 0
    ours = [line for line in result.stderr.splitlines() if line.startswith("acvstereo predict: error: ")]
    assert len(ours) == 1 and ours[0].startswith(f"acvstereo predict: error: d ({left / 'd.png'}, {right / 'd.png'}): ")
    # The workers exit with status 2 and no traceback; torchrun's launcher then prints its own summary
    # of the failed workers (ChildFailedError), which no worker can suppress.
    assert "cannot decode" in ours[0] and result.stderr.count("Traceback") == 1 and "ChildFailedError" in result.stderr
    assert "wrote 4 pair(s)" in result.stdout and "1 failed" in result.stdout
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [f"{n}.pfm" for n in "abce"]


def test_one_process_also_goes_on_past_a_failing_pair(tmp_path, capsys, checkpoint, five_pairs):
    left = tmp_path / "left"
    left.mkdir()
    for image in five_pairs[0].iterdir():
        (left / image.name).write_bytes(b"" if image.name == "a.png" else image.read_bytes())
    code = main(["predict", "--model", MODEL, "--checkpoint", str(checkpoint), str(left), str(five_pairs[1]),
                 "-o", str(tmp_path / "out"), "--pfm"])
    captured = capsys.readouterr()
    assert code == 2 and captured.err.count("\n") == 1 and "error: a (" in captured.err
    assert "wrote 4 pair(s)" in captured.out and "1 failed" in captured.out


@pytest.fixture(scope="module")
def folder_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    assert main(["synth", "--out", str(root), "--n", "5", "--size", "32x64", "--max-disp", "24"]) == 0
    return root


def test_evaluate_under_torchrun_gives_the_single_process_numbers(tmp_path, checkpoint, folder_dataset):
    runs = {}
    for processes in (1, 2):
        out = tmp_path / str(processes)
        result = _acvstereo("evaluate", "--dataset", "folder", "--root", folder_dataset, "--model", MODEL,
                            "--checkpoint", checkpoint, "--json", f"{out}.json", "--csv", f"{out}.csv",
                            "--save-dir", out, processes=processes)
        assert result.returncode == 0, result.stderr
        assert result.stdout.count("images scored") == 1
        runs[processes] = json.loads(Path(f"{out}.json").read_text())
    assert runs[2].pop("processes") == 2
    assert runs[1] == runs[2] and runs[1]["n_images"] == 5
    assert (tmp_path / "1.csv").read_text() == (tmp_path / "2.csv").read_text()
    for name in (f"{i:06d}.pfm" for i in range(5)):
        assert (read_pfm(tmp_path / "1" / name) == read_pfm(tmp_path / "2" / name)).all()
