# The dashcam table of `python -m nrs_lite reproduce --table dashcam`.
# Table-level settings; each row's training config is configs/tables/dashcam/<row>.yaml (a plain run
# config: `python -m nrs_lite train --config configs/tables/dashcam/<row>.yaml` trains that row alone).
title: "DashCam (fisheye behind a curved windshield): pinhole model vs neural ray surface"
paper_source: "Supplementary material of the paper (internal DashCam data): qualitative only, no numbers"
columns: ["abs_rel", "sq_rel", "rmse", "a1", "abs_rel_z", "snippet_ate_mean", "rays_mean_deg", "rays_median_deg", "ray_cv"]   # metrics shown in results/dashcam.md (every metric goes to the json)
rows:                  # in table order; paper: the paper's numbers for that row, or null
  - id: pinhole_dummy
    label: "Pinhole (dummy K)"
    paper: null
  - id: nrs_dummy
    label: "NRS RS-L (dummy template + residual)"
    paper: null
targets:               # what this table's rows are measured against (README), checked on the medians over seeds (reproduce.check_targets)
  - {label: "ray surface CV under 2.5 % (paper: KITTI)", metric: ray_cv, rows: [nrs_dummy], below: 2.5}
fast:                  # dotted overrides of every row's config under --fast (and NRS_FAST=1)
  train.steps: 400
  train.checkpoint_every: 100
  data.synthetic.train_frames: 60
  data.synthetic.val_frames: 16
real: null             # no public data of this kind in the kit
