"""``acvstereo benchmark``: the JSON report's structure on a tiny size with one repeat (never timings),
the table, the timing helper, the ceiling and the refusals."""
from __future__ import annotations

import json
import os
import statistics

import pytest
import torch

from acvstereo import precision as precision_module
from acvstereo.benchmark import _torch_paths, format_table, matmul_ceiling, time_forward, write_json
from acvstereo.cli import main
from acvstereo.modules.stages import STAGES


def test_benchmark_command_writes_the_report(tmp_path, capsys):
    target = tmp_path / "bench.json"
    argv = ["benchmark", "--model", "fast_acvnet_plus", "--size", "64x64", "--threads", "1",
            "--precision", "fp32,bf16", "--repeats", "1", "--json", str(target)]
    assert main(argv) == 0
    report = json.loads(target.read_text())
    assert report["size"] == [64, 64] and report["threads"] == 1 and report["repeats"] == 1
    assert set(report["matmul_ceiling_gflops"]) == {"fp32", "bf16"}
    assert report["torch_hugepages"] is (os.environ.get("THP_MEM_ALLOC_ENABLE") == "1")
    paths = [(r["precision"], r["backend"]) for r in report["results"]]
    assert paths == [("fp32", "torch"), ("bf16", "torch")]
    for entry in report["results"]:
        assert "error" not in entry, entry
        assert len(entry["times_s"]) == 1 and entry["median_s"] > 0 and entry["flops"] > 0
        assert entry["peak_rss_mb"] >= entry["baseline_rss_mb"] > 0
        assert set(entry["stages_ms"]) == {*STAGES, "other"}
        assert {"gflops_per_s", "speedup_vs_exact", "memory_vs_exact", "precision_run"} <= set(entry)
    assert report["results"][0]["speedup_vs_exact"] == 1.0
    assert "| fast_acvnet_plus | torch fp32 |" in capsys.readouterr().out
    assert main(argv) == 2  # the report is kept unless --overwrite
    assert "exists" in capsys.readouterr().err


@pytest.mark.parametrize("option, value, message", [
    ("--precision", "fp8", "unknown precision"), ("--size", "64", "HxW"), ("--model", "nope", "unknown model"),
])
def test_benchmark_rejects_bad_options(tmp_path, capsys, option, value, message):
    argv = {"--model": "fast_acvnet_plus", "--size": "64x64", "--json": str(tmp_path / "b.json"), option: value}
    assert main(["benchmark", *[x for pair in argv.items() for x in pair]]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "b.json").exists()


def test_time_forward_counts_warmup_and_repeats():
    calls = []
    timing = time_forward(lambda: calls.append(1), repeats=3, warmup=2)
    assert len(calls) == 5 and len(timing["times_s"]) == 3
    assert timing["min_s"] <= timing["median_s"] <= timing["max_s"] and timing["spread"] >= 0


def test_matmul_ceiling_is_positive():
    assert matmul_ceiling(torch.float32, threads=1, size=128, repeats=1) > 0


def test_table_marks_failed_paths_and_json_is_atomic(tmp_path):
    report = {"size": [64, 64], "threads": 1, "repeats": 1,
              "matmul_ceiling_gflops": {"fp32": 100.0, "bf16": 500.0},
              "results": [{"model": "m", "precision": "fp32", "backend": "onnxruntime", "error": "boom"}]}
    assert "boom" in format_table(report)
    path = write_json(report, tmp_path / "r.json")
    assert json.loads(path.read_text()) == report
    with pytest.raises(FileExistsError):
        write_json(report, path)
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_table_names_a_precision_that_fell_back():
    entry = {"model": "m", "backend": "torch", "precision": "bf16", "precision_run": "fp32-fast", "median_s": 1.0,
             "spread": 0.1, "peak_rss_mb": 10.0, "inference_rss_mb": 5.0, "gflops_per_s": 1.0,
             "speedup_vs_exact": 1.0, "memory_vs_exact": 1.0}
    report = {"size": [64, 64], "threads": 1, "repeats": 1,
              "matmul_ceiling_gflops": {"fp32": 100.0, "bf16": 500.0}, "results": [entry]}
    assert "| torch fp32-fast (bf16 asked: no fast path here) |" in format_table(report)
    report["fallbacks"] = {"bf16": "fp32-fast"}
    assert "bf16 runs as fp32-fast on this machine" in format_table(report)


def test_a_precision_falling_back_to_a_listed_one_is_not_rerun(monkeypatch):
    monkeypatch.setattr(precision_module, "cpu_supports_bf16", lambda: False)
    paths, fallbacks = _torch_paths(["fp32-fast", "bf16"])
    assert paths == [("fp32", "torch"), ("fp32-fast", "torch")] and fallbacks == {"bf16": "fp32-fast"}
    monkeypatch.setattr(precision_module, "cpu_supports_bf16", lambda: True)
    paths, fallbacks = _torch_paths(["fp32", "fp32-fast", "bf16"])
    assert [p for p, _ in paths] == ["fp32", "fp32-fast", "bf16"] and fallbacks == {}


@pytest.mark.parametrize("precision", ["fp32", "auto"])
def test_benchmark_train_times_full_steps_and_names_the_precision(tmp_path, capsys, precision):
    target = tmp_path / "train.json"
    argv = ["benchmark", "--train", "--model", "fast_acvnet", "--batch", "1", "--size", "64x128",
            "--threads", "1", "--repeats", "4", "--precision", precision, "--json", str(target)]
    assert main(argv) == 0
    report = json.loads(target.read_text())
    assert len(report["times_s"]) == 4
    assert report["train_step_s"] == pytest.approx(statistics.median(report["times_s"]))
    assert report["batch"] == 1 and report["size"] == [64, 128] and report["threads"] == 1
    native = precision_module.cpu_supports_bf16()
    expected = "bf16" if precision == "auto" and native else "fp32"
    assert report["precision"] == expected and report["channels_last"] is True  # every CPU precision
    assert report["hardware"] == precision_module.describe_hardware("cpu")
    printed = capsys.readouterr().out
    assert "training step" in printed and "forward backward" in printed and "page faults" in printed
    assert report["page_faults_per_step"] >= 0 and report["kernel_s_per_step"] >= 0
    split = report["split"]
    assert split["backward_ms"]["features"] > 0 and split["forward_ms"]["features"] > 0
    assert "data_wait_fraction" not in report
    assert main([*argv[:-2], "--repeats", "2", "--json", str(tmp_path / "x.json")]) == 2


def test_benchmark_train_times_the_step_of_a_changed_training_config(tmp_path, capsys):
    target = tmp_path / "train.json"
    changes = ["freeze_bn=true", "frozen_modules=[feature.conv_stem, feature.bn1]"]
    argv = ["benchmark", "--train", "--model", "fast_acvnet", "--batch", "1", "--size", "64x128",
            "--threads", "1", "--repeats", "4", "--json", str(target)]
    assert main([*argv, *(f"--set={change}" for change in changes)]) == 0
    assert json.loads(target.read_text())["overrides"] == changes
    assert f"{changes[0]}, {changes[1]}: median" in capsys.readouterr().out
    assert main([*argv, "--overwrite", "--set", "frozen_modules=[feature.stem]"]) == 2
    assert "did you mean 'feature.conv_stem'" in capsys.readouterr().err
    assert main(["benchmark", "--model", "fast_acvnet", "--json", str(tmp_path / "x.json"), "--set", "freeze_bn=true"]) == 2


def test_benchmark_train_on_a_configs_data_reports_the_wait_for_data(tmp_path, capsys):
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text("model: fast_acvnet\nnum_workers: 1\nseed: 3\nstages: [{name: full}]\n"
                      "train_data: {name: synthetic, crop: [64, 128], options: {n: 16, size: [64, 160], max_disp: 32}}\n")
    target = tmp_path / "train.json"
    assert main(["benchmark", "--train", "--model", "fast_acvnet", "--batch", "1", "--size", "64x128",
                 "--threads", "1", "--repeats", "4", "--data", str(recipe), "--json", str(target)]) == 0
    report = json.loads(target.read_text())
    assert report["data"] == str(recipe) and report["num_workers"] == 1
    assert len(report["loaded_times_s"]) == 4
    assert report["loaded_step_s"] == pytest.approx(statistics.median(report["loaded_times_s"]))
    assert 0.0 <= report["data_wait_fraction"] < 1.0
    assert report["loaded_wall_s_per_step"] >= min(report["loaded_times_s"])
    assert f"on the data of {recipe} (1 loader worker(s))" in capsys.readouterr().out
