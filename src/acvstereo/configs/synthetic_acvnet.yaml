# ACVNet's three-stage recipe on the built-in synthetic generator, shrunk for a laptop CPU:
# 64x128 crops, max disparity 64, one short epoch per stage.
model: acvnet
max_disp: 64
batch_size: 2
seed: 1
train_data:
  - name: synthetic
    crop: [64, 128]
    options: {n: 100, size: [80, 160], max_disp: 48, seed: 0}
val_data:
  name: synthetic
  options: {n: 8, size: [64, 128], max_disp: 48, seed: 12345}
stages:
  - {name: attention, epochs: 1, lr: 0.001, attention_only: true, loss_weights: [1.0]}
  - {name: frozen_attention, epochs: 1, lr: 0.001, freeze_attention: true, loss_weights: [0.5, 0.7, 1.0]}
  - {name: full, epochs: 1, lr: 0.001, loss_weights: [0.5, 0.5, 0.7, 1.0]}
save_every_steps: 25
log_every_steps: 5
out_dir: runs/synthetic_acvnet
