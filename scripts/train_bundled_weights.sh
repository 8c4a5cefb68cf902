#!/usr/bin/env bash
# Train (or continue) the bundled Fast-ACVNet weights with the shipped recipe `bundled_fast_acvnet`,
# then export the best weights so far and the model card.
#   - resumable: with runs/bundled_fast_acvnet/last.ckpt present it continues (--resume auto);
#   - without a run folder it warm-starts from the committed weights (init_checkpoint: bundled) with
#     a fresh optimiser;
#   - TRAIN_ONLY=1 skips the export (for a background run that is exported later).
# Extra arguments go to `acvstereo train`, e.g. on a GPU:
#   scripts/train_bundled_weights.sh --set device=cuda --set batch_size=16 --set 'train_data.0.crop=[256,512]'
set -euo pipefail
cd "$(dirname "$0")/.."
# Sleeping, not spinning, OpenMP threads: with any other busy process on a 2-core machine spinning
# threads made steps up to 10x slower (2026-12-18).
export OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"
make setup
run=runs/bundled_fast_acvnet
.venv/bin/python -c "from acvstereo.demo import save_motorcycle_folder; save_motorcycle_folder('runs/monitor/motorcycle')"
if [ ! -f "$run/last.ckpt" ] && [ ! -f "$run/init.json" ]; then
  # A fresh run warm-starts from the committed weights: remember how many steps they already had.
  .venv/bin/python scripts/export_bundled_weights.py "$run" --record-warm-start fast_acvnet
fi
.venv/bin/acvstereo train --config bundled_fast_acvnet --out "$run" --resume auto "$@"
if [ "${TRAIN_ONLY:-0}" != 1 ]; then .venv/bin/python scripts/export_bundled_weights.py "$run"; fi
