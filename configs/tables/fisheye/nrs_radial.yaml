# Fisheye table (Table 2 analogue), row "NRS, learned radial camera": camera_mode nrs_dummy with the
# experimental recipe of docs/learning_the_ray_surface.md (late update), NOT the paper's: one learned
# radially symmetric central camera (model.RadialRays, 18 numbers) instead of the per-frame ray
# decoder, its rays at 100x the learning rate, blended in over steps 250-300, learned first through a
# 2-pitch ray kernel that ramps to the joint projection's 1 pitch over steps 300-500, at the paper's
# constant learning rate, as every row (until 2026-12-25 it alone took every lr x0.1 from 80 %;
# docs/learning_the_ray_surface.md, "One schedule in every row"). 2000 steps since 2026-12-21 (session
# 26): the blend and the ray kernel stay at the steps of the 1000-step recipe (scaled with the steps,
# the blend at 500-600 let the camera run away: 8.5-9.5 deg). Its --fast profile is in
# configs/tables/fisheye.yaml (the row's own `fast:`).
out: results/fisheye/nrs_radial/run
data:
  root: data/synthetic/tables/fisheye_64x96_t160_v24_s0_pan8_nod3   # the folder reproduce derives from data.synthetic
  val_sequence: val             # the held-out drive, evaluated by the reproduction
  synthetic:
    camera: fisheye
    size: [64, 96]
    train_frames: 160
    val_frames: 24
    seed: 0
    pan_deg: 8.0
    nod_deg: 3.0
model:
  camera_mode: nrs_dummy
  ray_residual: radial
train:
  steps: 2000
  checkpoint_every: 100
  progress: true
  ray_lr_scale: 100
schedules:
  lambda_r:
    start: 0.0
    end: 1.0
    begin_fraction: 0.125   # steps 250-300 of 2000
    end_fraction: 0.15
  ray_temperature_pitches: {start: 2, end: 1, begin_fraction: 0.15, end_fraction: 0.25}   # steps 300-500
