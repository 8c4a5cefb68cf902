# The recipe of the weights bundled in acvstereo/weights/fast_acvnet.safetensors: fine-tuning on real
# scenes mixed with synthetic ones, warm-started from the committed weights (init_checkpoint: bundled),
# which came from the synthetic pre-training (attention-only stage, then complete; model card).
# Real data: ../shared/data/real_train (33 Middlebury / ETH3D pairs, licences in the model card) minus
# the fixed validation scenes below; the demo's Motorcycle pair is monitored (val_data) and never
# trained on. The synthetic share was the first-generation generator (generator: v1) for the first
# 1,800 fine-tuning steps; it is the second generation (v2) since scripts/compare_synthetic_generators.py
# showed v2 far better (from scratch, 1000 steps: real val EPE 4.64 vs 8.29, Motorcycle 3.03 vs 6.27),
# and its share went from 25 % to 35 % then, against over-fitting the 27 real training scenes. The
# synthetic validation set stays v1, for one curve.
# ema_decay: validation and best.ckpt use a moving average of the weights (added at step 2,300 of the
# seventh session's run, whose real-scene validation EPE swung 1.2-1.6 px between checkpoints at batch 4).
# amp: auto = bf16 autocast + channels-last where bf16 is native (AMX / CUDA), else fp32.
# Reproduce / continue:  scripts/train_bundled_weights.sh   (resumable: --resume auto)
model: fast_acvnet
max_disp: 192
batch_size: 4
seed: 2027
device: auto
amp: auto
grad_clip: 10.0
ema_decay: 0.998
num_workers: 1
init_checkpoint: bundled
train_data:
  - name: folder
    root: ../shared/data/real_train
    weight: 0.65
    scale: [0.8, 1.25]
    crop: [256, 384]
    pad_if_smaller: true
    vflip_p: 0.2
    camera_jitter: 1.0
    options:
      exclude: &real_val [mb2001_barn2, mb2005_Moebius, mb2006_Lampshade1, mb2006_Wood2, mb2014Q_Playroom,
                          mb2014Q_Recycle]
  - name: synthetic
    weight: 0.35
    crop: [256, 384]
    camera_jitter: 0.5
    options: {n: 100000, size: [288, 416], max_disp: 128, seed: 0, generator: v2}
val_data:
  - name: folder
    label: real
    root: ../shared/data/real_train
    options: {names: *real_val}
  - name: folder
    label: motorcycle
    root: runs/monitor/motorcycle
  - name: synthetic
    label: synthetic
    options: {n: 16, size: [256, 384], max_disp: 128, seed: 999, generator: v1, photometric: false,
              low_texture_p: 0.1}
steps_per_epoch: 250
stages:
  - name: finetune
    epochs: 400
    lr: 0.0005
    # A run folder lost between machines restarts from the committed weights with a fresh Adam: at
    # full lr that cost 0.3 px of real validation EPE over the first 250 steps (2026-12-17).
    warmup_steps: 250
    # Halve the lr after 1,000, 1,500 and 2,000 steps of a run: one 3-hour CPU working period
    # trains ~2,200, so each period's export has had the decay. At a constant 5e-4 the real
    # validation EPE only went 1.32 -> 1.22 px over the last 1,250 of 5,000 steps. The paper's
    # fine-tuning ends at a lower lr too.
    lr_milestones: [4, 6, 8]
    loss_weights: [1.0, 0.3, 0.5, 0.3]
val_every_epochs: 1
save_every_steps: 100
log_every_steps: 10
out_dir: runs/bundled_fast_acvnet
