"""Print the fixture parity of every released model, case and mode (the figures of the closing notes).

For each model with reference fixtures, each case and each mode (eval, train under ``no_grad``,
attention-only), prints the fraction of pixels within 1e-3 px of the reference for every output, at
the fixtures' 2 threads. Uses the tests' own pass rule (``tests/conftest.py``).

    .venv/bin/python scripts/parity_report.py [--reference-dir ../shared/reference]
"""
from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from conftest import PARITY_MIN_FRACTION, REFERENCE_THREADS, parity_fraction, reference_root  # noqa: E402

from acvstereo.registry import create_model  # noqa: E402

MODELS = ("acvnet", "acvnet_small", "fast_acvnet", "fast_acvnet_plus")
MODES = {"eval_out": "eval", "train_out": "train", "eval_att_only_out": "attention-only"}


def case_fractions(name: str, reference: Path) -> list[tuple[str, str, list[float]]]:
    checkpoint = str(reference / "fixtures" / f"{name}.ckpt")
    cases = torch.load(reference / "fixtures" / f"{name}_cases.pt", map_location="cpu", weights_only=True)["cases"]
    full = create_model(name, checkpoint=checkpoint)
    attention = create_model(name, attention_only=True, checkpoint=checkpoint)
    pristine = copy.deepcopy(full.state_dict())
    rows = []
    for case_name, case in cases.items():
        for key, mode in MODES.items():
            model = attention if key == "eval_att_only_out" else full
            if model is full:
                model.load_state_dict(pristine)  # train-mode forwards move BatchNorm running stats
            model.train(key == "train_out")
            with torch.no_grad():
                outputs = model(case["left"], case["right"])
            rows.append((case_name, mode, [parity_fraction(o, r) for o, r in zip(outputs, case[key])]))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference-dir", type=Path, default=reference_root())
    args = parser.parse_args()
    torch.set_num_threads(REFERENCE_THREADS)
    print("| model | case | mode | fraction within 1e-3 px, per output | pass |")
    print("|---|---|---|---|---|")
    for name in MODELS:
        for case_name, mode, fractions in case_fractions(name, args.reference_dir):
            shown = ", ".join(f"{f:.4f}" for f in fractions)
            verdict = "yes" if min(fractions) >= PARITY_MIN_FRACTION else "NO"
            print(f"| {name} | {case_name} | {mode} | {shown} | {verdict} |")


if __name__ == "__main__":
    main()
