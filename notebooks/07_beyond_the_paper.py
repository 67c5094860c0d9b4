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
# # 07 · Beyond the paper: calibration, non-central cameras, stability, projection cost
#
# **Learning goals**
# - turn a *learned* ray surface into a calibration: fit Kannala-Brandt and unified models to it
#   (`nrs_lite.calibrate`) and read the recovered calibration error in pixels and degrees
#   (the paper leaves "self-supervised learning as a calibration tool" to future work);
# - measure how far a *central* ray surface (one centre, paper eq. 7 with $\mathbf S = 0$) can
#   model a non-central camera (a pinhole behind a flat underwater port), and how that depends
#   on range;
# - quantify the stability of a per-frame ray surface (coefficient of variation, sec. 4.2.1) and
#   compare it with a per-camera shared surface (the mean over frames);
# - choose the window size, window centre and temperature of `projection.softmax_project`
#   (eq. 10, sec. 4.3) from their accuracy and cost, and compare it with the closed-form
#   projection of a camera model that has one (the learned radial camera).
#
# **Prerequisites:** notebooks 02 (ray surfaces, $\mathbf P = \mathbf S + D\,\mathbf Q$) and 03
# (softmax projection, temperature as an angular width); notebook 04 (learning a ray surface)
# helps.
# **Time on a CPU laptop:** about 5 minutes (most of it learning the ray surface).
# **Fast mode:** with `NRS_FAST=1` images are tiny, the ray surface learns for 80 steps and
# sliders are replaced by fixed values (under a minute); the numbers are then rougher, the
# conclusions the same.

# %%
import os
import time

import matplotlib.pyplot as plt
import numpy as np
import torch
import torch.nn.functional as F

from nrs_lite import calibrate, cameras, metrics, poses, projection, synth, warp, zoo

FAST = os.environ.get("NRS_FAST") == "1"
H, W = (40, 56) if FAST else (64, 96)
N_FRAMES, MAX_GAP, STEPS = (8, 5, 80) if FAST else (10, 5, 200)
torch.manual_seed(0)

# %% [markdown]
# ## 1. Calibration from a learned ray surface
#
# ### 1a. Data: a 190° fisheye driving down the synthetic street
#
# The zoo's fisheye is a Kannala-Brandt camera (the `cv2.fisheye` model) with a 190° field of
# view; we render a short drive and keep, as in notebook 04, the true range maps and poses — only
# the rays are to be learned.

# %%
fisheye = zoo.make_camera("fisheye", H, W)
true_cam = fisheye.model  # the answer, used only to grade
true_rays, circle = fisheye.rays(), fisheye.valid_mask()
scene = synth.urban_canyon(seed=0)
frames = zoo.capture(scene, fisheye, synth.drive(scene, N_FRAMES, fps=10.0).float(), supersample=1)
rng, has_depth = frames["range"], frames["valid"]
cam_to_world = frames["cam_to_world"].float()
pitch = float(projection.angular_pitch(true_rays, circle))
print(f"{N_FRAMES} frames of {H}x{W}; angular pitch {np.degrees(pitch):.2f} deg/px; "
      f"{float(has_depth.float().mean()):.0%} of the pixels see geometry (the rest is sky or outside the circle)")
print("true camera:", {k: round(v, 4) if isinstance(v, float) else v for k, v in true_cam.to_meta().items()})

# %% [markdown]
# ### 1b. Learn per-frame ray surfaces with true depth and pose
#
# The template is what a user would guess from the lens's data sheet: an equidistant fisheye
# ($k_i = 0$) whose focal length is 12 % off. We learn a residual on top of it (sec. 4.3,
# $\hat{\mathbf Q} = \mathrm{normalize}(\mathbf Q_0 + \hat{\mathbf Q}_r)$), **one per frame** like the
# paper's per-frame ray decoder, stored on a coarse control grid (every 12th pixel, bilinearly
# interpolated — like the spline-based ray surfaces of the generic-calibration literature: few
# unknowns, so the weak calibration signal of small motions is not spread over every pixel).
# Each Adam step uses 8 random frame pairs, up to 5 frames apart (0.5 s: more parallax, more
# signal), and searches a 9x9 window centred on the template's projection (section 4 shows why).
#
# **Teaching cell: the loss.** With true depth and pose we can use *geometric* consistency
# instead of the photometric loss: a target pixel's point $\mathbf P = T\,D_t\,\mathbf Q_t$ is
# projected into the context with the softmax (eq. 10) onto the context's rays $\mathbf Q_c$, and
# must coincide with the context's own point $D_c\,\mathbf Q_c$ sampled there (eq. 1's warp applied
# to 3D points). At these tiny CPU sizes the photometric error of eq. 5 is dominated by aliasing
# and barely distinguishes a 12 % focal error; the 3D residual does. (This loop is written here
# because the library's trainer learns depth and pose too; it is deliberately minimal.)

# %%
template_cam = cameras.KannalaBrandt(1.12 * float(true_cam.fx), 1.12 * float(true_cam.fx),
                                     (W - 1) / 2, (H - 1) / 2, 0.0, 0.0, 0.0, 0.0, H, W)
template = template_cam.rays()
pairs = [(i, i + g) for g in range(1, MAX_GAP + 1) for i in range(N_FRAMES - g)]
pairs += [(c, t) for t, c in pairs]
tgt, ctx = torch.tensor([p[0] for p in pairs]), torch.tensor([p[1] for p in pairs])
T_ctx_from_tgt = poses.compose(poses.invert(cam_to_world[ctx]), cam_to_world[tgt])
B = len(pairs)
residual = torch.zeros(N_FRAMES, 3, H // 12 + 1, W // 12 + 1, requires_grad=True)
optimizer = torch.optim.Adam([residual], lr=0.02)
lr_decay = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, STEPS, eta_min=2e-3)
tau = projection.temperature_for_width(0.5 * pitch)
pair_order = torch.Generator().manual_seed(0)


def frame_rays():
    """Per-frame ray surfaces (N,3,H,W): template + bilinearly interpolated residual, normalised."""
    r = F.interpolate(residual, size=(H, W), mode="bilinear", align_corners=True)
    return F.normalize(template + r, dim=1)


def consistency(q, idx):
    """Mean relative 3D residual |P - P_ctx| / D_t over the matched pixels of pairs ``idx``, and the mask."""
    t, c = tgt[idx], ctx[idx]
    points = poses.transform_points(T_ctx_from_tgt[idx], rng[t] * q[t])
    centre, _ = template_cam.project(points.detach())  # window centre: where the template would look
    uv, ok = projection.softmax_project(points, q[c], tau, window=9, center=centre,
                                        ray_mask=circle.expand(len(idx), -1, -1, -1), return_valid=True)
    seen, m = warp.warp(rng[c] * q[c], uv, ok)
    depth_ok, _ = warp.warp(has_depth[c].float(), uv, ok)
    m = m & has_depth[t] & circle & (depth_ok > 0.999)  # no mixing with sky / across the circle
    err = (points - seen).norm(dim=1, keepdim=True) / rng[t].clamp(min=1e-3)
    return (err * m).sum() / m.sum().clamp(min=1), m


start = time.perf_counter()
history = []
for step in range(STEPS):
    loss, _ = consistency(frame_rays(), torch.randperm(B, generator=pair_order)[:8])
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    lr_decay.step()
    with torch.no_grad():
        shared = F.normalize(frame_rays().mean(0, keepdim=True), dim=1)
        history.append((float(loss), metrics.ray_angular_error(shared, true_rays, circle)["median_deg"]))
print(f"{STEPS} steps in {time.perf_counter() - start:.1f} s; loss {history[0][0]:.4f} -> {history[-1][0]:.4f}")

with torch.no_grad():
    q_frames = frame_rays()
    _, used = consistency(q_frames, torch.arange(B))
observed = used.any(0, keepdim=True)  # pixels that took part in the loss: the rays we learned
shared = F.normalize(q_frames.mean(0, keepdim=True), dim=1)

fig, ax = plt.subplots(1, 2, figsize=(10, 3))
ax[0].plot([h[0] for h in history])
ax[0].set(xlabel="step", ylabel="relative 3D residual", title="consistency loss")
ax[1].plot([h[1] for h in history])
ax[1].set(xlabel="step", ylabel="deg", title="median angle of the shared surface to the truth")
plt.tight_layout()
plt.show()

# %% [markdown]
# ### 1c. Fit parametric models to the learned surface
#
# `calibrate.fit_kannala_brandt` / `fit_unified` start from the ray closest to the optical axis
# (principal point) and the angular pitch around it (focal length), then minimise the
# reprojection error in pixels with Levenberg-Marquardt. We fit on the pixels whose rays were
# learned (`observed`) and grade the result against the true camera in two ways that do not
# depend on the model family: the angle between the fitted camera's rays and the true rays, and
# the pixel error when the fitted camera projects the true rays (the calibration error a user
# would see).

# %%
def grade(cam):
    """Errors of a fitted camera against the true fisheye, over the image circle."""
    ang = metrics.ray_angular_error(cam.rays().float(), true_rays, circle)
    uv, ok = cam.project(true_rays.to(cam.dtype))
    px = (uv - cameras.pixel_grid(H, W, cam.dtype)).norm(dim=-1)[circle[:, 0] & ok]
    return {"truth_median_deg": ang["median_deg"], "truth_p95_deg": ang["p95_deg"],
            "truth_rms_px": float(px.square().mean().sqrt())}


fits = {}
for name, rays_in, mask in (("template", template, circle), ("learned", shared, observed & circle),
                            ("true rays", true_rays, circle)):
    for model, fit in (("KB", calibrate.fit_kannala_brandt), ("unified", calibrate.fit_unified)):
        cam, rep = fit(rays_in, mask)
        fits[f"{model} <- {name}"] = (cam, rep, grade(cam))

keys = ["fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4", "xi"]
truth = true_cam.to_meta()
print(f"{'':22s}" + "".join(f"{k:>9s}" for k in keys) + f"{'rms px':>9s}{'med deg':>9s}"
      + f"{'vs truth: med deg':>19s}{'rms px':>9s}")
print(f"{'true camera':22s}" + "".join(f"{truth[k]:9.4f}" if k in truth else f"{'':9s}" for k in keys))
for label, (cam, rep, g) in fits.items():
    p = rep["params"]
    print(f"{label:22s}" + "".join(f"{p[k]:9.4f}" if k in p else f"{'':9s}" for k in keys)
          + f"{rep['rms_px']:9.3f}{rep['median_deg']:9.3f}{g['truth_median_deg']:19.3f}{g['truth_rms_px']:9.3f}")

# %% [markdown]
# The columns `rms px` and `med deg` say how well the model family describes the *learned*
# surface; the last two say how close the recovered calibration is to the *true* camera.

# %%
kb_cam, kb_rep, kb_grade = fits["KB <- learned"]
tm_cam, tm_rep, tm_grade = fits["KB <- template"]
focal_err = abs(float(kb_cam.fx) - float(true_cam.fx)) / float(true_cam.fx)
pp_err = float(np.hypot(float(kb_cam.cx) - float(true_cam.cx), float(kb_cam.cy) - float(true_cam.cy)))
print(f"recovered calibration (KB from the learned surface): focal error {focal_err:.1%} "
      f"(template: 12.0%), principal point off by {pp_err:.2f} px, "
      f"true rays reproject with rms {kb_grade['truth_rms_px']:.2f} px (template: {tm_grade['truth_rms_px']:.2f} px), "
      f"median ray angle to the truth {kb_grade['truth_median_deg']:.2f} deg (template: {tm_grade['truth_median_deg']:.2f} deg)")
un_grade = fits["unified <- learned"][2]
print(f"unified from the learned surface: true rays reproject with rms {un_grade['truth_rms_px']:.2f} px, "
      f"median angle {un_grade['truth_median_deg']:.2f} deg")

# %% [markdown]
# A parametric model cannot follow per-pixel noise of the learned rays (8 parameters), and it
# extends the calibration to pixels that were never learned (sky, the rim of the circle) — where
# its polynomial may be right or wrong. Compare it with the learned surface on the learned pixels,
# and look at where the errors sit:

# %%
learned_err = metrics.ray_angular_error(shared, true_rays, observed & circle)
fitted_err = metrics.ray_angular_error(kb_cam.rays().float(), true_rays, observed & circle)
print(f"median angle to the truth on the learned pixels: learned surface {learned_err['median_deg']:.2f} deg, "
      f"KB fitted to it {fitted_err['median_deg']:.2f} deg")

fig, ax = plt.subplots(1, 3, figsize=(12, 3))
for a, (title, q) in zip(ax, (("template", template), ("learned (shared)", shared),
                              ("KB fitted to learned", kb_cam.rays().float()))):
    ang = torch.rad2deg(torch.acos((q * true_rays).sum(1).clamp(-1, 1)))[0]
    im = a.imshow(torch.where(circle[0, 0], ang, torch.nan), vmin=0, vmax=10, cmap="magma")
    a.set_title(f"{title}: angle to truth (deg)")
    a.axis("off")
plt.colorbar(im, ax=ax)
plt.show()

# %% [markdown]
# ## 2. How far can a central model go on a non-central camera?
#
# The zoo's underwater camera is a pinhole behind a flat port (glass, then water): each ray is
# refracted twice and leaves the port at its own point $\mathbf S$ in its own direction
# $\mathbf Q$ — a non-central (axial) camera. `calibrate.central_fit` finds the single centre
# $\mathbf c$ closest to all ray lines, then the best central surface through $\mathbf c$ that sees
# the same points $\mathbf S + D\mathbf Q$ at range $D$. Its angular error shrinks like
# (line-to-centre distance) / $D$: non-centrality only matters up close.

# %%
water = zoo.make_camera("underwater", H, W)
origins, dirs = water.origins(), water.rays()
ranges = [0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0] if FAST else [0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 20.0, 50.0]
fits_c = {d: calibrate.central_fit(origins, dirs, depth=d) for d in ranges}
c = fits_c[1.0]["center"][0]
print(f"best centre: ({c[0]:.4f}, {c[1]:.4f}, {c[2]:.4f}) m (the port is at z = 0.10 m, the in-air pinhole at 0); "
      f"rms line distance {float(fits_c[1.0]['rms_distance'][0]) * 1000:.1f} mm")
water_pitch = np.degrees(float(projection.angular_pitch(dirs)))
for d in ranges:
    f = fits_c[d]
    print(f"range {d:5.2f} m: median {f['median_deg']:.4f} deg, p95 {f['p95_deg']:.4f} deg, max {f['max_deg']:.4f} deg "
          f"({f['max_deg'] / water_pitch:.2f} pitch)")

# %%
fig, ax = plt.subplots(1, 3, figsize=(14, 3.2))
ax[0].loglog(ranges, [fits_c[d]["median_deg"] for d in ranges], "o-", label="median")
ax[0].loglog(ranges, [fits_c[d]["max_deg"] for d in ranges], "s-", label="max")
ax[0].axhline(water_pitch, color="k", ls="--", label="1 pixel pitch")
ax[0].set(xlabel="range D (m)", ylabel="deg", title="central-model error vs range")
ax[0].legend()
im = ax[1].imshow(fits_c[1.0]["angle_deg"][0, 0], cmap="viridis")
ax[1].set_title("angular error at D = 1 m (deg)")
plt.colorbar(im, ax=ax[1])
ax[2].hist(fits_c[1.0]["angle_deg"][0, 0].flatten().numpy(), bins=40)
ax[2].set(xlabel="deg", title="histogram at D = 1 m")
plt.tight_layout()
plt.show()

# %% [markdown]
# With the ranges of a real underwater frame (rendered through the port), the central model's
# error per pixel is:

# %%
shot = zoo.capture(scene, water, synth.drive(scene, 1).float(), supersample=1, medium=False)
real = calibrate.central_fit(origins, dirs, mask=shot["valid"], depth=torch.where(shot["valid"], shot["range"], 1.0))
print(f"rendered frame (ranges {float(shot['range'][shot['valid']].min()):.1f}-{float(shot['range'].max()):.1f} m): "
      f"median {real['median_deg']:.4f} deg, max {real['max_deg']:.4f} deg = {real['max_deg'] / water_pitch:.2f} pitch")


def show_range(depth_m):
    f = calibrate.central_fit(origins, dirs, depth=depth_m)
    plt.figure(figsize=(4, 3))
    plt.imshow(f["angle_deg"][0, 0], cmap="viridis")
    plt.colorbar()
    plt.title(f"D = {depth_m:.2f} m: max {f['max_deg']:.3f} deg")
    plt.show()


if FAST:
    for d in (0.3, 3.0):
        show_range(d)
else:
    from ipywidgets import FloatLogSlider, interact

    interact(show_range, depth_m=FloatLogSlider(value=1.0, base=10, min=-1, max=1.5, step=0.05))

# %% [markdown]
# ## 3. Stability of a per-frame ray surface, and a shared one
#
# The paper's ray decoder predicts a surface per frame and reports its coefficient of variation
# across frames below 2.5 % (sec. 4.2.1). `metrics.ray_surface_cv` computes it (for unit rays,
# roughly the RMS spread of the directions in radians, in percent). A per-camera shared surface,
# the renormalised mean over frames, is the natural alternative: is it better than the per-frame
# ones?

# %%
cv = metrics.ray_surface_cv(q_frames, mask=observed)
per_frame = [metrics.ray_angular_error(q_frames[i:i + 1], true_rays, observed & circle)["median_deg"]
             for i in range(N_FRAMES)]
shared_err = metrics.ray_angular_error(shared, true_rays, observed & circle)["median_deg"]
print(f"coefficient of variation across {N_FRAMES} frames: {cv:.2f} %")
print("median angle to the truth, per frame:", " ".join(f"{e:.2f}" for e in per_frame), "deg")
print(f"shared (mean) surface: {shared_err:.2f} deg; best frame {min(per_frame):.2f}, mean {np.mean(per_frame):.2f} deg")
plt.figure(figsize=(5, 3))
plt.bar(range(N_FRAMES), per_frame, label="per-frame surface")
plt.axhline(shared_err, color="r", label="shared surface")
plt.xlabel("frame")
plt.ylabel("median deg to truth")
plt.legend()
plt.show()

# %% [markdown]
# ## 4. Window size, window centre and temperature of `softmax_project`
#
# The projection of eq. 10 searches a $k\times k$ window (sec. 4.3). We project the points of
# one frame pair onto the **true** fisheye rays and compare with the analytic projection
# (`KannalaBrandt.project`), for several windows centred on the target pixel (the paper) or on
# the template camera's projection (`center=`), and several temperatures (kernel width in
# pitches). Cost: time per call on this CPU.

# %%
t_idx, c_idx = 0, MAX_GAP  # the widest baseline: the largest motion
T = poses.compose(poses.invert(cam_to_world[c_idx:c_idx + 1]), cam_to_world[t_idx:t_idx + 1])
pts = poses.transform_points(T, rng[t_idx:t_idx + 1] * true_rays)
uv_true, in_view = true_cam.project(pts)
good = in_view & has_depth[t_idx:t_idx + 1, 0]
flow = (uv_true - cameras.pixel_grid(H, W)).norm(dim=-1)[good]
print(f"flow between frames {t_idx} and {c_idx}: median {flow.median():.2f} px, max {flow.max():.2f} px")
center_tmpl, _ = template_cam.project(pts)


def evaluate(window, center=None, width=0.5, repeats=2):
    tau_ = projection.temperature_for_width(width * pitch)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        uv, ok = projection.softmax_project(pts, true_rays, tau_, window=window, center=center,
                                            ray_mask=circle, return_valid=True)
        times.append(time.perf_counter() - t0)
    sel = good & ok
    err = (uv - uv_true).norm(dim=-1)[sel]
    return {"median_px": float(err.median()), "p95_px": float(torch.quantile(err, 0.95)),
            "valid": float(sel.sum() / good.sum()), "ms": 1000 * min(times)}


windows = [3, 5, 9, 15, None] if FAST else [3, 5, 9, 15, 25, None]
rows = []
for k in windows:
    for centre_name, centre in (("own pixel", None), ("template", center_tmpl)):
        if k is None and centre is not None:
            continue  # the full search has no centre
        rows.append((str(k or "full"), centre_name, 0.5, evaluate(k, centre)))
for width in (0.25, 0.5, 1.0, 2.0):
    rows.append(("15", "own pixel", width, evaluate(15, None, width)))
full_ms = [r for k, _, _, r in rows if k == "full"][0]["ms"]  # the baseline, measured in this run
print(f"{'window':>7s} {'centre':>10s} {'width/pitch':>11s} {'median px':>10s} {'p95 px':>8s} {'valid':>6s} "
      f"{'ms':>8s} {'x full':>7s}")
for k, cn, wdt, r in rows:
    print(f"{k:>7s} {cn:>10s} {wdt:11.2f} {r['median_px']:10.3f} {r['p95_px']:8.3f} {r['valid']:6.1%} "
          f"{r['ms']:8.1f} {r['ms'] / full_ms:7.2f}")

# %%
fig, ax = plt.subplots(1, 3, figsize=(14, 3.2))
for cn in ("own pixel", "template"):
    sel = [(k, r) for k, c_, wdt, r in rows if c_ == cn and wdt == 0.5 and k != "full"]
    ks = [int(k) for k, _ in sel]
    ax[0].plot(ks, [r["valid"] for _, r in sel], "o-", label=f"centred on {cn}")
    ax[1].plot(ks, [r["ms"] for _, r in sel], "o-", label=f"centred on {cn}")
full = [r for k, _, _, r in rows if k == "full"][0]
ax[0].axhline(full["valid"], color="k", ls="--", label="full search")
ax[1].axhline(full["ms"], color="k", ls="--", label="full search")
ax[0].set(xlabel="window k", ylabel="fraction matched", title="valid matches")
ax[1].set(xlabel="window k", ylabel="ms per call", title="cost", yscale="log")
ax[0].legend()
temps = [(wdt, r) for k, cn, wdt, r in rows if k == "15" and cn == "own pixel"]
ax[2].plot([w for w, _ in temps], [r["median_px"] for _, r in temps], "o-", label="median")
ax[2].plot([w for w, _ in temps], [r["p95_px"] for _, r in temps], "s-", label="p95")
ax[2].set(xlabel="kernel width (pitches)", ylabel="px error vs analytic", title="temperature (window 15)", xscale="log")
ax[2].legend()
plt.tight_layout()
plt.show()

# %% [markdown]
# Read the table: a window must cover the motion (flow) or matches fall on its border and are
# dropped; centring it on a template projection lets a small window do the work of a large one
# (the centred window gathers its candidates, which costs about twice a shifted window of the same
# size, still far below the full search). Kernels of about 0.5 pitch are accurate at every pixel;
# narrower ones snap towards whole pixels, wider ones blur (the p95 column).
#
# ## 5. A camera with a closed form: the learned radial camera without the softmax
#
# The softmax search exists because a free ray surface has no inverse. The kit's experimental
# radial camera (`model.RadialRays`: a centre, a pixel aspect and a monotone polar-angle profile
# $\theta(\rho)$ on 16 knots, 18 numbers) has one: `model.RadialCamera` inverts the profile
# (Newton's method on each knot segment, where $\theta(\rho)$ is increasing and concave), then
# undoes the aspect and the centre. We fit the radial camera to the true rays (the tables'
# `nrs_radial` rows learn it from the video; here the answer is given) and project the points of
# section 4 twice with that one camera: in closed form, and with eq. 10 onto its rays (window 15 on
# the template's projection, 0.5 pitch). Both are compared with the true camera's projection.

# %%
from nrs_lite.model import RadialCamera, RadialRays  # noqa: E402  (introduced here)

radial = RadialRays(W / 2, H / 2, W / 2, H / 2, H, W)  # starts as the dummy template
radial.fit(true_rays, circle, steps=150 if FAST else 400)
radial_cam = RadialCamera(radial, 1.0, torch.tensor([False]))
with torch.no_grad():
    fit = metrics.ray_angular_error(radial_cam.rays(), true_rays, circle)
    print(f"radial camera fitted to the true rays: {fit['median_deg']:.3f} deg median, {fit['p95_deg']:.3f} p95")
    tau15 = projection.temperature_for_width(0.5 * pitch)
    compared = {}
    for name, project in (
        ("closed form (RadialCamera)", lambda: radial_cam.project(pts)),
        ("softmax, window 15 (eq. 10)", lambda: projection.softmax_project(
            pts, radial_cam.rays(), tau15, window=15, center=center_tmpl, ray_mask=circle, return_valid=True)),
    ):
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            uv, ok = project()
            times.append(time.perf_counter() - t0)
        ok = ok & warp.on_mask(circle, uv)  # matches on the image circle
        sel = good & ok
        err = (uv - uv_true).norm(dim=-1)[sel]
        compared[name] = {"median_px": float(err.median()), "p95_px": float(torch.quantile(err, 0.95)),
                          "valid": float(sel.sum() / good.sum()), "ms": 1000 * min(times)}
closed_ms = compared["closed form (RadialCamera)"]["ms"]  # the baseline, measured in this run
print(f"{'projection':>28s} {'median px':>10s} {'p95 px':>8s} {'valid':>6s} {'ms':>7s} {'x closed':>9s}")
for name, r in compared.items():
    print(f"{name:>28s} {r['median_px']:10.3f} {r['p95_px']:8.3f} {r['valid']:6.1%} {r['ms']:7.2f} "
          f"{r['ms'] / closed_ms:9.1f}")

# %% [markdown]
# Read the table: with the same camera both projections are about as accurate (their error is
# mostly the fit's, largest at the image circle's edge); the closed form needs no window to cover
# the motion and no temperature, and costs less (the `x closed` column, this run's own baseline).
# Its matches that leave the image circle are dropped, where eq. 10 with the circle as its candidate
# mask pulls them onto the edge (the `valid` column). Trained with it, though, the camera learns
# worse (docs/learning_the_ray_surface.md, "The learned radial camera in closed form"): projected in
# closed form from the start of its blend (`model.ray_radial_projection: analytic`) the fisheye
# camera moves from 38.6 to only 15.6 degrees median by the end, since the bilinear image gradient of
# an exact projection sees about a pixel around each match, while the 2-pitch ray kernel of eq. 10
# carries it to ~4 degrees in 250 steps. Switched to the closed form once that kernel has done its
# work (`schedules.radial_analytic_from: 0.5`) the runs are faster, but depth was not better in the
# seeds measured.
#
# ## Summary
#
# - A learned ray surface *is* a calibration: `calibrate.fit_kannala_brandt` / `fit_unified` turn
#   it into parameters by minimising the reprojection error (px) from a robust start (ray closest
#   to the axis, angular pitch there). Grade a recovered calibration against the truth by
#   reprojecting the true rays (px) and by the ray angle (deg). The learning, not the fit, limits
#   the result: small motions carry a weak calibration signal (compare the template's errors).
# - A central model of the underwater camera errs by (line-to-centre distance) / range: large up
#   close, below a pixel beyond a metre or so here. `calibrate.central_fit` measures it.
# - Per-frame ray surfaces vary across frames (coefficient of variation, sec. 4.2.1); their mean,
#   a per-camera shared surface, removes that jitter but not the error the frames share — compare
#   its error with the per-frame ones above.
# - `softmax_project`: window ≥ motion (or centred on a template projection), kernel ≈ 0.5 pitch;
#   the cost grows with $k^2$, the full search with $(HW)^2$.
# - A camera model with an inverse (here the learned radial camera, `model.RadialCamera`) projects in
#   closed form: exact and cheap, but its gradient is local, and at this scale the wide softmax
#   kernel is what moves a camera far from its template.
#
# ## Exercises
#
# 1. Fit the learned surface with `objective="angle"` instead of the reprojection error. Which
#    recovers the true camera better here?
# 2. The dashcam of the zoo is central but looks through a curved windshield (a non-parametric
#    deviation of up to ~2°). Fit a Kannala-Brandt camera to its true rays: how large is the
#    residual, in degrees and in pixels?
# 3. From which range on is the central model of the underwater camera wrong by less than one
#    pixel pitch everywhere?

# %% tags=["solution"]
cam_a, rep_a = calibrate.fit_kannala_brandt(shared, observed & circle, objective="angle")
print("angle objective: vs truth", grade(cam_a), "| reprojection objective:", kb_grade)

# %% tags=["solution"]
dash = zoo.make_camera("dashcam", H, W)
dash_cam, dash_rep = calibrate.fit_kannala_brandt(dash.rays(), dash.valid_mask())
print(f"KB on the dashcam: rms {dash_rep['rms_px']:.3f} px, median {dash_rep['median_deg']:.3f} deg, "
      f"p95 {dash_rep['p95_deg']:.3f} deg")

# %% tags=["solution"]
for d in np.geomspace(0.1, 50, 40):
    if calibrate.central_fit(origins, dirs, depth=float(d))["max_deg"] < water_pitch:
        print(f"below one pitch ({water_pitch:.2f} deg) everywhere from about {d:.2f} m")
        break
