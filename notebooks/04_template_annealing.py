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
# # 04 · Learning a ray surface: template + annealed residual
#
# **Learning goals**
# - See why the paper learns a *residual* on top of a pinhole template, `Q = normalize(Q0 + lambda_r Qr)`
#   (sec. 4.3), instead of a ray surface from scratch.
# - Read the two schedules that make it work: `lambda_r` ramping 0 -> 1 and the softmax temperature
#   annealing (eq. 10), as `nrs_lite.schedules` implements them.
# - Watch learned rays converge to the true rays of a 190 deg fisheye (angular error vs step) using
#   nothing but the photometric loss (eq. 5).
#
# **Prerequisites**: notebooks 01-03 (warping, ray surfaces, softmax projection).
#
# **Time on a CPU laptop**: ~3 minutes (fast mode: < 1 minute).
#
# **Fast mode** (`NRS_FAST=1`, used by the tests): smaller images, fewer steps, fixed values
# instead of sliders; the curves are shorter but tell the same story.
#
# To isolate the ray surface we *give* the learner the true depth and the true poses of a short
# synthetic drive: only the rays are unknown. Every step unprojects the target with the current
# rays (`P = D Q`, eq. 7), moves the points into the context frames, projects them with the
# softmax onto the *same* rays (eq. 10), warps the contexts and measures the photometric error.

# %%
import os

import matplotlib.pyplot as plt
import torch
import torch.nn.functional as F

from nrs_lite import cameras, losses, metrics, poses, projection, synth, warp, zoo
from nrs_lite.schedules import LinearRamp, make_temperature

FAST = os.environ.get("NRS_FAST") == "1"
torch.manual_seed(0)
H, W = (32, 48) if FAST else (48, 72)
STEPS = 60 if FAST else 240
GRID = 8          # the residual lives on an (H/8 x W/8) grid, bilinearly upsampled: a smooth field
LR = 0.05
WINDOW = 11       # k x k softmax search window (sec. 4.4), in pixels
GAP = 2           # contexts are frames t-2 and t+2: more parallax, a stronger signal for the rays
print(f"{H}x{W}, {STEPS} steps, fast={FAST}")

# %% [markdown]
# ## The data: a short fisheye drive with its ground truth
#
# `zoo.make_camera("fisheye", ...)` is a Kannala-Brandt fisheye with a 190 deg field of view;
# `zoo.capture` renders the synthetic street through it and returns images, range (depth along
# each ray) and the camera poses.

# %%
scene = synth.urban_canyon(seed=0)
camera = zoo.make_camera("fisheye", H, W)
rig = synth.drive(scene, 10, start=30.0)
frames = zoo.capture(scene, camera, rig)
images, ranges = frames["image"].float(), frames["range"].float()
cam_to_world = frames["cam_to_world"]
seen = frames["valid"]
mask = camera.valid_mask()                 # the fisheye's image circle
q_true = camera.rays().float()
n_frames = images.shape[0]

fig, ax = plt.subplots(1, 3, figsize=(10, 2.6))
ax[0].imshow(images[4].permute(1, 2, 0))
ax[0].set_title("frame 4")
ax[1].imshow(ranges[4, 0], cmap="magma_r")
ax[1].set_title("true range (m)")
ax[2].imshow(q_true[0].permute(1, 2, 0) * 0.5 + 0.5)
ax[2].set_title("true rays (xyz as rgb)")
for a in ax:
    a.axis("off")
plt.tight_layout()

# %% [markdown]
# ## The template and the schedules
#
# The template is the paper's *dummy* pinhole, `f = (W/2, H/2)`, `c = (W/2, H/2)`: no calibration
# knowledge at all. Its field of view is only 90 deg, so it is far from the fisheye's rays.
#
# Two schedules (both pure functions of the step, see `nrs_lite.schedules`):
# - `lambda_r` ramps the residual in from 0 to 1 over the first half of training (the paper:
#   epochs 0-10 of 20). In a 1000-step CPU run that starts the residual before depth and pose have
#   learned anything, so the kit's pinhole table blends it in over steps 250-300 instead
#   (`begin_fraction=0.25, end_fraction=0.3`: no seed failed in fifteen runs on two machines, where
#   the ramp failed RS-K in 2 seeds of 5 and RS-L in 1 of 5);
# - the temperature of the softmax projection anneals geometrically. We state it as an angular
#   width in units of the template's *angular pitch* (the angle between neighbouring rays):
#   a cosine softmax with temperature T is a Gaussian kernel of width sqrt(T) radians, so
#   2 pitches (soft, wide gradients) -> 0.3 pitches (almost an argmax).

# %%
q0 = cameras.Pinhole(W / 2, H / 2, W / 2, H / 2, H, W).rays()
pitch = float(projection.angular_pitch(q0))
print("template vs true rays:", {k: round(v, 1) for k, v in metrics.ray_angular_error(q0, q_true, mask=mask).items()})
print(f"template angular pitch: {pitch * 180 / torch.pi:.2f} deg")

lambda_r = LinearRamp(STEPS, start=0.0, end=1.0, begin_fraction=0.0, end_fraction=0.5)
temperature = make_temperature(STEPS, {"start_pitches": 2.0, "end_pitches": 0.3, "fraction": 0.5}, pitch)
steps = list(range(STEPS + 1))
fig, ax = plt.subplots(1, 2, figsize=(9, 2.6))
ax[0].plot(steps, [lambda_r(s) for s in steps])
ax[0].set_title("lambda_r")
ax[1].semilogy(steps, [temperature(s) for s in steps])
ax[1].set_title("temperature (width = sqrt(T) rad)")
for a in ax:
    a.set_xlabel("step")
plt.tight_layout()

# %% [markdown]
# ## One learner, two initialisations
#
# `learn(init)` optimises a residual grid with Adam. With `init="template"` the rays are
# `normalize(Q0 + lambda_r * up(G))` with `G = 0` at the start (so training starts exactly at the
# template). With `init="random"` the rays are `normalize(up(G))` with `G` random: a ray surface
# learned from scratch, as without the paper's template.

# %%
def rays_of(grid, step, init, template, ramp):
    r = F.interpolate(grid, size=(H, W), mode="bilinear", align_corners=True)
    if init == "template":
        return F.normalize(template + ramp(step) * r, dim=1)
    return F.normalize(r, dim=1)


def photometric_step(q, t, step, temp):
    """Loss of target frame t given rays q (true depth and poses), eq. 5 with min over contexts."""
    points = ranges[t:t + 1] * q                                   # eq. 7 with the true range
    synths, masks = [], []
    for c in (t - GAP, t + GAP):
        T = (torch.linalg.inv(cam_to_world[c]) @ cam_to_world[t]).float()[None]   # T_ctx_from_tgt
        uv, ok = projection.softmax_project(poses.transform_points(T, points), q, temp(step),
                                            window=WINDOW, ray_mask=mask, return_valid=True)
        synth_img, m = warp.warp(images[c:c + 1], uv, ok)
        synths.append(synth_img)
        masks.append(m)
    return losses.reprojection_loss(images[t:t + 1], synths, masks, target_mask=seen[t:t + 1] & mask,
                                    automask=False)["loss"]


def learn(init, seed=0, template=None, temp=None, ramp=None):
    """Learn the rays; template / temp / ramp default to q0, temperature and lambda_r above."""
    template = q0 if template is None else template
    temp = temperature if temp is None else temp
    ramp = lambda_r if ramp is None else ramp
    g = torch.Generator().manual_seed(seed)
    shape = (1, 3, H // GRID, W // GRID)
    grid = torch.zeros(shape) if init == "template" else torch.randn(shape, generator=g)
    grid.requires_grad_(True)
    opt = torch.optim.Adam([grid], lr=LR)
    history = []
    for step in range(STEPS):
        t = int(torch.randint(GAP, n_frames - GAP, (), generator=g))
        q = rays_of(grid, step, init, template, ramp)
        loss = photometric_step(q, t, step, temp)
        opt.zero_grad()
        loss.backward()
        opt.step()
        err = metrics.ray_angular_error(q.detach(), q_true, mask=mask)["mean_deg"]
        history.append((step, float(loss.detach()), err))
    return rays_of(grid.detach(), STEPS, init, template, ramp), history


q_template, hist_template = learn("template")
q_random, hist_random = learn("random")
print(f"template + residual: {hist_template[0][2]:.1f} -> {hist_template[-1][2]:.1f} deg mean angular error")
print(f"random init:         {hist_random[0][2]:.1f} -> {hist_random[-1][2]:.1f} deg")

# %%
fig, ax = plt.subplots(1, 2, figsize=(10, 3))
for hist, name in ((hist_template, "template + annealed residual"), (hist_random, "random init")):
    s, loss, err = zip(*hist)
    ax[0].plot(s, err, label=name)
    ax[1].plot(s, loss, label=name)
ax[0].set_ylabel("mean angle to true rays (deg)")
ax[1].set_ylabel("photometric loss")
for a in ax:
    a.set_xlabel("step")
    a.legend()
plt.tight_layout()

# %% [markdown]
# The template run moves steadily towards the true rays: the photometric loss only sees
# *consistency* between unprojection and projection, yet with true depth and motion that is enough
# to bend the pinhole's 90 deg field of view outwards. The random start has no such luck: its
# association is meaningless from the first step, the gradients are noise and the error stays
# near 90 deg. The learned field does not reach the true rays in this budget: the per-pixel maps
# below show where the residual moved the rays and where it could not. Pixels whose neighbourhood
# has no texture (sky, road surface) give the photometric loss nothing to compare, so their rays
# only move through the smoothness of the residual grid.

# %%
err_map = torch.rad2deg(torch.acos((q_template * q_true).sum(1).clamp(-1, 1)))[0]
err_map0 = torch.rad2deg(torch.acos((q0 * q_true).sum(1).clamp(-1, 1)))[0]
fig, ax = plt.subplots(1, 2, figsize=(9, 2.6))
for a, m, title in ((ax[0], err_map0, "template: angle to true ray"), (ax[1], err_map, "learned: angle to true ray")):
    im = a.imshow(torch.where(mask[0, 0], m, torch.nan), cmap="viridis", vmin=0, vmax=float(err_map0[mask[0, 0]].max()))
    a.set_title(title)
    a.axis("off")
fig.colorbar(im, ax=ax, label="deg")

# %% [markdown]
# ### Try it: how fast should lambda_r ramp?
#
# A residual switched on at once (`end_fraction` near 0) lets the early, noisy gradients of a
# blurry (high-temperature) projection move the rays; a slow ramp keeps the template in charge
# until the association is sharp. In normal mode a slider reruns a shorter learner.

# %%
def ramp_experiment(end_fraction=0.5):
    _, hist = learn("template", seed=1, ramp=LinearRamp(STEPS, 0.0, 1.0, 0.0, max(end_fraction, 1e-3)))
    print(f"end_fraction={end_fraction:.2f}: {hist[0][2]:.1f} -> {hist[-1][2]:.1f} deg")
    return hist[-1][2]


if FAST:
    ramp_experiment(0.5)
else:
    from ipywidgets import FloatSlider, interact

    interact(ramp_experiment, end_fraction=FloatSlider(value=0.5, min=0.0, max=1.0, step=0.1,
                                                        continuous_update=False))

# %% [markdown]
# ## Summary
#
# - A ray surface learned from scratch faces a chicken-and-egg problem: the softmax association
#   (eq. 10) needs roughly right rays to give useful gradients to the rays.
# - A pinhole template, even with dummy intrinsics, gives a usable association from step 0; the
#   residual `Qr` scaled by `lambda_r` (0 -> 1) then bends it towards the true camera.
# - The temperature schedule, in units of the ray pitch, goes from a blurry, wide-gradient
#   projection to an almost-argmax one.
# - In the full model (notebook 05) the residual comes from a CNN decoder (`DepthRayNet`) and
#   depth and pose are learned too; `nrs_lite.schedules.TrainingSchedules` drives the same two
#   schedules there.
#
# ## Exercises
#
# 1. Replace the dummy template by the template of the *known* intrinsics of the fisheye
#    (`camera.to_meta()` holds fx, fy, cx, cy) and compare the starting and final angular errors.
# 2. Keep the temperature constant at its start value (2 pitches). What happens to the final
#    error, and why (think about what the softmax averages over)?

# %% tags=["solution"]
meta = camera.to_meta()
q_known = cameras.Pinhole(meta["fx"], meta["fy"], meta["cx"], meta["cy"], H, W).rays()
print("known-K template vs true rays:", round(metrics.ray_angular_error(q_known, q_true, mask=mask)["mean_deg"], 1),
      "deg; dummy template:", round(metrics.ray_angular_error(q0, q_true, mask=mask)["mean_deg"], 1), "deg")
_, hist_known = learn("template", seed=2, template=q_known)
print(f"known-K template + residual: {hist_known[0][2]:.1f} -> {hist_known[-1][2]:.1f} deg "
      f"(dummy template + residual: {hist_template[-1][2]:.1f} deg)")
# The known template starts much closer. The photometric loss only asks unprojection and projection
# to be *consistent*: a residual can also drift away from a good start where the images carry little
# parallax or texture (sky, road, the rim of the circle) - compare the two error maps per pixel.

# %% tags=["solution"]
constant = make_temperature(STEPS, {"start": temperature(0), "end": temperature(0)}, pitch)
_, hist_const = learn("template", seed=3, temp=constant)
print(f"constant temperature: {hist_const[0][2]:.1f} -> {hist_const[-1][2]:.1f} deg "
      f"(annealed: {hist_template[-1][2]:.1f} deg)")
# A wide kernel averages the uv of several rays: smooth, far-reaching gradients (often faster
# early progress) but a blurred, biased association; annealing trades the first for the second.
# Which wins after a given number of steps depends on the budget - compare at STEPS and 4 * STEPS.
