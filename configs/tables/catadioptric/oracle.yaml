# OmniCam (catadioptric) table, row "Oracle (true catadioptric camera)": camera_mode oracle (the data's unified camera)
# on the synthetic catadioptric street, with the same networks, data and steps as the other rows: what odometry
# the true camera gives at this scale.
# A plain run config (merged over configs/default.yaml). `python -m nrs_lite reproduce` sets `out`
# and `data.root` itself (results/catadioptric/oracle/run and a data folder named after data.synthetic).
out: results/catadioptric/oracle/run
data:
  root: data/synthetic/tables/catadioptric_64x96_t160_v24_s0_pan8_nod3   # the folder reproduce derives from data.synthetic
  val_sequence: val             # the held-out drive, evaluated by the reproduction
  synthetic:
    camera: catadioptric
    size: [64, 96]
    train_frames: 160
    val_frames: 24
    seed: 0
    pan_deg: 8.0         # the camera looks around (yaw +-8 deg, pitch +-3 deg): rotation makes the
    nod_deg: 3.0         # camera model observable (nrs_lite.synth.drive)
model:
  camera_mode: oracle
train:
  steps: 1000
  checkpoint_every: 100
  progress: true
