# Table 1, row "Learned pinhole": camera_mode pinhole_learned on the synthetic pinhole street, one learned
# pinhole K for the whole video (model.intrinsics: global; Gordon et al. 2019 predict it per frame, per_frame here).
# A plain run config (merged over configs/default.yaml). `python -m nrs_lite reproduce` sets `out`
# and `data.root` itself (results/pinhole/pinhole_learned/run and a data folder named after data.synthetic).
out: results/pinhole/pinhole_learned/run
data:
  root: data/synthetic/tables/pinhole_64x96_t160_v24_s0_pan8_nod3   # the folder reproduce derives from data.synthetic
  val_sequence: val             # the held-out drive, evaluated by the reproduction
  synthetic:
    camera: pinhole
    size: [64, 96]
    train_frames: 160
    val_frames: 24
    seed: 0
    pan_deg: 8.0         # the camera looks around (yaw +-8 deg, pitch +-3 deg): rotation makes the
    nod_deg: 3.0         # camera model observable (nrs_lite.synth.drive)
model:
  camera_mode: pinhole_learned
  intrinsics: global                  # one K (4 numbers) for the video, Abs Rel seeds 0-2: 0.255 / 0.247 / 0.278 (first
                                      # path) and 0.231 / 0.210 / 0.446 (second); with the per-frame head (per_frame) fy
                                      # fell to 10-11 px (true 48): 0.660 / 0.705 / 0.311 and 0.679 / 0.681 / 0.343
                                      # (docs/learning_the_ray_surface.md, "One learned pinhole camera for the video")
  depth_normalization: mean_inverse   # the loss warps with depth scaled to a mean inverse depth of 1: without
                                     # it RS-L's depth ran to max_depth in both seeds after the pose-order fix
                                     # (docs/learning_the_ray_surface.md, "The pinhole RS-L row's depth went to max_depth")
  depth_level_weight: 0.01            # a small anchor on each image's mean inverse depth (at 1/init_depth): the
  init_depth: 3.16                    # normalised loss cannot see the level, and PH-K's seed 2 saturated at max_depth
                                      # without it (docs, "A third pinhole seed"; the anchor: "Auto-masking at the start")
train:
  ray_lr_scale: 100.0                 # the 4 numbers at 100x lr: at 1x Adam moves each by at most ~lr per step,
                                      # 0.2 in 1000 steps, and fy's logit is 0.54 from the true 48 px
  steps: 1000
  checkpoint_every: 100
  progress: true
