# The catadioptric table of `python -m nrs_lite reproduce --table catadioptric`.
# Table-level settings; each row's training config is configs/tables/catadioptric/<row>.yaml (a plain run
# config: `python -m nrs_lite train --config configs/tables/catadioptric/<row>.yaml` trains that row alone).
title: "OmniCam result - catadioptric camera: odometry with a pinhole model vs a neural ray surface"
paper_source: "Sec. 4.3 of the paper: OmniCam, ATE over 5-frame snippets, NRS-ResNet"
columns: ["snippet_ate_mean", "snippet_ate_std", "abs_rel", "a1", "rays_mean_deg", "rays_median_deg", "ray_cv"]   # metrics shown in results/catadioptric.md (every metric goes to the json)
rows:                  # in table order; paper: the paper's numbers for that row, or null
  - id: pinhole_dummy
    label: "Pinhole (dummy K)"
    paper: {"snippet_ate_mean": 0.408}
    paper_row: "Sec. 4.3, pinhole model on OmniCam"
  - id: nrs_dummy
    label: "NRS RS-L (dummy template + residual)"
    paper: {"snippet_ate_mean": 0.035}
    paper_row: "Sec. 4.3, NRS-ResNet on OmniCam"
  - id: nrs_radial
    label: "NRS, learned radial camera (experimental)"
    paper: {"snippet_ate_mean": 0.035}
    paper_row: "Sec. 4.3, NRS-ResNet on OmniCam (the paper's free ray surface; this row learns a radial one)"
  - id: oracle
    label: "Oracle (true catadioptric camera)"
    paper: null        # not in the paper: the true camera with the same networks, data and steps
targets:               # what this table's rows are measured against (README), checked on the medians over seeds (reproduce.check_targets)
  - {label: "snippet ATE at most 0.25x the pinhole (paper: 0.035 / 0.408 = 0.09x)", metric: snippet_ate_mean, rows: [nrs_dummy, nrs_radial], over: pinhole_dummy, at_most: 0.25}
  - {label: "ray surface CV under 2.5 % (paper: KITTI)", metric: ray_cv, rows: [nrs_dummy], below: 2.5}
fast:                  # dotted overrides of every row's config under --fast (and NRS_FAST=1)
  train.steps: 400
  train.checkpoint_every: 100
  data.synthetic.train_frames: 60
  data.synthetic.val_frames: 16
real:                  # --data real: one config per row (configs/real/, prepared with data_scripts/omnicam.py)
  pinhole_dummy: configs/real/omnicam_pinhole.yaml
  nrs_dummy: configs/real/omnicam_nrs.yaml
