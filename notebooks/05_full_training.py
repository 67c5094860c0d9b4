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
# # 05 · Full self-supervised training: depth, pose and ray surface together
#
# **Learning goals**
# - Run the whole NRS pipeline end to end (paper sec. 3-4): `DepthRayNet` predicts depth and a
#   residual ray surface, `PoseNet` the motion, the softmax projection (eq. 10) and the
#   photometric loss (eqs. 4-6) train all three from raw video, without calibration.
# - Watch the losses, the depth map and the ray surface change while it learns.
# - Evaluate the result on held-out frames against a median-scaled constant-depth baseline.
#
# **Prerequisites**: notebooks 01-04.
#
# **Time on a CPU laptop**: ~5 minutes (fast mode: < 1 minute).
#
# **Fast mode** (`NRS_FAST=1`): the config's `fast:` section applies (a 12-frame drive) and
# only 6 steps of batch 2 run: the plots update, but nothing is learned yet; run the notebook
# normally (300 steps) to see depth appear.
#
# This is exactly what `python -m nrs_lite train --config configs/fisheye_nrs_dummy.yaml` runs;
# the notebook only adds live plots through the trainer's `callback`.

# %%
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import torch
from IPython.display import display

import nrs_lite
from nrs_lite import evaluate
from nrs_lite.train import Trainer, load_config

FAST = os.environ.get("NRS_FAST") == "1"
ROOT = Path(nrs_lite.__file__).resolve().parent.parent
_RUN_DIR = tempfile.TemporaryDirectory(prefix="nrs_05_")  # removed, checkpoints and all, when the kernel exits
RUN = Path(_RUN_DIR.name)
torch.set_num_threads(max(1, min(4, os.cpu_count() or 1)))

overrides = {"out": str(RUN / "nrs_dummy"), "train.progress": False}
if FAST:
    overrides.update({"train.steps": 6, "train.batch_size": 2})
else:
    overrides["train.steps"] = 300
cfg = load_config(ROOT / "configs" / "fisheye_nrs_dummy.yaml", overrides, fast=FAST)
cfg["data"]["root"] = str(ROOT / cfg["data"]["root"])   # data lives in the repository's data/ folder
print("camera mode:", cfg["model"]["camera_mode"], "| steps:", cfg["train"]["steps"],
      "| data:", cfg["data"]["root"])

# %% [markdown]
# ## The trainer
#
# `Trainer(cfg)` generates the synthetic fisheye drive on first use (`nrs_lite.synth`), builds the
# `NRSModel` in the configured camera mode (`nrs_dummy` = the paper's RS-L: dummy pinhole template
# + learned residual) and the schedules (lambda_r, temperature, window, coarse association).
#
# The camera of this drive looks around while the car moves (`data.synthetic.pan_deg: 8`,
# `nod_deg: 3`: yaw +-8 deg, pitch +-3 deg). That is not decoration: under pure forward motion every
# point slides along its line through the focus of expansion by an amount set by its unknown depth,
# so *any* radial profile of the rays explains the video with a suitably distorted depth map.
# Rotational flow does not depend on depth, and it is what pins the camera model down. (Measured
# on the fast fisheye table: NRS abs rel 0.72 on a straight-looking drive, 0.43 with the look-around.)

# %%
trainer = Trainer(cfg)
model = trainer.model
print(model.mode, "| image", model.height, "x", model.width,
      "| parameters:", sum(p.numel() for p in model.parameters()) // 1000, "k")
print("schedules at step 0:", trainer.schedules.at(0))
print("schedules at the end:", trainer.schedules.at(cfg["train"]["steps"]))

# %% [markdown]
# ## Live plots
#
# The callback runs after every step; every few steps it redraws: the losses, the target image,
# the predicted inverse depth, the ray surface (x, y, z of each unit ray as red, green, blue) and
# its angle to the true fisheye rays. That angle is the trainer's `rays_median_deg` (also a column
# of `losses.csv`): the median over the batch, flips undone, against the data's `rays.npy`, which
# the synthetic world knows and training never sees.

# %%
EVERY = 3 if FAST else 25
fig, axes = plt.subplots(1, 5, figsize=(17, 2.8))
handle = display(fig, display_id=True)
ray_errors = []


def live(trainer, row, out):
    if row["step"] % EVERY and row["step"] != trainer.cfg["train"]["steps"]:
        return
    pred = out["pred"]
    rays = pred["rays"][:1].detach()
    ray_errors.append((row["step"], row["rays_median_deg"]))
    for a in axes:
        a.clear()
    steps = [r["step"] for r in trainer.history]
    axes[0].plot(steps, [r["photometric"] for r in trainer.history], label="photometric")
    axes[0].set_title(f"step {row['step']}, lambda_r {row['lambda_r']:.2f}")
    axes[0].legend()
    axes[1].imshow(out["batch"]["image"][0].permute(1, 2, 0))
    axes[1].set_title("target")
    axes[2].imshow(pred["inv_depth"][0][0, 0].detach(), cmap="magma")
    axes[2].set_title("inverse depth")
    axes[3].imshow((rays[0].permute(1, 2, 0) * 0.5 + 0.5).clamp(0, 1))
    axes[3].set_title("ray surface (xyz as rgb)")
    s, e = zip(*ray_errors)
    axes[4].plot(s, e, "o-")
    axes[4].set_title("median angle to true rays (deg)")
    for a in axes[1:4]:
        a.axis("off")
    fig.tight_layout()
    if handle is not None:  # None when run as a plain script
        handle.update(fig)


trainer.callback = live
history = trainer.train()
plt.close(fig)
print(f"trained {history[-1]['step']} steps: photometric loss {history[0]['photometric']:.4f} -> "
      f"{history[-1]['photometric']:.4f}")

# %% [markdown]
# ## Evaluation on held-out frames
#
# `nrs_lite.evaluate` loads the checkpoint with `nrs_lite.train.load_checkpoint`, predicts depth
# (range along the predicted rays) on the held-out drive (`val`, further down the street than any
# training frame), median-scales it per image and compares with the ground truth. The baseline is
# a constant depth, median-scaled the same way: a model that learned nothing scores about 1x.

# %%
result = evaluate.evaluate(RUN / "nrs_dummy" / "checkpoint.pt", Path(cfg["data"]["root"]) / "val", progress=False)
print(f"abs rel: model {result['depth']['abs_rel']:.3f}, constant depth {result['depth_constant']['abs_rel']:.3f}, "
      f"ratio {result['abs_rel_vs_constant']:.2f} (learning: <= 0.6)")
print("learned rays vs true rays:", {k: round(v, 1) for k, v in result.get("rays", {}).items()})

# %%
from nrs_lite.data import SequenceDataset  # noqa: E402
from nrs_lite.train import load_checkpoint  # noqa: E402

model, _ = load_checkpoint(RUN / "nrs_dummy" / "checkpoint.pt")
val = SequenceDataset(Path(cfg["data"]["root"]), sequences=["val"], context=(-1,))
item = val[len(val) // 2]
with torch.no_grad():
    pred = model.predict(item["image"][None])
gt = item["depth"][0]
fig, ax = plt.subplots(1, 3, figsize=(11, 2.8))
ax[0].imshow(item["image"].permute(1, 2, 0))
ax[0].set_title("held-out frame")
ax[1].imshow(torch.where(gt > 0, 1 / gt.clamp(min=1e-3), torch.nan), cmap="magma")
ax[1].set_title("true inverse range")
ax[2].imshow(torch.where(item["valid"][0], 1 / pred["depth"][0, 0], torch.nan), cmap="magma")
ax[2].set_title("predicted inverse range")
for a in ax:
    a.axis("off")
plt.tight_layout()

# %% [markdown]
# ## Summary
#
# - One `Trainer` step is the whole data flow of the paper: depth + residual rays from one
#   network, pose from another, `P = D Q` (eq. 7), softmax projection into the contexts (eq. 10),
#   warping (eq. 1), SSIM + L1 with the minimum over contexts and auto-masking (eq. 5), and
#   edge-aware smoothness (eq. 6), summed as eq. 4.
# - The schedules ramp the residual in and sharpen the projection over training.
# - Depth is judged on held-out frames against a constant-depth baseline; the rays against the
#   true fisheye rays (they are only constrained up to what the photometric loss can see, so do
#   not expect them to match everywhere).
# - `python -m nrs_lite train --config configs/fisheye_<mode>.yaml` runs the same with any
#   camera mode; `--resume` continues an interrupted run exactly.
#
# ## Exercises
#
# 1. Train the pinhole baseline with dummy intrinsics (`model.camera_mode=pinhole_dummy`) for the
#    same number of steps and compare its held-out abs rel with the NRS model's.
# 2. Stop a run after a few steps (`train.stop_after`), resume it and check that the losses are
#    those of an uninterrupted run.

# %% tags=["solution"]
cfg_ph = load_config(ROOT / "configs" / "fisheye_pinhole_dummy.yaml",
                     {"out": str(RUN / "pinhole_dummy"), "train.progress": False,
                      "train.steps": cfg["train"]["steps"], "train.batch_size": cfg["train"]["batch_size"]},
                     fast=FAST)
cfg_ph["data"]["root"] = cfg["data"]["root"]
Trainer(cfg_ph).train()
res_ph = evaluate.evaluate(RUN / "pinhole_dummy" / "checkpoint.pt", Path(cfg["data"]["root"]) / "val", progress=False)
print(f"abs rel: pinhole (dummy K) {res_ph['depth']['abs_rel']:.3f}, NRS {result['depth']['abs_rel']:.3f}, "
      f"constant {res_ph['depth_constant']['abs_rel']:.3f}")

# %% tags=["solution"]
CONFIG = ROOT / "configs" / "fisheye_nrs_dummy.yaml"
small = {"train.progress": False, "train.steps": 3, "train.batch_size": 2, "train.log_every": 1,
         "train.checkpoint_every": 100, "data.root": cfg["data"]["root"]}
a = Trainer(load_config(CONFIG, dict(small, out=str(RUN / "full")), fast=FAST)).train()
Trainer(load_config(CONFIG, dict(small, out=str(RUN / "resume"), **{"train.stop_after": 1}), fast=FAST)).train()
b = Trainer(load_config(CONFIG, dict(small, out=str(RUN / "resume")), fast=FAST), resume=True).train()
print("uninterrupted:    ", [round(r["loss"], 6) for r in a])
print("stopped + resumed:", [round(r["loss"], 6) for r in b])
assert [r["loss"] for r in a] == [r["loss"] for r in b]
