# ACVNet on Scene Flow, as the released train_sceneflow.py: three stages of 64 epochs each
# (attention weights only -> attention frozen -> complete), Adam(0.9, 0.999), lr 1e-3 halved at
# epochs 20, 32, 40, 48, 56, global batch 20, random 256x512 crops, max disparity 192.
# Point the roots at your copy: --set train_data.0.root=/data/sceneflow --set val_data.root=/data/sceneflow
model: acvnet
max_disp: 192
batch_size: 20
num_workers: 8
seed: 1
train_data:
  - name: sceneflow
    root: data/sceneflow
    split: train
    crop: [256, 512]
val_data:
  name: sceneflow
  root: data/sceneflow
  split: test
  crop: [512, 960]
  crop_mode: bottom_right
stages:
  - &sceneflow_stage
    name: attention
    epochs: 64
    lr: 0.001
    lr_milestones: [20, 32, 40, 48, 56]
    lr_gamma: 0.5
    attention_only: true
    loss_weights: [1.0]
  - <<: *sceneflow_stage
    name: frozen_attention
    attention_only: false
    freeze_attention: true
    loss_weights: [0.5, 0.7, 1.0]
  - <<: *sceneflow_stage
    name: full
    attention_only: false
    loss_weights: [0.5, 0.5, 0.7, 1.0]
val_every_epochs: 1
save_every_steps: 1000
keep_every_epochs: 4
log_every_steps: 50
out_dir: runs/acvnet_sceneflow
