"""Inference benchmark: every (precision, backend) path of a model, each in a fresh subprocess.

Per configuration: one warm-up, ``repeats`` timed eval forwards (median and spread), the process's
peak RSS (``ru_maxrss`` of a subprocess that only builds the model and runs it), a per-stage
breakdown (``profiling.fine_stage_breakdown``: the stages the models mark, ``modules.stages``), and
the achieved GFLOP/s (FLOPs from ``FlopCounterMode``) next to a matmul ceiling measured in the same
run. Every path is reported as a ratio to the exact fp32 PyTorch path of the same run. The ONNX
graph is exported in its own subprocess first, so the exporter's memory is not counted.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import torch

from .extras import require
from .hugepages import THP_VARIABLE
from .precision import cpu_supports_bf16, describe_hardware

__all__ = ["BACKENDS", "matmul_ceiling", "time_forward", "measure", "run_benchmark", "format_table", "write_json"]

BACKENDS = ("torch", "onnxruntime")
_CHILD_FLAG = "--child"


def matmul_ceiling(dtype: torch.dtype, threads: int, size: int = 2048, repeats: int = 5) -> float:
    """Best GFLOP/s of a ``size x size`` matmul in ``dtype`` with ``threads`` threads."""
    torch.set_num_threads(threads)
    a, b = torch.randn(size, size).to(dtype), torch.randn(size, size).to(dtype)
    torch.mm(a, b)
    best = min(_seconds(lambda: torch.mm(a, b)) for _ in range(repeats))
    return 2 * size ** 3 / best / 1e9


def _seconds(function) -> float:
    start = time.perf_counter()
    function()
    return time.perf_counter() - start


def time_forward(run, repeats: int, warmup: int = 1) -> dict[str, Any]:
    """Time ``run()`` ``repeats`` times after ``warmup`` calls: seconds, median, min/max, spread."""
    for _ in range(warmup):
        run()
    times = [_seconds(run) for _ in range(repeats)]
    median = statistics.median(times)
    return {"times_s": times, "median_s": median, "min_s": min(times), "max_s": max(times),
            "spread": (max(times) - min(times)) / median}


def _torch_runner(config: dict[str, Any]):
    from .precision import autocast, prepare_model, resolve_precision
    from .registry import create_model

    torch.manual_seed(0)
    model = create_model(config["model"], checkpoint=config.get("checkpoint")).eval()
    precision = resolve_precision(config["precision"])
    model = prepare_model(model, precision)
    left, right = (torch.randn(1, 3, config["height"], config["width"]) for _ in range(2))

    def run():
        with torch.inference_mode(), autocast(precision):
            return model(left, right)

    return run, model, (left, right), precision


def measure(config: dict[str, Any]) -> dict[str, Any]:
    """Measure one configuration in this process (the subprocess side of :func:`run_benchmark`)."""
    torch.set_num_threads(config["threads"])
    result: dict[str, Any] = {"precision_run": config["precision"]}
    if config["backend"] == "onnxruntime":
        from .export import onnx_session, run_onnx

        session = onnx_session(config["onnx_path"], threads=config["threads"])
        left, right = (torch.randn(1, 3, config["height"], config["width"]) for _ in range(2))
        result["baseline_rss_mb"] = _peak_rss_mb()
        result.update(time_forward(lambda: run_onnx(session, left, right), config["repeats"]))
    else:
        from .precision import autocast
        from .profiling import fine_stage_breakdown

        run, model, (left, right), precision = _torch_runner(config)
        result["baseline_rss_mb"] = _peak_rss_mb()
        result.update(time_forward(run, config["repeats"]))
        result["precision_run"] = precision
        with autocast(precision):
            stages, _ = fine_stage_breakdown(model, left, right, repeats=1, warmup=0)
        result["stages_ms"] = stages
    result["peak_rss_mb"] = _peak_rss_mb()
    # What inference itself adds to the process (the imported libraries and weights are the baseline).
    result["inference_rss_mb"] = result["peak_rss_mb"] - result["baseline_rss_mb"]
    return result


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _export_for_benchmark(config: dict[str, Any]) -> None:
    from .export import export_onnx
    from .registry import create_model

    torch.manual_seed(0)
    model = create_model(config["model"], checkpoint=config.get("checkpoint")).eval()
    export_onnx(model, config["onnx_path"], height=config["height"], width=config["width"], overwrite=True)


def _child(config: dict[str, Any]) -> dict[str, Any]:
    command = [sys.executable, "-m", "acvstereo.benchmark", _CHILD_FLAG, json.dumps(config)]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return {"error": f"subprocess failed: {tail}"}
    return json.loads(done.stdout.strip().splitlines()[-1])


def run_benchmark(
    models: list[str], height: int, width: int, threads: int, *, precisions=("fp32", "bf16"),
    backends=("torch",), repeats: int = 5, checkpoint: str | None = None,
) -> dict[str, Any]:
    """Benchmark every model × path; returns the report (see ``write_json`` / ``format_table``)."""
    from .profiling import count_flops

    if repeats < 1 or threads < 1:
        raise ValueError(f"repeats and threads must be at least 1, got {repeats} and {threads}")
    unknown = set(backends) - set(BACKENDS)
    if unknown:
        raise ValueError(f"unknown backend(s) {', '.join(sorted(unknown))}; choose from {', '.join(BACKENDS)}")
    if "onnxruntime" in backends:
        require("export", "the onnxruntime benchmark")
    paths, fallbacks = _torch_paths(precisions if "torch" in backends else ())
    paths += [("fp32", "onnxruntime")] if "onnxruntime" in backends else []
    report: dict[str, Any] = {
        "fallbacks": fallbacks,
        "size": [height, width], "threads": threads, "repeats": repeats, "cpu": describe_hardware("cpu"),
        # The subprocesses inherit this process's environment (acvstereo.hugepages).
        "torch_hugepages": os.environ.get(THP_VARIABLE) == "1",
        # Emulated bf16 (no AMX / AVX-512-BF16) runs ~1 GFLOP/s: 2048³ would take minutes.
        "matmul_ceiling_gflops": {"fp32": matmul_ceiling(torch.float32, threads),
                                  "bf16": matmul_ceiling(torch.bfloat16, threads,
                                                         size=2048 if cpu_supports_bf16() else 512)},
        "results": [],
    }
    with tempfile.TemporaryDirectory() as scratch:
        for model in models:
            flops = count_flops(model, height, width)
            exact = None
            for precision, backend in paths:
                config = {"model": model, "height": height, "width": width, "threads": threads,
                          "precision": precision, "backend": backend, "repeats": repeats,
                          "checkpoint": checkpoint, "onnx_path": str(Path(scratch) / f"{model}.onnx")}
                if backend == "onnxruntime":
                    export = _child({**config, "export": True})
                    entry = export if "error" in export else _child(config)
                else:
                    entry = _child(config)
                entry.update(model=model, precision=precision, backend=backend, flops=flops)
                if (precision, backend) == ("fp32", "torch") and "median_s" in entry:
                    exact = entry
                if "median_s" in entry:
                    entry["gflops_per_s"] = flops / entry["median_s"] / 1e9
                if "median_s" in entry and exact is not None:
                    entry["speedup_vs_exact"] = exact["median_s"] / entry["median_s"]
                    entry["memory_vs_exact"] = entry["peak_rss_mb"] / exact["peak_rss_mb"]
                report["results"].append(entry)
    return report


def _torch_paths(precisions) -> tuple[list[tuple[str, str]], dict[str, str]]:
    """The torch paths to run, exact fp32 first: a precision that falls back to one already listed
    on this machine (bf16 -> fp32-fast without native bf16) is reported as a fallback, not rerun."""
    from .precision import resolve_precision

    paths, runs, fallbacks = [], set(), {}
    for precision in ["fp32", *precisions]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ran = resolve_precision(precision)
        if ran in runs:
            if ran != precision:
                fallbacks[precision] = ran
            continue
        runs.add(ran)
        paths.append((precision, "torch"))
    return paths, fallbacks


def format_table(report: dict[str, Any]) -> str:
    """A Markdown table of the report, one row per model × path."""
    ceiling = report["matmul_ceiling_gflops"]
    lines = [
        f"{report['size'][0]}x{report['size'][1]}, {report['threads']} threads, median of "
        f"{report['repeats']}; matmul ceiling fp32 {ceiling['fp32']:.0f} / bf16 {ceiling['bf16']:.0f} GFLOP/s"
        f"{'; torch huge pages on' if report.get('torch_hugepages') else ''}",
        "",
        "| model | path | median s | spread | peak RSS MB (inference) | GFLOP/s | speed-up | memory | stages ms (feat/vol/att/agg/reg/up/other) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for entry in report["results"]:
        ran = entry.get("precision_run", entry["precision"])
        asked = "" if ran == entry["precision"] else f" ({entry['precision']} asked: no fast path here)"
        path = f"{entry['backend']} {ran}{asked}"
        if "error" in entry:
            lines.append(f"| {entry['model']} | {path} | {entry['error']} |||||||")
            continue
        if "speedup_vs_exact" not in entry:
            entry = {**entry, "speedup_vs_exact": float("nan"), "memory_vs_exact": float("nan")}
        stages = entry.get("stages_ms")
        stage_text = " / ".join(f"{v:.0f}" for v in stages.values()) if stages else "-"
        lines.append(
            f"| {entry['model']} | {path} | {entry['median_s']:.2f} | {entry['spread']:.0%} | "
            f"{entry['peak_rss_mb']:.0f} ({entry['inference_rss_mb']:.0f}) | {entry['gflops_per_s']:.0f} | {entry['speedup_vs_exact']:.2f}x | "
            f"{entry['memory_vs_exact']:.2f}x | {stage_text} |"
        )
    lines += [f"\n{asked} runs as {ran} on this machine (no fast {asked} here): not run twice."
              for asked, ran in report.get("fallbacks", {}).items()]
    return "\n".join(lines)


def write_json(report: dict[str, Any], path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write ``report`` to ``path`` atomically; an existing file is kept unless ``overwrite``."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass --overwrite to replace it")
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(json.dumps(report, indent=2))
    os.replace(temporary, path)
    return path


def _child_main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="acvstereo.benchmark")
    parser.add_argument(_CHILD_FLAG, required=True, metavar="CONFIG_JSON")
    config = json.loads(parser.parse_args(argv).child)
    if config.get("export"):
        _export_for_benchmark(config)
        print(json.dumps({"exported": config["onnx_path"]}))
    else:
        print(json.dumps(measure(config)))


if __name__ == "__main__":
    _child_main(sys.argv[1:])
