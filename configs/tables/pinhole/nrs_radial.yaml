# Table 1 (pinhole camera), row "NRS, learned radial camera": camera_mode nrs_dummy with the
# experimental recipe of docs/learning_the_ray_surface.md (late update), NOT the paper's: one learned
# radially symmetric central camera (model.RadialRays, 18 numbers) instead of the per-frame ray
# decoder, its rays at 100x the learning rate, learned first through a 2-pitch ray kernel that ramps
# to the joint projection's 1 pitch over 30-50 % of training, at the paper's constant learning rate,
# as every row (until 2026-12-25 it alone took every lr x0.1 from 80 %;
# docs/learning_the_ray_surface.md, "One schedule in every row").
out: results/pinhole/nrs_radial/run
data:
  root: data/synthetic/tables/pinhole_64x96_t160_v24_s0_pan8_nod3   # the folder reproduce derives from data.synthetic
  val_sequence: val             # the held-out drive, evaluated by the reproduction
  synthetic:
    camera: pinhole
    size: [64, 96]
    train_frames: 160
    val_frames: 24
    seed: 0
    pan_deg: 8.0
    nod_deg: 3.0
model:
  camera_mode: nrs_dummy
  depth_normalization: mean_inverse   # the loss warps with depth scaled to a mean inverse depth of 1: without
                                     # it RS-L's depth ran to max_depth in both seeds after the pose-order fix
                                     # (docs/learning_the_ray_surface.md, "The pinhole RS-L row's depth went to max_depth")
  depth_level_weight: 0.01            # a small anchor on each image's mean inverse depth (at 1/init_depth): the
  init_depth: 3.16                    # normalised loss cannot see the level, and PH-K's seed 2 saturated at max_depth
                                      # without it (docs, "A third pinhole seed"; the anchor: "Auto-masking at the start")
  ray_residual: radial
train:
  steps: 1000
  checkpoint_every: 100
  progress: true
  ray_lr_scale: 100
schedules:
  lambda_r:
    start: 0.0
    end: 1.0
    begin_fraction: 0.25
    end_fraction: 0.3
  ray_temperature_pitches: {start: 2, end: 1, begin_fraction: 0.3, end_fraction: 0.5}
