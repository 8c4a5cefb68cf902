"""This tree's speed against an earlier commit's, measured in one run (not a unit test).

Runs ``acvstereo benchmark`` (inference, or ``--train``) for this working tree and for REV (checked
out into a temporary git worktree and imported from there through ``PYTHONPATH``), alternating
between the two ``--rounds`` times so that a drifting or noisy machine hits both alike. Prints, per
model and path, each side's median over all timed runs, the fastest run, the per-stage medians and
the ratio now / then:

    .venv/bin/python scripts/bench_against_commit.py --commit efc557f --model acvnet \\
        --precision fp32,bf16 --size 384x1248 --rounds 3 --repeats 3
    .venv/bin/python scripts/bench_against_commit.py --commit efc557f --model fast_acvnet --train \\
        --precision auto --size 256x512 --rounds 3
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ACVSTEREO = [sys.executable, "-m", "acvstereo"]


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--commit", required=True, help="the earlier revision to measure against")
    parser.add_argument("--model", required=True, help="registered model name(s), comma-separated")
    parser.add_argument("--precision", default="fp32,bf16", help="benchmark --precision (--train: one)")
    parser.add_argument("--size", default="384x1248")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=3, help="alternations of (now, then)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per benchmark call")
    parser.add_argument("--train", action="store_true", help="time training steps")
    parser.add_argument("--batch", type=int, default=2, help="--train: batch size (default 2)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="--train: a training-config value of this tree's step only (benchmark --set), "
                             "e.g. an option REV does not have")
    parser.add_argument("--json", type=Path, help="also write every run's report here")
    return parser.parse_args()


def benchmark(args: argparse.Namespace, source: Path, out: Path, overrides: list[str]) -> dict:
    command = [*ACVSTEREO, "benchmark", "--model", args.model, "--size", args.size,
               "--threads", str(args.threads), "--precision", args.precision,
               "--repeats", str(max(args.repeats, 4 if args.train else 1)), "--json", str(out), "--overwrite"]
    if args.train:
        command += ["--train", "--batch", str(args.batch), *(f"--set={item}" for item in overrides)]
    env = {**os.environ, "PYTHONPATH": str(source / "src")}
    subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


def timings(report: dict, train: bool) -> dict[tuple[str, str], dict]:
    """(model, path) -> {"times": [...], "stages": {stage: ms}} of one report."""
    if train:
        return {(report["model"], f"train {report['precision']}"): {"times": report["times_s"], "stages": {}}}
    return {(r["model"], r["precision"]): {"times": r["times_s"], "stages": r.get("stages_ms") or {}}
            for r in report["results"] if r["backend"] == "torch"}


def merge(runs: list[dict]) -> dict[tuple[str, str], dict]:
    merged: dict[tuple[str, str], dict] = {}
    for run in runs:
        for key, value in run.items():
            entry = merged.setdefault(key, {"times": [], "stages": {}})
            entry["times"] += value["times"]
            for stage, ms in value["stages"].items():
                entry["stages"].setdefault(stage, []).append(ms)
    return merged


def stage_line(stages: dict[str, list[float]]) -> str:
    return " / ".join(f"{statistics.median(v):.0f}" for v in stages.values()) if stages else "-"


def main() -> None:
    args = parse_args()
    if args.overrides and not args.train:
        sys.exit("--set is an option of --train")
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        then_tree = scratch / "then"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(then_tree), args.commit],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            runs = {"now": [], "then": []}
            for round_index in range(args.rounds):
                for side, tree in (("now", REPO), ("then", then_tree)):
                    report = benchmark(args, tree, scratch / f"{side}{round_index}.json",
                                       args.overrides if side == "now" else [])
                    runs[side].append(report)
                    print(f"round {round_index + 1}/{args.rounds} {side} done", flush=True)
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(then_tree)], check=False)
    now = merge([timings(r, args.train) for r in runs["now"]])
    then = merge([timings(r, args.train) for r in runs["then"]])
    print(f"\n{args.size}, {args.threads} threads, {args.rounds} rounds x {args.repeats} runs, alternating; "
          f"then = {args.commit}, now = this tree{''.join(f', {item}' for item in args.overrides)}")
    print("| model | path | then median s (min) | now median s (min) | now / then | stages ms then | stages ms now |")
    print("|---|---|---|---|---|---|---|")
    for key in now:
        if key not in then:
            continue
        old, new = then[key], now[key]
        ratio = statistics.median(new["times"]) / statistics.median(old["times"])
        print(f"| {key[0]} | {key[1]} | {statistics.median(old['times']):.3f} ({min(old['times']):.3f}) | "
              f"{statistics.median(new['times']):.3f} ({min(new['times']):.3f}) | {ratio:.2f}x | "
              f"{stage_line(old['stages'])} | {stage_line(new['stages'])} |")
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1))


if __name__ == "__main__":
    main()
