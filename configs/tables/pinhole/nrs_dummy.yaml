# Table 1, row "NRS RS-L (dummy template + residual)": camera_mode nrs_dummy on the synthetic pinhole street.
# A plain run config (merged over configs/default.yaml). `python -m nrs_lite reproduce` sets `out`
# and `data.root` itself (results/pinhole/nrs_dummy/run and a data folder named after data.synthetic).
out: results/pinhole/nrs_dummy/run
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
  camera_mode: nrs_dummy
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
  lambda_r:              # the residual blended in over steps 250-300 of the 1000, once depth and poses have trained
    begin_fraction: 0.25 # under the template alone (the radial row's timing), not over the first half (the paper's
    end_fraction: 0.3    # 10 of 20 epochs): at 1000 steps that ramp starts the residual on untrained networks. With
                         # it RS-K failed in 2 seeds of 5 and RS-L in 1 of 5; blended in late no seed fails (RS-L:
                         # five seeds on each of two machines, RS-K: five on one). docs/learning_the_ray_surface.md,
                         # "The pinhole table's residual rows blended in late". Other tables keep the paper's ramp.
