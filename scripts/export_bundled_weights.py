"""Turn the bundled-weights training run into the package's weights, model card and curve plot.

    .venv/bin/python scripts/export_bundled_weights.py runs/bundled_fast_acvnet

Reads ``best.ckpt`` of the run (best by the recipe's ``select`` rule on the held-out real scenes;
``last.ckpt`` with ``--last``), checks it loads strictly into the registered architecture, writes
``src/acvstereo/weights/<model>.safetensors`` atomically, scores it in fp32 (what users run) against
OpenCV StereoSGBM on the held-out real validation scenes of every domain and on the demo's
Motorcycle pair (never trained or tuned on; scripts/compare_peers.py; ``--peers FILE`` adds the
PSMNet rows of a ``compare_peers.py --json`` file), and writes the model card ``<model>.md`` and the
curve ``<model>_curve.png``.
The run folder's ``init.json`` (``--record-warm-start MODEL``, which scripts/train_bundled_weights.sh
runs when a run starts from the committed weights) holds those weights' metadata: their lineage (every
earlier training segment, acvstereo.train.lineage), to which the export adds this run's segments.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import torch
import yaml
from safetensors import safe_open
from safetensors.torch import save_file

from acvstereo.checkpoint import read_checkpoint, read_state_dict
from acvstereo.demo import format_table, run_demo
from acvstereo.registry import create_model
from acvstereo.precision import describe_hardware
from acvstereo.train.config import config_from_dict
from acvstereo.train.lineage import (Segment, describe_training_data, lineage_from_metadata,
                                     lineage_to_metadata, read_run_records, run_segments)
from compare_peers import (MOTORCYCLE, domain_means, domain_table, matcher_method, scene_table, score_method,
                           sgbm_method, validation_pairs)
from model_card_curve import card_curve, curve, curve_table, latest_records, plot_curve

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "src" / "acvstereo" / "weights"
RUN_STAGE = "real + synthetic fine-tuning"
# The weights committed in cab1166 (5,450 steps) were written before safetensors carried a lineage;
# their history, from the model cards of 9e013ae and cab1166:
LEGACY_LINEAGE = (
    Segment("synthetic pre-training (attention-only stage, then complete; random init)", 700, 0.65,
            "Intel(R) Xeon(R) Processor @ 2.00GHz, 2 cores (AVX-512; no AMX / AVX-512-BF16)", "fp32",
            "100 % synthetic (generator v1)"),
    Segment(RUN_STAGE, 4750, 4.29, "Intel(R) Xeon(R) Processor, 2 cores (AMX, AVX-512-BF16)",
            "bf16 autocast + channels-last", "75 % folder ../shared/data/real_train, 25 % synthetic "
            "(generator v1, photometric off) to step 1,800 of the run; then 65 % folder "
            "../shared/data/real_train, 35 % synthetic (generator v2)"),
)
LEGACY_METADATA = {"steps": "4750", "total_steps": "5450"}


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="training run folder (has best.ckpt, metrics.jsonl)")
    parser.add_argument("--last", action="store_true", help="export last.ckpt instead of best.ckpt")
    parser.add_argument("--out", type=Path, default=WEIGHTS_DIR,
                        help="folder for the weights, card and curve (default: the package's; another one for a dry run)")
    parser.add_argument("--hardware", default="",
                        help="hardware of the run's starts logged without a 'start' record (default: this machine)")
    parser.add_argument("--peers", type=Path, metavar="FILE",
                        help="a scripts/compare_peers.py --json file whose PSMNet rows join the card's tables")
    parser.add_argument("--record-warm-start", metavar="MODEL",
                        help="only write RUN/init.json: the committed weights of MODEL that a fresh run starts from")
    return parser.parse_args()


def record_warm_start(run: Path, model: str) -> None:
    """``run/init.json``: how many steps the committed weights of ``model`` already had."""
    meta = weights_metadata(WEIGHTS_DIR / f"{model}.safetensors")
    run.mkdir(parents=True, exist_ok=True)
    record = {"total_steps": int(meta.get("total_steps", meta.get("steps", 0))), "weights": meta}
    (run / "init.json").write_text(json.dumps(record))


def write_safetensors(path: Path, state: dict[str, torch.Tensor], metadata: dict[str, str]) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        save_file({k: v.contiguous() for k, v in state.items()}, tmp, metadata=metadata)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def weights_metadata(path: Path) -> dict[str, str]:
    with safe_open(str(path), "pt") as handle:
        return handle.metadata() or {}


def init_metadata(run: Path) -> dict[str, str] | None:
    """The metadata of the weights the run warm-started from (None for a run from scratch)."""
    path = run / "init.json"
    return json.loads(path.read_text())["weights"] if path.is_file() else None


def _is_legacy(metadata: dict[str, str]) -> bool:
    return all(metadata.get(key) == value for key, value in LEGACY_METADATA.items())


def inherited_lineage(metadata: dict[str, str] | None) -> list[Segment]:
    """The segments of the weights the run warm-started from."""
    if metadata is None:
        return []
    lineage = lineage_from_metadata(metadata)
    if lineage is not None:
        return lineage
    if _is_legacy(metadata):
        return list(LEGACY_LINEAGE)
    raise SystemExit("the weights the run started from (init.json) carry no lineage; say where they came from")


def inherited_curve(metadata: dict[str, str] | None, model: str) -> dict[int, dict[str, dict]]:
    """The validation curve of the weights the run warm-started from: their metadata's ``curve``, or
    for the legacy weights their rows in the committed card's curve table (up to their total step)."""
    if metadata is None:
        return {}
    if "curve" in metadata:
        return {int(step): sets for step, sets in json.loads(metadata["curve"]).items()}
    if not _is_legacy(metadata):
        return {}
    last = int(metadata["total_steps"])
    points = card_curve((WEIGHTS_DIR / f"{model}.md").read_text())
    return {step: sets for step, sets in points.items() if step <= last}


def previous_export(model: str, inherited: list[Segment]) -> list[tuple[int, str]]:
    """Where the committed weights were exported from the same run (their lineage extends the
    lineage the run inherited): the run step at which each of their segments of this run ends, with
    its data mix, in order; else empty."""
    path = WEIGHTS_DIR / f"{model}.safetensors"
    lineage = (lineage_from_metadata(weights_metadata(path)) or []) if path.is_file() else []
    if lineage[:len(inherited)] != inherited:
        return []
    run = lineage[len(inherited):]
    ends = np.cumsum([segment.steps for segment in run], dtype=int)
    return [(int(end), segment.data) for end, segment in zip(ends, run)]


def label_unrecorded_starts(records: list[dict], exported: list[tuple[int, str]], current: str) -> list[dict]:
    """The run's records, each start logged without its data mix (before start records carried one)
    given one: the mix the last export of this run described for the segment the start's step falls
    in (``exported``: :func:`previous_export`), the run's own config (``current``) after them, so that
    a recipe changed between working periods is told apart."""
    labelled = []
    for record in records:
        if record.get("event") == "start" and "data" not in record:
            described = [data for end, data in exported if record["step"] < end]
            record = {**record, "data": described[0] if described else current}
        labelled.append(record)
    return labelled


def lineage_table(segments: list[Segment]) -> str:
    rows = ["| # | stage | steps | total after | hours | hardware | precision | data |",
            "|---:|---|---:|---:|---:|---|---|---|"]
    total = 0
    for number, segment in enumerate(segments, 1):
        total += segment.steps
        hours = "?" if segment.hours is None else f"{segment.hours:.2f}"
        rows.append(f"| {number} | {segment.stage} | {segment.steps:,} | {total:,} | {hours} | "
                    f"{segment.hardware} | {segment.precision} | {segment.data} |")
    return "\n".join(rows)


def peer_scores(config: dict, checkpoint: Path, model: str, peers: Path | None) -> dict[str, dict[str, list[dict]]]:
    """Ours (fp32) and SGBM on every held-out real scene and the Motorcycle pair, and the PSMNet
    entry of a ``compare_peers.py --json`` file where given (``method -> domain -> scenes``)."""
    pairs = validation_pairs(config_from_dict(config))
    methods = {"acvstereo (these weights)": score_method(matcher_method(model, str(checkpoint)), pairs),
               "OpenCV StereoSGBM": score_method(sgbm_method(), pairs)}
    if peers is not None:
        recorded = json.loads(peers.read_text())
        if recorded.get("scale", 1.0) != 1.0:
            raise SystemExit(f"{peers} was matched at scale {recorded['scale']:g}; the card's tables are at scale 1")
        recorded = recorded["methods"]
        methods.update({name: scores for name, scores in recorded.items() if "PSMNet" in name})
    return methods


def main() -> None:
    args = parse_args()
    if args.record_warm_start:
        return record_warm_start(args.run, args.record_warm_start)
    source = args.run / ("last.ckpt" if args.last else "best.ckpt")
    checkpoint = read_checkpoint(source)
    model_name = checkpoint["model_name"]
    state = read_state_dict(source)
    create_model(model_name).load_state_dict(state, strict=True)
    steps = int(checkpoint.get("progress", {}).get("global_step", 0))
    config = checkpoint["config"]
    inherited = init_metadata(args.run)
    lineage = inherited_lineage(inherited)
    offset = sum(segment.steps for segment in lineage)
    records = read_run_records(args.run)
    current_data = describe_training_data(config["train_data"])
    # Only a warm-started run can have been exported before (from scratch, the committed weights are another run's).
    exported = previous_export(model_name, lineage) if inherited is not None else []
    records = label_unrecorded_starts(records, exported, current_data)
    lineage += run_segments(records, steps, RUN_STAGE, current_data,
                            unknown_hardware=args.hardware or describe_hardware("cpu"))
    points = {**inherited_curve(inherited, model_name), **curve(latest_records(records), offset, steps)}
    args.out.mkdir(parents=True, exist_ok=True)
    target = args.out / f"{model_name}.safetensors"
    write_safetensors(target, state, {"model": model_name, "steps": str(steps), "total_steps": str(steps + offset),
                                      "source": source.name, "lineage": lineage_to_metadata(lineage),
                                      "curve": json.dumps(points)})
    demo = run_demo(Path(tempfile.mkdtemp(prefix="acvstereo-card-")), model=model_name, checkpoint=str(target))
    methods = peer_scores(config, target, model_name, args.peers)
    sgbm_lines = {domain: {"epe": means["epe"], "thres2": means["bad2"]}
                  for domain, means in domain_means(methods["OpenCV StereoSGBM"]).items()}
    plot_curve(points, lineage, sgbm_lines, args.out / f"{model_name}_curve.png")
    card = CARD.format(
        model=model_name, steps=steps, total=steps + offset, source=source.name,
        history=lineage_table(lineage), hours=sum(segment.hours or 0.0 for segment in lineage),
        batch=config["batch_size"], averaging=averaging_note(config), curve=curve_table(points), demo=format_table(demo),
        domains=domain_table(methods), scenes=scene_table(methods),
        val_scenes=", ".join(row["scene"] for domain, rows in methods["OpenCV StereoSGBM"].items()
                             if domain != MOTORCYCLE for row in rows),
        selection=selection_note(config), hardware=describe_hardware("cpu"),
        size_mb=target.stat().st_size / 1e6, config=yaml.safe_dump(config, sort_keys=False).strip(),
    )
    (args.out / f"{model_name}.md").write_text(card)
    print(card)


def selection_note(config: dict) -> str:
    """How the run chose ``best.ckpt``, in words."""
    select = config.get("select")
    if not select:
        return "best EPE on the first validation set"
    labels = select.get("labels") or ["the first validation set"]
    return f"lowest mean {select.get('metric', 'epe')} over {', '.join(labels)}"


def averaging_note(config: dict) -> str:
    """The card's line on the moving average of the weights, if the run kept one."""
    decay = config.get("ema_decay")
    if decay is None:
        return ""
    return (f"- **Weight averaging:** validation, `best.ckpt` and so these weights are the run's moving\n"
            f"  average of the weights and BatchNorm statistics (`ema_decay: {decay}`, timm's `ModelEmaV3`).\n")


CARD = """# Bundled weights: `{model}`

`acvstereo/weights/{model}.safetensors` ({size_mb:.1f} MB) — used by `StereoMatcher()`, `acvstereo
predict` and `acvstereo demo` when no checkpoint is given. Written by
`scripts/export_bundled_weights.py` (this card, the numbers and `{model}_curve.png` included).

## How they were trained

Every segment of training behind these weights (also stored in the safetensors metadata,
`lineage`), oldest first; each run warm-started from the weights before it with a fresh optimiser.

{history}

- **Total:** {total:,} optimiser steps in {hours:.2f} h of training; exported from `{source}` of the
  last run ({selection}), its step {steps:,}.
- **Pre-training data:** the built-in generator (`acvstereo.data.synthetic`, exact disparity and
  occlusion; textures from scikit-image's photographs — never the Motorcycle pair — and procedural
  patterns), from a random backbone (no ImageNet weights offline).
- **Fine-tuning** (shipped config `bundled_fast_acvnet`, below): batch {batch}, random crops with
  scale jitter, vertical flips and mild camera colour jitter; real samples from
  `../shared/data/real_train/` minus the validation scenes, mixed with synthetic ones as the table says.
{averaging}- **Reproduce / continue:** `scripts/train_bundled_weights.sh` (resumable; without a run folder it
  warm-starts from these weights).

### Real training data and its licences

Middlebury 2001 / 2005 / 2006 / 2014 (quarter resolution), ETH3D two-view scenes and KITTI 2012 /
2015 training frames, as listed in `../shared/data/real_train/README.md`. Middlebury data may be used
and published with citation of the dataset papers (Scharstein et al., GCPR 2014; Scharstein & Pal,
CVPR 2007; Hirschmüller & Scharstein, CVPR 2007; Scharstein & Szeliski, IJCV 2002); ETH3D is CC
BY-NC-SA 4.0 (Schöps et al., CVPR 2017); KITTI is CC BY-NC-SA 3.0 (Geiger et al., CVPR 2012; Menze &
Geiger, CVPR 2015). **These weights inherit those terms** (non-commercial share-alike through the
ETH3D and KITTI data).
Held out of training, for validation: {val_scenes}. The demo's Motorcycle pair (Middlebury 2014)
is only evaluated, never trained or tuned on.

## Demo: Middlebury 2014 "Motorcycle" (scikit-image's copy, 741×500), fp32

Scored over every pixel with finite ground truth; SGBM's holes filled from the left.

```
{demo}
```

## Held-out real validation scenes by domain, fp32 (full images, all pixels with ground truth)

Measured on {hardware}. Per-domain means (each scene once; the count in brackets), with OpenCV
StereoSGBM (searching 1.2× the scene's largest true disparity + 16) and, where given, the authors'
PSMNet KITTI 2015 weights through `psmnet` (`scripts/compare_peers.py`):

{domains}

{scenes}

The KITTI 2015 frames' ground truth (LiDAR, cars fitted with models) sits slightly off its own
images: the right view warped by it matches the left best with the disparity moved by −0.3 to
−0.5 px below 20 px and +0.2 px above 40 px (`scripts/ground_truth_offset.py`; KITTI 2012, ETH3D and
Middlebury within ±0.2 px), and these weights' median errors there have the same signs. Against
the ground truth moved by those offsets the weights of 13,200 steps scored 8.9 % bad-2 on
kitti15_000001 instead of 10.1 %; weights trained on KITTI 2015's 200 frames learn the offset
(kitti15_000001 is one of the PSMNet weights' training frames).

## Curve

Validation during training, in each segment's precision (bf16 autocast is within ~0.05 px of the
fp32 numbers above), carried from run to run in the safetensors metadata (`curve`); the six
Middlebury scenes are the same throughout, ETH3D / KITTI / synthetic streets since the per-domain
validation. `{model}_curve.png` plots it with SGBM's levels dashed.

![curve]({model}_curve.png)

{curve}

## Config of the fine-tuning run

A synthetic dataset without a `generator` key comes from a run started before the generator was
versioned: it is the first-generation generator (`generator: v1`).

```yaml
{config}
```
"""


if __name__ == "__main__":
    main()
