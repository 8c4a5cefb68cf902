# Fast-ACVNet on the built-in synthetic stereo generator: a laptop-CPU run (no data to download).
# 128x256 crops, 1 epoch attention-only + 2 epochs complete, 100 steps each (batch 4, 400 pairs).
model: fast_acvnet
max_disp: 96
batch_size: 4
seed: 1
device: auto
train_data:
  - name: synthetic
    crop: [128, 256]
    photometric: true
    options: {n: 400, size: [160, 288], max_disp: 64, seed: 0}
val_data:
  name: synthetic
  options: {n: 16, size: [128, 256], max_disp: 64, seed: 12345}
stages:
  - name: attention
    epochs: 1
    lr: 0.001
    attention_only: true
    loss_weights: [1.0, 0.3]
  - name: full
    epochs: 2
    lr: 0.001
    lr_milestones: [1]
    loss_weights: [1.0, 0.3, 0.5, 0.3]
val_every_epochs: 1
save_every_steps: 50
log_every_steps: 5
out_dir: runs/synthetic_fast_acvnet
