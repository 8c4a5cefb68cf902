# Fast-ACVNet+ fine-tuned on KITTI 2012 + 2015 (all 394 training pairs) from its Scene Flow weights:
# 500 epochs, lr 1e-3 divided by 10 at epoch 300, KITTI crop rule, colour augmentation and the
# right-image rectangle with p=0.2. Set the start weights: --set init_checkpoint=sceneflow.ckpt
model: fast_acvnet_plus
max_disp: 192
batch_size: 20
num_workers: 8
seed: 1
init_checkpoint: null
train_data:
  - &kitti_data
    name: kitti2012
    root: data/kitti2012
    split: all
    crop: [256, 512]
    kitti_crop_rule: true
    photometric: true
    occlusion_p: 0.2
  - <<: *kitti_data
    name: kitti2015
    root: data/kitti2015
val_data:
  name: kitti2015
  root: data/kitti2015
  split: val
stages:
  - name: kitti
    epochs: 500
    lr: 0.001
    lr_milestones: [300]
    lr_gamma: 0.1
    loss_weights: [1.0, 0.3, 0.5, 0.3]
val_every_epochs: 10
keep_every_epochs: 50
log_every_steps: 10
out_dir: runs/fast_acvnet_plus_kitti
