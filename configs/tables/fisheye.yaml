# The fisheye table of `python -m nrs_lite reproduce --table fisheye`.
# Table-level settings; each row's training config is configs/tables/fisheye/<row>.yaml (a plain run
# config: `python -m nrs_lite train --config configs/tables/fisheye/<row>.yaml` trains that row alone).
title: "Table 2 - fisheye camera: pinhole model vs neural ray surface"
paper_source: "Table 2 of the paper: Multi-FOV fisheye sequence, NRS-ResNet, up to 80 m"
columns: ["abs_rel", "sq_rel", "rmse", "a1", "rays_mean_deg", "rays_median_deg", "ray_cv", "snippet_ate_mean"]   # metrics shown in results/fisheye.md (every metric goes to the json)
rows:                  # in table order; paper: the paper's numbers for that row, or null
  - id: pinhole_dummy
    label: "Pinhole (dummy K)"
    paper: {"abs_rel": 0.441, "sq_rel": 4.211, "rmse": 7.352, "a1": 0.336}
    paper_row: "Table 2, Pinhole"
  - id: nrs_dummy
    label: "NRS RS-L (dummy template + residual)"
    paper: {"abs_rel": 0.225, "sq_rel": 1.165, "rmse": 4.848, "a1": 0.593}
    paper_row: "Table 2, NRS-ResNet"
  - id: nrs_radial
    label: "NRS, learned radial camera (experimental)"
    paper: {"abs_rel": 0.225, "sq_rel": 1.165, "rmse": 4.848, "a1": 0.593}
    paper_row: "Table 2, NRS-ResNet (the paper's free ray surface; this row learns a radial one)"
    fast:              # this row's own --fast overrides, after the table's: its 2000-step config keeps the blend
                       # and ray kernel at the 1000-step recipe's steps (250-300, 300-500); the 400 fast steps keep
                       # them at that recipe's fractions (steps 100-120, 120-200)
      schedules.lambda_r.begin_fraction: 0.25
      schedules.lambda_r.end_fraction: 0.3
      schedules.ray_temperature_pitches.begin_fraction: 0.3
      schedules.ray_temperature_pitches.end_fraction: 0.5
  - id: oracle
    label: "Oracle (true fisheye camera)"
    paper: null
targets:               # what this table's rows are measured against (README), checked on the medians over seeds (reproduce.check_targets)
  - {label: "Abs Rel at most 0.5x the dummy pinhole (paper: 0.225 / 0.441 = 0.51x)", metric: abs_rel, rows: [nrs_dummy, nrs_radial], over: pinhole_dummy, at_most: 0.5}
  - {label: "Abs Rel within 1.15x of the oracle", metric: abs_rel, rows: [nrs_dummy, nrs_radial], over: oracle, at_most: 1.15}
  - {label: "rays: median angular error at most 2 deg", metric: rays_median_deg, rows: [nrs_dummy, nrs_radial], at_most: 2.0}
  - {label: "ray surface CV under 2.5 % (paper: KITTI)", metric: ray_cv, rows: [nrs_dummy], below: 2.5}
fast:                  # dotted overrides of every row's config under --fast (and NRS_FAST=1)
  train.steps: 400
  train.checkpoint_every: 100
  data.synthetic.train_frames: 60
  data.synthetic.val_frames: 16
  train.automask_from: 40  # 40 steps without auto-masking first: in 400 steps on 60 frames the oracle's and the
                           # decoder's translations otherwise trained reversed (2026-12-17: oracle Abs Rel 1.058 -> 0.322
                           # with 20); 40, not 20, since 2026-12-21: seeds 0-2, medians pinhole 0.506 vs 1.296 (its depth
                           # ran to max_depth in 1 seed of 3 vs 2), decoder 0.447 vs 0.483, oracle 0.241 vs 0.339, radial
                           # 0.401 vs 0.374 (docs/learning_the_ray_surface.md)
real:                  # --data real: one config per row (configs/real/, prepared with data_scripts/multifov.py)
  pinhole_dummy: configs/real/multifov_pinhole.yaml
  nrs_dummy: configs/real/multifov_nrs.yaml
