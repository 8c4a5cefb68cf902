# The recipe of the weights bundled in acvstereo/weights/fast_acvnet.safetensors: fine-tuning on real
# scenes mixed with synthetic ones, warm-started from the committed weights (init_checkpoint: bundled),
# which came from the synthetic pre-training (attention-only stage, then complete; model card).
# Real data: ../shared/data/real_train (55 Middlebury / ETH3D / KITTI pairs, licences in the model
# card) minus the fixed validation scenes of each domain below; the demo's Motorcycle pair is
# monitored (val_data) and never trained on. History of the mix (model card): first-generation
# synthetic scenes (v1) for the first 1,800 fine-tuning steps, then v2 clutter (35 %); since the
# ninth session (v3 of the weights) 55 % real (now with 14 more ETH3D scenes and a KITTI frame),
# 20 % v2 clutter and 25 % v2 driving scenes (streets from a car camera, 320x1024 renders), in
# 256x512 crops (up from 256x384) to hold KITTI's wide disparity range. From step 3,000 (tenth
# session), with KITTI and Motorcycle flat for 1,500 steps at lr 6.25e-5: the one KITTI training frame
# gets its own 5 % of the mix (taken from the real 55 %; before, it was ~1 % of the samples), and the
# lr halves at steps 3,500, 4,000 and 4,500. From step ~3,400 the driving scenes' vehicles have
# see-through windows (see_through_p 0.8): on the KITTI 2015 frames most of the bad-2 pixels were car
# windows and roofs predicted at the background seen through the glass, where KITTI's ground truth
# is the car's surface.
# Steps 3,250-4,750 with both changes: KITTI 8.68 -> 8.37 % but Middlebury 12.85 -> 13.44 %, selection
# flat (best: step 3,250, exported). So the run continues from that best checkpoint with the KITTI
# frame's own entry undone (back to 55 % real), see-through windows kept (tenth session, stated
# before the restart): whether Middlebury holds tells which change cost it.
# Answer at step 3,750 (bad-2, Middlebury / ETH3D / KITTI): without the KITTI frame's entry 13.04 /
# 6.07 / 8.79, with it (the earlier segment) 13.12 / 6.32 / 8.43: Middlebury drifts up from 12.85
# either way, the entry is worth ~0.4 on KITTI. From step 3,750 (eleventh session, stated before the
# restart): the entry comes back, and the driving scenes' vehicles also mirror the sky and tree
# crowns (reflection_p 0.8: glass and paint show a mirror image at a smaller disparity than the car's,
# ground truth the car's). On the KITTI 2015 validation frame the parked car's windscreen, bonnet and
# roof mirror the trees above them and are matched at the mirror image's depth; 1,500 steps of
# see-through windows moved that frame only from 11.0 to 10.5 %. The lr stays 3.125e-5 and halves
# at steps 4,750 and 5,500 (epochs 19, 22), so this working period's export has had a decay.
# Result: worse everywhere, and more so with every validation (steps 4,000 / 4,250 / 4,500:
# Middlebury 13.24 / 13.52 / 14.22, KITTI 8.94 / 8.99 / 9.36, Motorcycle 10.30 / 10.53 / 10.69, the
# synthetic streets 16.9 / 18.1 / 18.9; ETH3D flat). And measured, the parked car's upper part is
# predicted ~3 px too far (23-24 px against 26-27.5), the depth of its inside, not of the mirror image.
# So from the best checkpoint (step 3,250; eleventh session, stated before the restart): no
# reflections; the see-through windows now show the vehicle's inside (seat backs, dashboard, far
# side) a few px behind the glass; the KITTI frame's entry kept; lr 6.25e-5 to 3,500, then 3.125e-5,
# halving at 4,750 and 5,500.
# Result (bad-2 at 3,500 / 3,750 / 4,000 / 4,250, Middlebury / ETH3D / KITTI): 12.96 / 6.20 / 8.60,
# 12.98 / 6.20 / 8.47, 13.00 / 6.08 / 8.45, 13.08 / 6.18 / 8.48; selection best at 4,000 (9.18,
# exported). Over v3 the selection fell steadily at lr 6.25e-5 (steps 1,250-3,250: 9.90 -> 9.24) and
# has been flat at 3.125e-5 and below in every arm since (9.18-9.33); no halving gave the usual drop.
# So from the best checkpoint (step 4,000; twelfth session, stated before the restart) the one change
# is the lr: back to 6.25e-5 until step 6,000 (epoch 24), the mix unchanged.
# Result (bad-2 at 4,250 / 4,500 / 4,750 / 5,000 / 5,250 / 5,500, Middlebury / ETH3D / KITTI):
# 13.07 / 6.20 / 8.47, 13.17 / 6.06 / 8.35, 13.05 / 5.94 / 8.31, 13.05 / 5.95 / 8.32, 12.97 / 6.06 /
# 8.33, 12.88 / 6.00 / 8.40; selection 9.25, 9.19, 9.10, 9.11, 9.12, 9.09 (best, exported): better than
# every validation at 3.125e-5, Motorcycle flat at 10.4.
# Thirteenth session: the run folder and its optimiser were lost with the machine (now 2 AVX2 cores
# of an AMD EPYC: fp32 + channels-last). So a fresh run warm-starts from the committed weights (that
# step 5,500, 10,950 steps in all) with a fresh Adam and moving average, the mix unchanged, at the lr
# the selection last fell with: 6.25e-5 after a 250-step warm-up (not the v3 start's 5e-4, which
# was for a new data mix), halving at step 6,000 of this run (epoch 24).
# Result (fp32 EMA, bad-2 at steps 250 / 500 / 750, Middlebury / ETH3D / KITTI / Motorcycle): 12.86 /
# 6.00 / 8.30 / 10.32, 12.86 / 6.98 / 8.65 / 10.28, 12.66 / 5.65 / 8.48 / 10.18; selection 9.05, 9.50,
# 8.93 (best, exported: 11,700 steps in all) against the committed weights' fp32 9.11.
# Fourteenth session (same machine, the run resumed at step 800): at step 1,000 12.72 / 6.20 / 8.27 /
# 10.25, selection 9.06: flat since step 250 (9.05, 9.50, 8.93, 9.06), as KITTI (8.3-8.7) and
# Motorcycle (10.2-10.5) have been for ~4,000 steps (model card curve). On the KITTI validation
# frames 84 % (2015) and 42 % (2012) of the bad-2 pixels are predicted too far; outside the cars'
# glass the largest group is thin foreground (bollards, a bicycle stand, sign posts, people: 1.4-1.9 %
# of the pixels, wrong at 54-75 %, 10-16 % of the bad ones). So from step 1,100 (stated before the
# restart) the one change: the driving scenes get street furniture on 80 % of their sidewalks
# (furniture_p 0.8: rows of bollards, railings, people; docs/synthetic.md); lr, mix and all else
# unchanged, the run continues from its last checkpoint (optimiser and moving average kept).
# Result (bad-2 at 1,250 / 1,500 / 1,750, Middlebury / ETH3D / KITTI / Motorcycle): 12.82 / 6.01 / 8.19 /
# 10.20, 12.76 / 6.17 / 8.17 / 10.25, 12.54 / 5.89 / 8.26 / 10.32; selection 9.00, 9.03, 8.90 (best,
# exported: 12,700 steps in all); the synthetic streets (no furniture in them) 16.1, 15.5, 14.9.
# Fifteenth session (same machine, resumed at step 1,800): at step 2,000 12.46 / 5.63 / 8.12 / 10.30,
# selection 8.74 (best), streets 14.5: Middlebury and ETH3D still fall slowly, KITTI has stayed at
# 8.1-8.3 through the furniture segment. The painted streets are clean and CG-like beside KITTI's
# frames, and the KITTI errors sit where real texture misleads (a tree trunk 15 px wide, 6 px in
# front of the hedge behind it, matched at the hedge along its whole width). So from step 2,000
# (stated before the restart) the one change: the driving scenes get photo textures (photo_p 0.5:
# every surface but the sky multiplied by the relative detail of a photograph, one of the left
# images of the training pairs, the validation scenes excluded; docs/synthetic.md); geometry, lr,
# mix and all else unchanged, the run continues from its step-2,000 checkpoint.
# Result (bad-2 at 2,250 / 2,500 / 2,750 / 3,000, Middlebury / ETH3D / KITTI / Motorcycle): 12.62 /
# 5.48 / 8.27 / 10.32, 12.60 / 5.33 / 8.45 / 10.33, 12.52 / 5.45 / 8.42 / 10.32, 12.65 / 5.50 / 8.44 /
# 10.27; selection 8.79, 8.79, 8.80, 8.86, the streets 14.7, 14.3, 14.2, 14.5: ETH3D better, KITTI
# worse by ~0.3 (on the KITTI 2012 frame, patches of the shaded verge matched too near; the KITTI 2015
# frame unchanged at 10.0), the selection worse. Exported: step 2,000 (12,950 steps in all). So from
# the best checkpoint (step 2,000; fifteenth session, stated before the restart): no photos, the
# furniture segment continues (lr, mix and all else as before the photos).
# Sixteenth session (same machine, resumed at step 2,000; from step 2,300 the trainer computes the
# wide 3x3 2D convolutions' weight gradients as matrix products, the same sums in another order):
# bad-2 at 2,250 / 2,500 / 2,750 / 3,000, Middlebury / ETH3D / KITTI / Motorcycle: 12.31 / 5.47 /
# 8.19 / 10.33, 12.14 / 5.56 / 8.30 / 10.22, 12.17 / 5.65 / 8.32 / 10.29, 12.16 / 5.60 / 8.23 / 10.25;
# selection 8.66 (best, exported: 13,200 steps in all), 8.67, 8.71, 8.66; the streets 14.1, 13.6,
# 13.3, 13.6. Without the photos the selection is lower at every step than with them (8.79-8.86):
# Middlebury falls, KITTI stays at 8.2-8.3. The run continues unchanged.
# Seventeenth session (same machine, the run at step 3,000): selection flat for four validations
# (8.66-8.71), KITTI at 8.1-8.3 for 3,000 steps. On Motorcycle the occluded pixels are the largest
# share of the bad-2 (4.6 of 10.3 points, 41 % of them wrong, mostly too near). So from step 3,000
# (stated before the restart) the one change: the released right-view occlusion augmentation on the
# two real entries (occlusion_p 0.5, the released Scene Flow value: a rectangle of the right image
# filled with its mean colour, so the network has to fill unmatched regions from context); the
# synthetic entries, lr and all else unchanged, optimiser and moving average kept.
# Stopped after 66 steps, undone: a defect in the data found meanwhile. The KITTI frames' ground
# truth is sparse (LiDAR, ~20 % of the pixels) and RandomScale kept a resampled pixel only where all
# its bilinear sources were known, so every scaled KITTI crop kept 27 % of its points, the dense
# patches (the cars' fitted models), and almost none of the scattered background: the one KITTI
# training frame is matched at 9.0 % bad-2, no better than the validation frames, and predicted too
# far at small disparities on both KITTI 2015 frames (-0.5 to -0.75 px at 0-20 px). Fixed
# (acvstereo.data.transforms.RandomScale: known points that no bilinear sample covers land on their
# nearest pixel; 0.191 of the pixels known before scaling, 0.14-0.23 after). So from step 3,000
# (stated before the restart) the one change is the fix; occlusion_p stays 0.
# Result (bad-2 at 3,250 / 3,500, Middlebury / ETH3D / KITTI / Motorcycle): 12.02 / 5.58 / 8.19 /
# 10.22, 12.14 / 5.65 / 8.21 / 10.23; selection 8.60 (best), 8.66: KITTI unchanged. Part of KITTI's
# bad-2 is its ground truth: on the KITTI 2015 frames it sits -0.3 to -0.5 px off its own images
# below 20 px of disparity, +0.2 px above 40 (scripts/ground_truth_offset.py), and the model's median
# errors have those signs and sizes. So from step 3,500 (stated before the restart), the run
# continuing from its last checkpoint, the one change is the occlusion augmentation stated above
# (occlusion_p 0.5 on the two real entries), for Motorcycle's occluded pixels.
# At step 3,750: 12.07 / 5.55 / 7.89 / 10.27, selection 8.50 (best, exported: 14,700 steps in all);
# KITTI 8.2 -> 7.9 (the KITTI 2012 frame 6.2 -> 5.7), Motorcycle unchanged. The run continues.
# Eighteenth session (same machine, resumed at step 3,750): at step 4,000 11.82 / 5.26 / 7.80 / 10.18,
# selection 8.29 (best): still falling in every real domain, so the occlusion segment continues.
# At 4,250 / 4,500: 11.67 / 5.20 / 7.78 / 10.07, 11.70 / 5.25 / 7.86 / 10.23; selection 8.22 (best),
# 8.27: flat after 1,000 steps (8.66 -> 8.22), Motorcycle still 10.1-10.3. There, 4.3 of its 10.3
# points lie around the two wheels and the bench, three quarters of them predicted too near: the
# background seen between the spokes and the slats is matched at the foreground's disparity. So from
# step 4,500 (stated before the restart; the run continuing from its last checkpoint, optimiser and
# moving average kept) the one change: the v2 clutter scenes get lattices (lattice_p 0.3: an object
# is a wheel with spokes or a grating of bars, what lies behind showing between them; ~12 % of their
# pixels are seen through a lattice; docs/synthetic.md); occlusion, lr, mix and all else unchanged.
# At 4,750 / 5,000: 11.70 / 5.27 / 7.95 / 10.22, 11.66 / 5.34 / 7.89 / 10.30; selection 8.31, 8.30;
# the synthetic streets 13.0, 12.7 (13.3-13.6 before). Exported: step 4,250 (selection 8.22, 15,200
# steps in all). The lattice segment continues (two validations are too few to judge it).
# Nineteenth session (same machine, resumed at step 5,000): at 5,250 11.69 / 5.23 / 7.75 / 10.41,
# selection 8.22 (the best, 8.217, not beaten): KITTI at its lowest, but Motorcycle, which the
# lattices were for, 10.22 / 10.30 / 10.41 over the segment. Since the thirteenth session the
# Middlebury-2001/2005/2006 training scenes (19 of the 41, 417-465 px wide) have been narrower than
# the 512-px crop at most drawn scales, so 70-96 % of their crops were padded with black (10-18 % of
# each crop). So from step 5,250 (stated before the restart; the run continuing from its last
# checkpoint, optimiser and moving average kept) the one change: the real entry scales such a
# sample up just enough to fill the crop (scale_fits_crop, RAFT-Stereo's rule) instead of padding
# it; lattices, occlusion, lr, mix and all else unchanged.
# At 5,500 / 5,750 / 6,000: 11.58 / 5.19 / 7.80 / 10.32, 11.82 / 5.11 / 7.94 / 10.29, 11.75 / 5.11 /
# 7.85 / 10.21; selection 8.19 (best, exported: 16,450 steps in all), 8.29, 8.24. The lr halves at
# step 6,000 as scheduled; the run continues.
# Twentieth session (same machine, resumed at step 6,000): at 6,250 11.69 / 5.14 / 7.78 / 10.33,
# selection 8.20. The model does not fit even its training data: the KITTI training frame is at
# 6.9 % bad-2 (its far band, 10-20 px, 14 %), Middlebury-2014 training scenes at 5-30 % (Piano 15.3,
# Jadeplant 30.3), half of their occluded pixels wrong, mostly too near; on Motorcycle the occluded
# pixels between objects are 7.9 % of the pixels and 54 % wrong (4.3 of its 10.3 points). The one
# lever that moved KITTI before is the KITTI frame's own entry (~0.4, tenth session). So from step
# 6,250 (stated before the restart; the run continuing from its last checkpoint, optimiser and
# moving average kept) the one change: that entry's share doubles to 10 % (taken from the real
# entry, 50 -> 45 %); lr (3.125e-5), lattices, occlusion, scale-to-fit and all else unchanged.
# At 6,500 / 6,750 / 7,000 / 7,250: 11.74 / 5.06 / 7.60 / 10.32, 11.73 / 5.10 / 7.41 / 10.23, 11.78 /
# 5.16 / 7.46 / 10.26, 11.77 / 5.22 / 7.38 / 10.17; selection 8.13, 8.08 (best, exported: 17,700 steps
# in all), 8.13, 8.13: KITTI 7.8 -> 7.4 (the KITTI 2012 frame 5.8 -> 5.2), the rest flat. The run
# continues in this segment.
# Twenty-first session: the run folder and its optimiser were lost with the machine again (2 AVX2
# EPYC cores, fp32 + channels-last). So a fresh run warm-starts from the committed weights (that step
# 6,750, 17,700 steps in all) with a fresh Adam and moving average, the mix unchanged (the KITTI
# frame at 10 %), at the lr the run had: 3.125e-5 after the 250-step warm-up (the thirteenth
# session's fresh start used 6.25e-5, the lr of the segment before it), halving at step 6,000.
# On this machine (an EPYC with AVX-512-BF16) amp: auto trains in bf16 autocast + channels-last
# (~2.05 s per step against ~4.5-6 in fp32 on the AVX2 EPYC before), and validates in it: the
# committed weights score 11.74 / 5.11 / 7.45 / 10.17 there (selection 8.10; fp32 8.08).
# At 250 / 500 / 750 / 1,000: 11.80 / 5.10 / 7.54 / 10.31, 11.69 / 5.84 / 7.47 / 10.14, 11.77 / 5.32 /
# 7.46 / 10.29, 12.20 / 5.71 / 7.33 / 10.30; selection 8.15, 8.33, 8.18, 8.41. Motorcycle, the one
# target left, has stayed at 10.1-10.4 for 10,000 steps; it is a Middlebury 2014 scene, and of the
# real entry's 41 training scenes the 7
# Middlebury 2014 ones, the largest and most detailed, get 7.7 % of the samples and are the ones the
# model fits worst (Piano 15.3 %, Jadeplant 30.3 % bad-2 on their own training images). So from step
# 1,000 (stated before the restart; the run continuing from its last checkpoint, optimiser and
# moving average kept) the one change: those 7 scenes get an entry of their own, 10 % of the mix
# (taken from the real entry, 45 -> 35 %; the same augmentation), as the KITTI frame's entry did
# for KITTI; lr, lattices, occlusion and all else unchanged.
# At 1,250 / 1,500 / 1,750 / 2,000 / 2,250: 12.03 / 5.57 / 7.26 / 10.21, 11.95 / 5.65 / 7.18 / 10.38,
# 11.90 / 5.33 / 7.23 / 10.39, 11.95 / 5.57 / 7.29 / 10.30, 11.88 / 5.72 / 7.28 / 10.38; selection
# 8.29, 8.26, 8.15, 8.27, 8.29 (step 1,500 in fp32: 11.89 / 5.56 / 7.16 / 10.37, 8.20): KITTI at its
# lowest, Middlebury and Motorcycle unmoved, ETH3D ~0.5 above the committed weights (on each of its
# scenes by 0.1-1.1 points). At 2,500 / 2,750 / 3,000: 11.96 / 5.64 / 7.20 / 10.37, 11.88 / 5.63 /
# 7.14 / 10.36, 11.92 / 5.49 / 7.25 / 10.44; selection 8.27, 8.22, 8.22. No export: nothing beat the committed weights' 8.08 (fp32). The run
# continues in this segment.
# Checkpoint selection, stated before the v3 run: best.ckpt has the lowest mean over the three real
# domains (Middlebury, ETH3D, KITTI) of bad-2 (thres2: % of pixels with ground truth off by > 2 px,
# per-image mean within a domain). The six-scene EPE it replaces was dominated by one ill-posed
# corner of one scene (eighth session's closing note).
# ema_decay: validation and best.ckpt use a moving average of the weights.
# amp: auto = bf16 autocast + channels-last where bf16 is native (AMX / CUDA), else fp32.
# Reproduce / continue:  scripts/train_bundled_weights.sh   (resumable: --resume auto)
model: fast_acvnet
max_disp: 192
batch_size: 4
seed: 2028
device: auto
amp: auto
grad_clip: 10.0
ema_decay: 0.998
num_workers: 1
init_checkpoint: bundled
train_data:
  - &real_scenes
    name: folder
    root: ../shared/data/real_train
    weight: 0.35
    scale: [0.8, 1.25]
    scale_fits_crop: true
    crop: [256, 512]
    pad_if_smaller: true
    vflip_p: 0.2
    camera_jitter: 1.0
    occlusion_p: 0.5
    options:
      exclude: [mb2001_barn2, mb2005_Moebius, mb2006_Lampshade1, mb2006_Wood2, mb2014Q_Playroom, mb2014Q_Recycle,
                eth3d_delivery_area_3l, eth3d_delivery_area_3s, eth3d_electro_1l, eth3d_electro_1s,
                eth3d_playground_3l, eth3d_playground_3s, kitti12_000000, kitti15_000001]
  # The Middlebury 2014 training scenes: the real entry's augmentation, their own share.
  - <<: *real_scenes
    weight: 0.10
    options:
      names: [mb2014Q_Adirondack, mb2014Q_Jadeplant, mb2014Q_Piano, mb2014Q_Pipes, mb2014Q_Playtable,
              mb2014Q_Shelves, mb2014Q_Vintage]
  - name: folder
    root: ../shared/data/real_train
    weight: 0.10
    scale: [0.8, 1.25]
    crop: [256, 512]
    pad_if_smaller: true
    camera_jitter: 1.0
    occlusion_p: 0.5
    options: {names: [kitti15_000000]}
  - name: synthetic
    weight: 0.2
    crop: [256, 512]
    camera_jitter: 0.5
    options: {n: 100000, size: [288, 544], max_disp: 128, seed: 0, generator: v2, lattice_p: 0.3}
  - name: synthetic
    weight: 0.25
    crop: [256, 512]
    camera_jitter: 0.5
    options: {n: 100000, size: [320, 1024], max_disp: 192, seed: 1, generator: v2, layout: driving,
              see_through_p: 0.8, furniture_p: 0.8}
select: {metric: thres2, labels: [middlebury, eth3d, kitti]}
val_data:
  - name: folder
    label: middlebury
    root: ../shared/data/real_train
    options: {names: [mb2001_barn2, mb2005_Moebius, mb2006_Lampshade1, mb2006_Wood2, mb2014Q_Playroom,
                      mb2014Q_Recycle]}
  - name: folder
    label: eth3d
    root: ../shared/data/real_train
    options: {names: [eth3d_delivery_area_3l, eth3d_delivery_area_3s, eth3d_electro_1l, eth3d_electro_1s,
                      eth3d_playground_3l, eth3d_playground_3s]}
  - name: folder
    label: kitti
    root: ../shared/data/real_train
    options: {names: [kitti12_000000, kitti15_000001]}
  - name: folder
    label: motorcycle
    root: runs/monitor/motorcycle
  - name: synthetic
    label: driving
    options: {n: 8, size: [320, 1024], max_disp: 192, seed: 999, generator: v2, layout: driving,
              photometric: false}
steps_per_epoch: 250
stages:
  - name: finetune
    epochs: 400
    # The v3 run (sessions 9-12) started at 5e-4 and halved after 750, 1,000 and 1,250 steps, then
    # moved between 6.25e-5 and 3.125e-5 (the history above). The thirteenth session's fresh start
    # from the committed weights: 6.25e-5, halving at step 6,000 (epoch 24); the twenty-first
    # session's: 3.125e-5, the same halving.
    lr: 0.00003125
    # A run that starts from the committed weights gets a fresh Adam: at full lr that cost 0.3 px
    # of real validation EPE over the first 250 steps (2026-12-17), hence the warm-up.
    warmup_steps: 250
    lr_milestones: [24]
    loss_weights: [1.0, 0.3, 0.5, 0.3]
val_every_epochs: 1
save_every_steps: 100
log_every_steps: 10
out_dir: runs/bundled_fast_acvnet
