# Fast synthetic fisheye run, camera mode nrs_dummy:
#   RS-L: dummy pinhole template + learned residual ray surface (the paper's NRS).
# 64x96 images of a 190 deg Kannala-Brandt fisheye driving through nrs_lite.synth's street,
# generated on first use (100 training frames + a 24-frame held-out drive further down the street).
#   python -m nrs_lite train --config configs/fisheye_nrs_dummy.yaml
#   python -m nrs_lite evaluate --checkpoint runs/fisheye_nrs_dummy/checkpoint.pt \
#       --data data/synthetic/fisheye_64x96/val --out runs/fisheye_nrs_dummy/metrics.json
# Every other key: configs/default.yaml.
out: runs/fisheye_nrs_dummy
data:
  root: data/synthetic/fisheye_64x96
  val_sequence: val
  synthetic:
    camera: fisheye
    size: [64, 96]
    train_frames: 100
    val_frames: 24
    val_start: 300.0
    seed: 0
    pan_deg: 8.0         # the camera looks around (yaw +-8 deg, pitch +-3 deg): rotation makes the
    nod_deg: 3.0         # camera model observable (nrs_lite.synth.drive)
model:
  camera_mode: nrs_dummy
train:
  steps: 600
  checkpoint_every: 100
fast:
  train.steps: 10
  train.checkpoint_every: 5
  data.synthetic.train_frames: 12
  data.synthetic.val_frames: 6
  data.root: data/synthetic/fisheye_64x96_fast
