# The recipe of the weights bundled in acvstereo/weights/fast_acvnet.safetensors.
# Fast-ACVNet trained ONLY on the built-in synthetic generator (no real images, no download), on a
# 2-core CPU (AVX-512 without AMX / AVX-512-BF16: bf16 autocast would be emulated there and measured
# 1.4x slower than fp32, 5.5 vs 4.0 s/step, so this run is fp32). Reference schedule shape:
# attention-only stage, then complete.
# Reproduce:  scripts/train_bundled_weights.sh   (resumable: run it again to continue)
model: fast_acvnet
max_disp: 192
batch_size: 4
seed: 2026
device: cpu
amp: none
grad_clip: 10.0
num_workers: 1
train_data:
  - name: synthetic
    crop: [128, 256]
    photometric: false
    occlusion_p: 0.0
    options: {n: 1000000, size: [160, 288], max_disp: 96, seed: 0, n_objects: [6, 16], n_thin: [1, 4], low_texture_p: 0.1}
val_data:
  name: synthetic
  options: {n: 24, size: [160, 288], max_disp: 96, seed: 999, low_texture_p: 0.1}
steps_per_epoch: 50
stages:
  - name: attention
    epochs: 2
    lr: 0.001
    attention_only: true
    loss_weights: [1.0, 0.3]
  - name: full
    epochs: 12
    lr: 0.001
    lr_milestones: [9, 11]
    loss_weights: [1.0, 0.3, 0.5, 0.3]
val_every_epochs: 1
save_every_steps: 25
log_every_steps: 10
out_dir: runs/bundled_fast_acvnet
