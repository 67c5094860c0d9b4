# The pinhole table of `python -m nrs_lite reproduce --table pinhole`.
# Table-level settings; each row's training config is configs/tables/pinhole/<row>.yaml (a plain run
# config: `python -m nrs_lite train --config configs/tables/pinhole/<row>.yaml` trains that row alone).
title: "Table 1 - near-pinhole camera: pinhole template vs learned ray surface"
paper_source: "Table 1 of the paper: KITTI Eigen split, NRS-ResNet, up to 80 m (Gordon et al. 2019 for the learned pinhole)"
columns: ["abs_rel", "sq_rel", "rmse", "a1", "abs_rel_z", "a1_z", "rays_mean_deg", "rays_median_deg", "ray_cv"]   # metrics shown in results/pinhole.md
# (every metric goes to the json); `_z`: the same pixels in z-depth, the kind of KITTI's ground truth (the paper's numbers)
rows:                  # in table order; paper: the paper's numbers for that row, or null
  - id: template_known
    label: "NRS PH-K (known-K template)"
    paper: {"abs_rel": 0.137, "sq_rel": 0.969, "rmse": 5.377, "a1": 0.821, "abs_rel_z": 0.137, "a1_z": 0.821}
    paper_row: "Table 1, NRS-ResNet PH-K"
  - id: nrs_known
    label: "NRS RS-K (known-K template + residual)"
    paper: {"abs_rel": 0.137, "sq_rel": 0.987, "rmse": 5.337, "a1": 0.83, "abs_rel_z": 0.137, "a1_z": 0.83}
    paper_row: "Table 1, NRS-ResNet RS-K"
  - id: nrs_dummy
    label: "NRS RS-L (dummy template + residual)"
    paper: {"abs_rel": 0.134, "sq_rel": 0.952, "rmse": 5.263, "a1": 0.832, "abs_rel_z": 0.134, "a1_z": 0.832}
    paper_row: "Table 1, NRS-ResNet RS-L"
  - id: nrs_radial
    label: "NRS RS-L, learned radial camera (experimental)"
    paper: {"abs_rel": 0.134, "sq_rel": 0.952, "rmse": 5.263, "a1": 0.832, "abs_rel_z": 0.134, "a1_z": 0.832}
    paper_row: "Table 1, NRS-ResNet RS-L (the paper's free ray surface; this row learns a radial one)"
  - id: pinhole_learned
    label: "Learned pinhole (one K for the video)"
    paper: {"abs_rel": 0.128, "sq_rel": 0.959, "rmse": 5.23, "a1": 0.845, "abs_rel_z": 0.128, "a1_z": 0.845}
    paper_row: "Table 1, Gordon et al. L (learned intrinsics)"
targets:               # what this table's rows are measured against (README), checked on the medians over seeds (reproduce.check_targets)
  - {label: "RS-L Abs Rel within 10 % of PH-K, range", metric: abs_rel, rows: [nrs_dummy, nrs_radial], over: template_known, at_most: 1.1}
  - {label: "the same in z-depth (KITTI's kind of ground truth; paper: 0.134 / 0.137 = 0.98x)", metric: abs_rel_z, rows: [nrs_dummy, nrs_radial], over: template_known, at_most: 1.1}
  - {label: "ray surface CV under 2.5 % (paper: KITTI)", metric: ray_cv, rows: [nrs_known, nrs_dummy], below: 2.5}
fast:                  # dotted overrides of every row's config under --fast (and NRS_FAST=1)
  train.steps: 400
  train.checkpoint_every: 100
  data.synthetic.train_frames: 60
  data.synthetic.val_frames: 16
real:                  # --data real: one config per row (configs/real/, prepared with data_scripts/kitti.py)
  template_known: configs/real/kitti_phk.yaml
  nrs_known: configs/real/kitti_rsk.yaml
  nrs_dummy: configs/real/kitti_rsl.yaml
