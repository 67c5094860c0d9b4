# OmniCam (catadioptric) table, row "NRS, learned radial camera": camera_mode nrs_dummy with the
# experimental recipe of docs/learning_the_ray_surface.md (late update), NOT the paper's: one learned
# radially symmetric central camera (model.RadialRays, 18 numbers) instead of the per-frame ray
# decoder, its rays at 100x the learning rate, learned first through a 2-pitch ray kernel that ramps
# to the joint projection's 1 pitch over 30-50 % of training, at the paper's constant learning rate,
# as every row (until 2026-12-25 it alone took every lr x0.1 from 80 %;
# docs/learning_the_ray_surface.md, "One schedule in every row"). From 50 % on
# (schedules.mask_match_from) the mirror mask limits the matches instead of eq. 10's candidates: the
# camera has moved out to the rim by then, and the cut kernel no longer pulls the ring's edges in
# (three seeds, 2026-12-20: snippet ATE 0.036 / 0.040 / 0.057 against 0.042 / 0.044 / 0.072 without,
# rays 9.9 / 8.8 / 8.0 degrees median against 15.2 / 11.9 / 10.9; docs/learning_the_ray_surface.md).
# Until the blend (steps 0-250) the camera is the template, projected in closed form
# (model.ray_radial_projection: template_analytic): through eq. 10 one seed of five learned no depth
# (snippet ATE 0.924); so, five seeds 2026-12-24: 0.029 / 0.036 / 0.041 / 0.022 / 0.034, median 0.225x
# the pinhole, against 0.039 / 0.042 / 0.066 / 0.924 / 0.028 (0.278x) with the template through eq.
# 10. On a second machine (session 42) six seeds of six learned: 0.194x the pinhole (seed 5 alone:
# 0.18x). Those runs had the lr step; at the constant rate (2026-12-25, five seeds on each numerical
# path) 0.214x / 0.232x.
out: results/catadioptric/nrs_radial/run
data:
  root: data/synthetic/tables/catadioptric_64x96_t160_v24_s0_pan8_nod3   # the folder reproduce derives from data.synthetic
  val_sequence: val             # the held-out drive, evaluated by the reproduction
  synthetic:
    camera: catadioptric
    size: [64, 96]
    train_frames: 160
    val_frames: 24
    seed: 0
    pan_deg: 8.0
    nod_deg: 3.0
model:
  camera_mode: nrs_dummy
  ray_residual: radial
  ray_radial_projection: template_analytic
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
  mask_match_from: 0.5
