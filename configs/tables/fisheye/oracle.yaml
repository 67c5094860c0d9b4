# Table 2, row "Oracle (true fisheye camera)": camera_mode oracle on the synthetic fisheye street.
# A plain run config (merged over configs/default.yaml). `python -m nrs_lite reproduce` sets `out`
# and `data.root` itself (results/fisheye/oracle/run and a data folder named after data.synthetic).
out: results/fisheye/oracle/run
data:
  root: data/synthetic/tables/fisheye_64x96_t160_v24_s0_pan8_nod3   # the folder reproduce derives from data.synthetic
  val_sequence: val             # the held-out drive, evaluated by the reproduction
  synthetic:
    camera: fisheye
    size: [64, 96]
    train_frames: 160
    val_frames: 24
    seed: 0
    pan_deg: 8.0         # the camera looks around (yaw +-8 deg, pitch +-3 deg): rotation makes the
    nod_deg: 3.0         # camera model observable (nrs_lite.synth.drive)
model:
  camera_mode: oracle
train:
  steps: 2000
  checkpoint_every: 100
  progress: true
