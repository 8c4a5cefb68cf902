# ACVNet fine-tuned on KITTI 2012 + 2015 (all 394 training pairs) from the Scene Flow weights:
# 600 epochs, lr 1e-3 divided by 10 at epoch 400, KITTI crop rule, validation on the KITTI 2015
# validation frames. Set the start weights: --set init_checkpoint=sceneflow.ckpt
# (the global batch is not part of the reference facts; 20 follows the Scene Flow recipe).
model: acvnet
max_disp: 192
batch_size: 20
num_workers: 8
seed: 1
init_checkpoint: null
train_data:
  - name: kitti2012
    root: data/kitti2012
    split: all
    crop: [256, 512]
    kitti_crop_rule: true
  - name: kitti2015
    root: data/kitti2015
    split: all
    crop: [256, 512]
    kitti_crop_rule: true
val_data:
  name: kitti2015
  root: data/kitti2015
  split: val
stages:
  - name: kitti
    epochs: 600
    lr: 0.001
    lr_milestones: [400]
    lr_gamma: 0.1
    loss_weights: [0.5, 0.5, 0.7, 1.0]
val_every_epochs: 10
keep_every_epochs: 50
log_every_steps: 10
out_dir: runs/acvnet_kitti
