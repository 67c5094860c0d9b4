# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 06 · Reproducing the paper's tables (at CPU scale)
#
# **Learning goals**
# - know exactly what the paper's numbers measure: the Eigen depth metrics with per-image median
#   scaling (Tables 1 and 2), the 5-frame snippet ATE of SfMLearner (the OmniCam odometry result)
#   and the coefficient of variation of the ray surface (sec. 4.2.1);
# - run the reproduction (`python -m nrs_lite reproduce`): each row of a table is one training
#   config, trained on the synthetic street and evaluated on a held-out drive;
# - read our table beside the paper's and say what transfers (the *ordering* of the rows) and what
#   does not (the values: tiny networks, minutes of CPU, 64x96 pixels);
# - compare learned ray surfaces with the true ones, look at depth maps and at the trajectory of a
#   catadioptric camera.
#
# **Prerequisites:** notebooks 02 (ray surfaces), 04 (template + residual) and 05 (full training).
# **Time on a CPU laptop:** under a minute when `results/` already holds a reproduction
# (`make demo` writes the fisheye table in about 15 minutes; `python -m nrs_lite reproduce --fast
# --table catadioptric` the catadioptric one), else about 5 minutes: the notebook then trains a
# short version of the missing tables itself (5-10 minutes; 150 steps: too short to learn much). **Fast mode:** with
# `NRS_FAST=1` it trains every row for a handful of steps on tiny images in a temporary folder:
# the plumbing is real, the numbers are meaningless.

# %%
import json
import os
import shutil
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch
from IPython.display import Markdown, display

from nrs_lite import evaluate, metrics, reproduce

FAST = os.environ.get("NRS_FAST") == "1"
torch.manual_seed(0)

# %% [markdown]
# ## 1. What the numbers measure
#
# **Depth (Tables 1, 2).** Monocular self-supervision (eq. 4-6) recovers depth only up to an
# unknown global scale, so each predicted depth map is multiplied by
# $\mathrm{median}(D^*)/\mathrm{median}(\hat D)$ over the valid ground-truth pixels before the
# errors are computed (Zhou et al.; monodepth2's protocol). Then, with $r = \hat D / D^*$:
# Abs Rel $= \mathrm{mean}\,|\hat D - D^*|/D^*$, Sq Rel $= \mathrm{mean}\,(\hat D - D^*)^2/D^*$,
# RMSE, and $\delta_{1.25}$ = the fraction of pixels with $\max(r, 1/r) < 1.25$ — averaged per
# image. For a ray surface "depth" is the range along the ray (eq. 7); the evaluation says which
# kind it compared (`"kind"`).
#
# A deliberately naive version of Abs Rel for one image, next to the library:

# %%
rng = np.random.default_rng(0)
gt = rng.uniform(2.0, 40.0, size=(1, 1, 16, 24))
gt[..., :3, :] = 0.0  # no ground truth in the top rows (sky)
pred = 0.37 * gt * rng.uniform(0.8, 1.25, size=gt.shape) + 0.1  # wrong scale, some noise


def naive_abs_rel(pred, gt):
    ok = gt > 0
    p, g = pred[ok], gt[ok]
    p = p * np.median(g) / np.median(p)  # median scaling
    return np.mean(np.abs(p - g) / g)


lib = metrics.depth_metrics(pred, gt)
print(f"naive abs_rel {naive_abs_rel(pred, gt):.6f}   library {lib['abs_rel']:.6f}")
print(
    "without median scaling the scale error dominates:",
    round(metrics.depth_metrics(pred, gt, median_scaling=False)["abs_rel"], 3),
)
print({k: round(v, 3) for k, v in lib.items()})

# %% [markdown]
# The baseline every table also prints: a **constant depth** prediction, median-scaled. It knows
# nothing about the image but gets the scale right for free; a trained model has learned
# something only if it clearly beats it (this kit's criterion: Abs Rel at most 0.6x the baseline).

# %%
print("constant-depth baseline:", round(metrics.constant_depth_metrics(gt)["abs_rel"], 3))

# %% [markdown]
# **Odometry (OmniCam, KITTI Table 3).** The paper uses the "5-frame snippet ATE" of SfMLearner:
# cut the trajectory into 5-frame windows, express both windows in their first frame, scale the
# prediction by the least-squares factor $s = \sum g\cdot p / \sum p\cdot p$ and report
# $\sqrt{\sum_i \|g_i - s p_i\|^2} / 5$ (note: divided by N *outside* the root). A prediction
# that is right up to scale scores exactly zero:

# %%
t = np.linspace(0, 4, 5)
gt_xyz = np.stack([0.3 * t**1.5, 0 * t, 0.9 * t], 1)
print("exact up to scale:", metrics.snippet_ate(gt_xyz, 0.1 * gt_xyz + 3.0))
noisy = gt_xyz + rng.normal(scale=0.05, size=gt_xyz.shape)
print("noisy:", round(metrics.snippet_ate(gt_xyz, noisy), 4))

# %% [markdown]
# **Ray-surface stability.** The ray decoder predicts a surface per frame; for one camera it should
# hardly change. `metrics.ray_surface_cv` is, per pixel, $\|\mathrm{std}\| / \|\mathrm{mean}\|$ of
# the rays over the frames, averaged over pixels, in percent (the paper: below 2.5 % on KITTI).

# %% [markdown]
# ## 2. Run (or load) the reproduction
#
# Each table is `configs/tables/<table>.yaml` (the paper's numbers, the metrics to show) plus one
# training config per row in `configs/tables/<table>/`. `reproduce.run_table` renders the data on
# demand, trains every row (resuming interrupted ones, skipping finished ones) and evaluates the
# held-out drive. In fast mode we shrink everything to a few steps and write into a temporary
# folder; otherwise we load `results/` (what `make demo` and `python -m nrs_lite reproduce --fast`
# write) or, if it is empty, run a short version of the tables into `results/notebook/`.

# %%
if FAST:  # a few steps on tiny images, in a temporary folder
    _RESULTS_DIR = tempfile.TemporaryDirectory(prefix="nrs_tables_")  # removed when the kernel exits
    RESULTS = Path(_RESULTS_DIR.name)
    OVERRIDES = ["train.steps=2", "train.batch_size=2", "data.synthetic.size=[32,64]"]
    OVERRIDES += ["data.synthetic.train_frames=5", "data.synthetic.val_frames=6", "train.progress=false"]
    OVERRIDES += ["schedules.window.start=5", "schedules.window.end=5"]
    DATA = RESULTS / "data"
else:  # results/ of `make demo` if there, else a short run of our own (a few CPU minutes)
    RESULTS = reproduce.ROOT / "results"
    OVERRIDES = ["train.steps=150", "data.synthetic.train_frames=30", "data.synthetic.val_frames=10"]
    DATA = reproduce.ROOT / reproduce.DATA_DIR


def table(name):
    """results/<name>.json when a reproduction is there, else run a short one into results/notebook/."""
    path = RESULTS / f"{name}.json"
    if not FAST and path.is_file():
        return json.loads(path.read_text())
    out = RESULTS if FAST else RESULTS / "notebook"
    return reproduce.run_table(name, fast=True, overrides=OVERRIDES, results=out, data_dir=DATA, progress=not FAST)


fisheye = table("fisheye")
catadioptric = table("catadioptric")
print(
    fisheye["label"],
    "-",
    fisheye["profile"],
    "profile;",
    len(fisheye["rows"]),
    "rows;",
    f"{fisheye['wall_s'] / 60:.1f} min of training + evaluation",
)

# %% [markdown]
# ## 3. Our table beside the paper's
#
# `results/<table>.md` is written by the reproduction; here it is rendered. Each of our rows is
# followed by the paper's numbers for the same comparison (Multi-FOV for the fisheye table).
#
# Below the table come the targets this kit is measured against (`targets:` in
# `configs/tables/fisheye.yaml`), checked by `reproduce.check_targets` on the medians over seeds.
# They are checked here again from the config, so a table written before the targets were added
# shows them too. In fast mode they say nothing: 400 steps are not the full run they are about.

# %%
fisheye["targets"] = reproduce.check_targets(reproduce.load_table("fisheye")["targets"], fisheye["rows"])
display(Markdown(reproduce.render_markdown(fisheye, figures=False)))


# %%
def compare(summary, metric="abs_rel"):
    rows = summary["rows"]
    labels = [r["row"] for r in rows]
    ours = [r.get(metric) for r in rows]
    paper = [(r["paper"] or {}).get(metric) for r in rows]
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(7, 3))
    spread = [r.get(f"{metric}_std") or 0 for r in rows]  # `reproduce --seeds N`: std over the seeds
    ax.bar(x - 0.2, [v if v is not None else 0 for v in ours], 0.4, yerr=spread, label="ours (CPU, synthetic)")
    ax.bar(x + 0.2, [v if v is not None else 0 for v in paper], 0.4, label="paper")
    if metric == "abs_rel":
        ax.axhline(rows[0]["abs_rel_constant"], color="k", ls=":", label="constant depth (ours)")
    ax.set_xticks(x, [label.split(" (")[0] for label in labels], fontsize=8)
    ax.set_ylabel(reproduce.METRIC_NAMES.get(metric, metric))
    ax.legend(fontsize=8)
    ax.set_title(summary["title"], fontsize=9)
    plt.show()


compare(fisheye)

# %% [markdown]
# What to look for: on a fisheye camera the pinhole row is the worst (the paper: 0.441 vs 0.225
# Abs Rel) and NRS approaches the oracle, which knows the true camera. With few training steps
# (fast mode, or a short run) all rows sit near the constant-depth baseline — nothing has been
# learned yet, and the comparison means nothing.
#
# ## 4. Learned vs true ray surfaces
#
# `rays.npy` of each row is the learned surface (mean over the held-out frames). Colours encode the
# ray direction ((Q + 1) / 2 as RGB); the right column is the angle to the true ray. A pinhole ray
# field cannot bend beyond 90 degrees from the axis, so its error grows towards the fisheye's rim.

# %%
fig_dir = Path(fisheye.get("results_dir", RESULTS))  # where fisheye.json and its figures are
fig_path = fig_dir / "fisheye_rays.png"
plt.figure(figsize=(7, 8))
plt.imshow(plt.imread(fig_path))
plt.axis("off")
plt.show()
for r in fisheye["rows"]:
    print(
        f"{r['row']:<42} ray error {r['rays_mean_deg']:7.2f} deg (after a global rotation "
        f"{r['rays_aligned_mean_deg']:.2f}); ray CV {r['ray_cv']:.3f} %"
    )

# %% [markdown]
# Pick a row of the table to compare its rays with the true ones along the image's middle pixel
# row: the horizontal angle of each ray from the optical axis (a drop-down in the full notebook,
# every row in fast mode). The fisheye's rays reach beyond 90 degrees; a pinhole's never do.

# %%
row_dirs = {r["id"]: Path(fisheye["config"]["rows"][r["id"]]["out"]).parent for r in fisheye["rows"]}
val = Path(fisheye["config"]["data"]["root"]) / fisheye["config"]["data"]["val_sequence"]
true_rays = np.load(val / "rays.npy")


def show_row(row_id):
    q = np.load(row_dirs[row_id] / "rays.npy")
    mid = q.shape[1] // 2
    ang_true = np.degrees(np.arctan2(true_rays[0, mid], true_rays[2, mid]))
    ang_pred = np.degrees(np.arctan2(q[0, mid], q[2, mid]))
    plt.figure(figsize=(6, 2.5))
    plt.plot(ang_true, "k-", label="true")
    plt.plot(ang_pred, ".-", label=row_id)
    plt.xlabel("column u")
    plt.ylabel("horizontal ray angle (deg)")
    plt.legend(fontsize=8)
    plt.show()


if FAST:
    for rid in row_dirs:
        show_row(rid)
else:
    from ipywidgets import Dropdown, interact

    interact(show_row, row_id=Dropdown(options=list(row_dirs)))

# %% [markdown]
# ## 5. Depth maps
#
# The first held-out frame, its true range and each row's prediction (median-scaled to the truth,
# as the evaluation does).

# %%
plt.figure(figsize=(12, 2.4))
plt.imshow(plt.imread(fig_dir / "fisheye_depth.png"))
plt.axis("off")
plt.show()

# %% [markdown]
# ## 6. Odometry with a catadioptric camera
#
# The paper's most striking result: a pinhole model diverges on OmniCam's 360-degree mirror images
# (ATE 0.408), NRS learns usable odometry (0.035). Our catadioptric table measures the same 5-frame
# snippet ATE; the plot shows the held-out drive from above, each prediction chained from the
# frame-to-frame poses and Sim(3)-aligned to the truth. The table's last row, not in the paper, is
# the oracle: the true mirror camera with the same networks, data and steps. It is the floor a
# learned camera can hope for at this scale; what is left between it and zero is the pose network
# itself (`bench/diagnostics/ate_parts.py` splits a row's ATE into rotation, direction and length).

# %%
display(Markdown(reproduce.render_markdown(catadioptric, figures=False)))
plt.figure(figsize=(5, 5))
plt.imshow(plt.imread(Path(catadioptric.get("results_dir", RESULTS)) / "catadioptric_trajectory.png"))
plt.axis("off")
plt.show()

# %% [markdown]
# The row folders hold everything needed to dig further: `metrics.json` (all numbers and the
# config), `trajectory.npz`, `samples.npz`, `rays.npy` and the training run (`run/checkpoint.pt`,
# `run/losses.csv`). `python -m nrs_lite evaluate --checkpoint .../run/checkpoint.pt --data <seq>`
# evaluates a checkpoint on any sequence.

# %%
cat_dirs = {r["id"]: Path(catadioptric["config"]["rows"][r["id"]]["out"]).parent for r in catadioptric["rows"]}
traj = np.load(cat_dirs["nrs_dummy"] / "trajectory.npz")
stats = metrics.snippet_ate_stats(traj["gt_cam_to_world"], traj["pred_cam_to_world"])
print("NRS, recomputed from trajectory.npz:", {k: round(v, 4) for k, v in stats.items()})

# %% [markdown]
# The odometry analogue of the constant depth is SfMLearner's "Mean Odom." row: drive the held-out
# drive at its mean true step every frame (constant speed and turn). A pose network that learned
# the motion beats it; the table's header line gives it for every odometry table.

# %%
mean_odometry = metrics.mean_odometry_errors([traj["gt_cam_to_world"]]).mean()
print("mean odometry:", round(float(mean_odometry), 4), " NRS:", round(stats["snippet_ate_mean"], 4))

# %% [markdown]
# ## Summary
#
# - Depth is scored with the Eigen metrics after per-image median scaling; odometry with the
#   SfMLearner 5-frame snippet ATE (least-squares scale, no rotation alignment); ray surfaces by the
#   angle to the true rays and by their frame-to-frame coefficient of variation.
# - `python -m nrs_lite reproduce --table T` runs one training config per row, on synthetic data
#   rendered on demand, resumably, and writes `results/T.md` / `.json` with the paper beside us.
# - At CPU scale the *comparisons* are what can be reproduced: pinhole vs NRS on non-pinhole
#   cameras, NRS vs a known pinhole on a pinhole camera. Always check a row against the
#   constant-depth baseline before reading anything into it.
#
# ## Exercises
#
# 1. Using `samples.npz` of the fisheye NRS row, compute its depth metrics without median scaling.
#    Why is Abs Rel so much worse?

# %% tags=["solution"]
s = np.load(row_dirs["nrs_dummy"] / "samples.npz")
mask = s["valid"][:, None]
print(
    "median-scaled:",
    round(metrics.depth_metrics(s["pred_depth"][:, None], s["gt_depth"][:, None], crop=mask)["abs_rel"], 3),
)
print(
    "raw:",
    round(
        metrics.depth_metrics(s["pred_depth"][:, None], s["gt_depth"][:, None], crop=mask, median_scaling=False)[
            "abs_rel"
        ],
        3,
    ),
)
# The network's depth has an arbitrary scale (monocular self-supervision), so without scaling the
# error is dominated by that global factor, not by the shape of the depth map.

# %% [markdown]
# 2. Show that the snippet ATE of the catadioptric NRS row does not change when its predicted
#    trajectory is scaled by 10, but the un-aligned whole-trajectory error does.

# %% tags=["solution"]
pred10 = traj["pred_cam_to_world"].copy()
pred10[:, :3, 3] *= 10
print(metrics.snippet_ate_stats(traj["gt_cam_to_world"], pred10)["snippet_ate_mean"], stats["snippet_ate_mean"])
print(
    metrics.trajectory_ate(traj["gt_cam_to_world"], traj["pred_cam_to_world"], align="none")["rmse"],
    metrics.trajectory_ate(traj["gt_cam_to_world"], pred10, align="none")["rmse"],
)

# %% [markdown]
# 3. Evaluate the fisheye NRS checkpoint on the *training* drive instead of the held-out one with
#    `nrs_lite.evaluate.evaluate`. Is the gap between the two a sign of over-fitting?

# %% tags=["solution"]
cfg = fisheye["config"]["rows"]["nrs_dummy"]
train_seq = Path(cfg["data"]["root"]) / "train"
on_train = evaluate.evaluate(Path(cfg["out"]) / "checkpoint.pt", train_seq, progress=False)
held_out = next(r for r in fisheye["rows"] if r["id"] == "nrs_dummy")
print("train abs_rel", round(on_train["depth"]["abs_rel"], 3), " held-out abs_rel", round(held_out["abs_rel"], 3))
# A small gap is expected (same street, other buildings); a large one on a tiny training set
# means the depth network memorised the training drive.

# %% [markdown]
# In fast mode the temporary results folder (every row's checkpoint, ~1 GB) is removed here.

# %%
if FAST:
    shutil.rmtree(RESULTS, ignore_errors=True)
