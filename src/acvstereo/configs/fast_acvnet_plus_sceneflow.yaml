# Fast-ACVNet+ on Scene Flow, as the released code: 24 epochs training the attention weights only,
# then 24 epochs of the complete model (no freezing), Adam(0.9, 0.999), lr 1e-3 halved at epochs
# 10, 15, 18, 21, loss weights [1.0, 0.3, 0.5, 0.3] for [pred_up, pred 1/4, att_up, att 1/4]; asymmetric
# colour augmentation and, with p=0.5, a right-image rectangle filled with its mean colour.
# (the global batch is not part of the reference facts; 20 follows ACVNet.)
model: fast_acvnet_plus
max_disp: 192
batch_size: 20
num_workers: 8
seed: 1
train_data:
  - name: sceneflow
    root: data/sceneflow
    split: train
    crop: [256, 512]
    photometric: true
    occlusion_p: 0.5
val_data:
  name: sceneflow
  root: data/sceneflow
  split: test
  crop: [512, 960]
  crop_mode: bottom_right
stages:
  - &sceneflow_stage
    name: attention
    epochs: 24
    lr: 0.001
    lr_milestones: [10, 15, 18, 21]
    lr_gamma: 0.5
    attention_only: true
    loss_weights: [1.0, 0.3]
  - <<: *sceneflow_stage
    name: full
    attention_only: false
    loss_weights: [1.0, 0.3, 0.5, 0.3]
val_every_epochs: 1
save_every_steps: 1000
keep_every_epochs: 2
log_every_steps: 50
out_dir: runs/fast_acvnet_plus_sceneflow
