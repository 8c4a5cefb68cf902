#!/usr/bin/env bash
# Reproduce the bundled weights: train Fast-ACVNet on the synthetic generator (resumable: run it again
# after an interruption and it continues from last.ckpt), then export weights + model card.
# Extra arguments go to `acvstereo train`, e.g. on a GPU (data is generated where it runs):
#   scripts/train_bundled_weights.sh --set device=cuda --set amp=bf16 --set batch_size=32
set -euo pipefail
cd "$(dirname "$0")/.."
make setup
run=runs/bundled_fast_acvnet
if [ -f "$run/last.ckpt" ]; then resume=(--resume auto); else resume=(); fi
.venv/bin/acvstereo train --config bundled_fast_acvnet --out "$run" "${resume[@]}" "$@"
.venv/bin/python scripts/export_bundled_weights.py "$run"
