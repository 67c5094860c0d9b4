# Table 1, row "NRS RS-K (known-K template + residual)": camera_mode nrs_known on the synthetic pinhole street.
# A plain run config (merged over configs/default.yaml). `python -m nrs_lite reproduce` sets `out`
# and `data.root` itself (results/pinhole/nrs_known/run and a data folder named after data.synthetic).
out: results/pinhole/nrs_known/run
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
  camera_mode: nrs_known
  depth_normalization: mean_inverse   # the loss warps with depth scaled to a mean inverse depth of 1: without
                                     # it RS-L's depth ran to max_depth in both seeds after the pose-order fix
                                     # (docs/learning_the_ray_surface.md, "The pinhole RS-L row's depth went to max_depth")
  depth_level_weight: 0.01            # a small anchor on each image's mean inverse depth (at 1/init_depth): the
  init_depth: 3.16                    # normalised loss cannot see the level, and PH-K's seed 2 saturated at max_depth
                                      # without it (docs, "A third pinhole seed"; the anchor: "Auto-masking at the start")
train:
  steps: 1000
  checkpoint_every: 100
  progress: true
schedules:
  lambda_r:              # the residual blended in over steps 250-300 of the 1000, as in RS-L (nrs_dummy.yaml says why)
    begin_fraction: 0.25
    end_fraction: 0.3
