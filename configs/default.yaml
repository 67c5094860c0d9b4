# nrs_lite training configuration: every key, with its default.
# A run config only lists what it changes; it is merged over this file (nested keys merge).
# Command line overrides use dotted keys: python -m nrs_lite train --config X.yaml train.steps=50
# Under NRS_FAST=1 the `fast:` section is applied after the file and before the command line
# overrides (tests, CI, fast notebooks).

seed: 0                 # seeds python, numpy and torch; with num_workers 0 a CPU run is bit-for-bit repeatable
device: auto            # auto (cuda if available, else cpu) | cpu | cuda | cuda:N
out: runs/default       # run folder: checkpoint.pt, config.yaml (the merged config: `train --config` takes it), losses.csv

data:
  root: data/synthetic/fisheye_64x96   # folder holding <sequence>/meta.json folders (DESIGN.md format)
  train_sequences: null  # list of sequence names to train on; null = every sequence but val_sequence
  val_sequence: null     # held-out sequence name (evaluate it with `python -m nrs_lite evaluate`); null = none
  context: [-1, 1]       # context frame offsets (the paper: t-1 and t+1)
  stride: 1              # frame step between target and context
  synthetic: null        # if root is missing, generate it here with nrs_lite.synth.write_sequence:
  #   camera: fisheye      # nrs_lite.zoo camera name
  #   size: [64, 96]       # height, width
  #   train_frames: 80     # frames of the training drive (sequence "train")
  #   val_frames: 24       # frames of the held-out drive (sequence "val", another part of the street)
  #   val_start: 300.0     # metres along the street where the held-out drive starts (training: 0)
  #   seed: 0              # scene seed
  #   pan_deg: 0.0         # the camera looks around: yaw +-pan_deg, pitch +-nod_deg (nrs_lite.synth.drive)
  #   nod_deg: 0.0
  #   train_drives: 1      # drive the training street this many times, the look-around's phase shifted by
  #                        # 360/N deg each time ("train", "train_1", ...: the same places, other turns)
  mask_from_data: true   # use the data's valid.npy (pixels that see the world, e.g. a mirror mask) in the loss

augment:
  flip: 0.5              # probability of a horizontal flip (images, depth, true rays flipped + x negated)
  jitter:                # torchvision ColorJitter on the network inputs (the loss sees the un-jittered images)
    brightness: 0.2
    contrast: 0.2
    saturation: 0.2
    hue: 0.05
  jitter_prob: 1.0       # probability of applying the jitter to a sample

model:
  camera_mode: nrs_dummy # pinhole_known | pinhole_dummy | pinhole_learned | template_known (PH-K) |
                         # nrs_known (RS-K) | nrs_dummy (RS-L) | oracle (the data's true camera)
  min_depth: 0.1         # depth range of the inverse-depth sigmoid, metres (up to scale)
  max_depth: 100.0
  pose_order: temporal   # temporal (monodepth2): PoseNet sees the earlier frame first, a past context's pose is the
                         # inverse (both contexts ask for the same forward motion); pair: PoseNet(target, context)
                         # for every context (before 2026-12-17: one context's translation trained reversed in
                         # every seed measured, and where that was t-1 the near road's depth collapsed; NRSModel.pose)
  depth_normalization: null  # null: the loss warps with the predicted depth (the paper); mean_inverse: with each
                         # image's depth scaled to a mean inverse depth of 1 (Wang et al. 2018), fixing the depth/
                         # translation scale (NRSModel.forward)
  normalized_depth: null # with depth_normalization: the mean inverse depth the loss sees is 1/this; null = 1 (Wang et al.)
  depth_level_weight: null  # weight of (log mean inverse depth - log 1/init_depth)^2 per image (init_depth null:
                         # sqrt(min*max)); with depth_normalization it holds the level the loss cannot see (PH-K's
                         # seed 2 saturated at max_depth without it); without, it fixes depth's and translation's scale
  init_depth: null       # metres the untrained depth network predicts (its heads' bias); null = the sigmoid's midpoint,
                         # 2/(1/min_depth + 1/max_depth) = 0.2 m (monodepth2), a factor 2 above min_depth
  template_center: null  # experimental: the dummy pinhole's centre; null = the paper's (W/2, H/2); image = the image's
                         # centre ((W-1)/2, (H-1)/2), pixel centres being at integers here (docs, session 24)
  pose_init: null        # null: PoseNet's output conv random (Zhou et al.); zero: it starts at zero, no motion, so the
                         # translation's direction comes from the first gradients, not from a random initial output
  pose_net: null         # null: one PoseNet for rotation and translation (Zhou et al., the paper); split (experimental):
                         # the rotation from a second PoseNet of the same design (docs, "The pose network's rotation
                         # and the paper's decoder": it learns the turn in bench/diagnostics/pose_rotation.py, not in
                         # joint training)
  pose_rotation_scale: null  # experimental: the output scale of PoseNet's three angles; null = 0.01, the translation's
                         # (Zhou et al.); 0.1: the angles learn ~x10 faster from the same initial turn (docs, "The
                         # rotation's output scale": the decoder's rays 22-25 deg instead of 26-35)
  num_scales: 1          # multi-scale depth outputs in the loss (monodepth2 uses 4; 1 is ~2x faster)
  pretrained: false      # ImageNet ResNet18 weights (need the torchvision cache or a network)
  intrinsics: null       # pinhole_learned: null / per_frame = an intrinsics head on each image (Gordon et al. 2019);
                         # global = one learned pinhole camera for the video (4 numbers at train.lr * train.ray_lr_scale)
  ray_residual: decoder  # nrs_known / nrs_dummy: decoder = per-frame tanh residual from the ray decoder (the paper);
                         # grid = one residual for the camera, a (H/cell x W/cell) grid upsampled bilinearly
                         # (experimental: on the fast fisheye table it moved the rays 37 -> 29-33 deg from the
                         # truth but pose then failed, abs rel 0.90-1.07 vs the decoder's 0.43);
                         # radial = one learned radially symmetric central camera (model.RadialRays: centre, pixel
                         # aspect, polar angle theta(rho) on knots; experimental, docs/learning_the_ray_surface.md)
  ray_grid_cell: 8       # grid cell in pixels (ray_residual: grid)
  ray_radial_knots: null # knots of the polar-angle profile theta(rho) (ray_residual: radial); null = 16
  ray_radial_center: null  # ray_residual: radial: null / learned = the centre is learned too; template = held at the
                         # template's (null defaults keep finished reproduce rows' config hashes)
  ray_radial_projection: null  # ray_residual: radial, experimental: null / softmax = eq. 10 onto its rays; analytic =
                         # the camera's closed-form projection (model.RadialCamera), as an oracle's analytic model;
                         # template_analytic = closed form while lambda_r is 0 (the template alone), eq. 10 from the blend on
  ray_grid_symmetry: null  # ray_residual: grid, experimental: vertical = the residual of row v is that of row H-1-v
                         # with y negated (a camera symmetric about its horizontal centre line); null = none
  window_center: null    # where the k x k association windows sit (ray surfaces): null = template, where the
                         # template camera sees each point (NRSModel.window_center; 14-17% of the fisheye drive's
                         # true matches lie > 5 px from it); surface = where the ray surface itself sees it
                         # (projection.surface_center: coarse full search + Gauss-Newton, sub-pixel at the true rays;
                         # experimental: no better in the joint runs measured so far, docs/learning_the_ray_surface.md)
  oracle_projection: null  # camera_mode oracle: null = the data's analytic camera where meta.json has one; softmax =
                         # its true rays (rays.npy) through eq. 10's softmax projection even then (what the projection
                         # costs with the true camera; windows on the target pixel unless window_center: surface)
  mask_candidates: true  # ray surfaces: context pixels outside the data's valid.npy (a fisheye's image circle, a
                         # mirror mask) are no candidates of eq. 10 (before 2026-12-15 only the loss's target pixels were masked).
                         # Measured: fisheye unchanged; catadioptric depth 0.41 vs 0.44 but snippet ATE 0.09 vs 0.077 (README)
                         # match = every pixel of the ray surface is a candidate (the mask does not cut eq. 10's kernel)
                         # and a match whose bilinear footprint touches a masked pixel leaves the loss (NRSModel.project)
                         # (experimental: in joint training the catadioptric camera then shrank towards its axis)

train:
  steps: 2000            # optimisation steps (schedules are fractions of this)
  batch_size: 4          # per process (the paper: 4)
  lr: 2.0e-4             # Adam learning rate (the paper: 2e-4)
  betas: [0.9, 0.999]    # Adam betas (the paper)
  ray_lr_scale: 1.0      # learning rate of the ray-surface decoder (or grid) = lr * this (CPU runs are ~100x shorter
                         # than the paper's; 10 and 50 saturated the decoder's tanh and collapsed the rays: with the
                         # surface-pitch kernel, 10 on the full fisheye drive took them from 38 to 73 deg off by step 440)
  lr_decay_at: null      # fraction of training after which every learning rate is x lr_decay_factor (monodepth2:
  lr_decay_factor: null  # x0.1 at 15 of 20 epochs = 0.75); lr_decay_at null = constant (the paper); factor null = 0.1
  ray_lr_decay_at: null  # experimental: the ray group's lr alone x lr_decay_factor from this fraction on (null = never)
  ssim_alpha: 0.85       # alpha of eq. 5
  smooth_weight: 0.001   # lambda_d of eq. 4
  automask: true         # monodepth2 auto-masking of static pixels
  automask_from: null    # step from which auto-masking is on (null = the first, monodepth2); before it every pixel
                         # counts, so the random initial motion cannot select the pixels that confirm it
  true_rotation: null    # true: a diagnostic, not a method: each context's rotation from the true poses (poses.txt),
                         # the translation still PoseNet's; what depth and camera reach when the rotation is right
                         # (null = off, PoseNet's own rotation, and finished rows keep their config hashes;
                         # docs/learning_the_ray_surface.md, "The true rotation in training")
  true_translation: null # true: the same diagnostic for the translation; with true_rotation, the warp uses the true
                         # poses and depth learns their metric scale (fisheye table only: no depth normalisation there)
  ema_decay: null        # experimental: evaluate an exponential moving average of the weights (parameters and
                         # BatchNorm statistics), e.g. 0.998 (about the last 500 steps); null = the last weights
                         # (the paper). On the fisheye table it made the pinhole 6-9 % better and two of the
                         # oracle's three seeds 17-26 % worse (docs/learning_the_ray_surface.md, "Held-out
                         # depth along training")
  checkpoint_every: 200  # steps between checkpoints (always one at the end)
  log_every: 10          # steps between rows of losses.csv
  num_workers: 0         # DataLoader workers (0 keeps runs bit-for-bit repeatable and resumable)
  stop_after: null       # stop after this many steps of this process, as if interrupted (resume test)
  deterministic: true    # torch.use_deterministic_algorithms(warn_only=True)
  progress: true         # tqdm progress bar with the losses
  tensorboard: false     # also log to TensorBoard (only if tensorboard is installed)
  write_rank_hashes: false  # under torchrun: every rank writes <out>/weights_rank<R>.sha256 at the end

schedules:
  lambda_r:              # residual weight of Q = normalize(Q0 + lambda_r Qr): linear ramp
    start: 0.0
    end: 1.0
    begin_fraction: 0.0
    end_fraction: 0.5    # the paper: 0 -> 1 over the first 10 of 20 epochs
  temperature:           # softmax temperature of eq. 10 (geometric annealing)
    start_pitches: 1.0   # kernel width sqrt(T) in pitches of the searched ray field (half resolution while coarse);
    end_pitches: 1.0     # >= ~1: below, eq. 10 is nearly an argmax and d(uv)/d(depth, pose) vanishes; 2 at
                         # half resolution is wider than an 11-window at a wide template's edges (depth collapses)
    fraction: 0.5        # anneal over this fraction of training, then hold
    kind: geometric
    pitch_of: surface    # the pitch the widths count: surface = of the ray surface searched, at each step (median
                         # over the pixels the loss uses, per item); template (or null) = the template's, fixed at
                         # the start (before 2026-12-15). A 190 deg fisheye's pitch is 2.7x the dummy template's: with
                         # `template` its kernel is 0.36 true pitches, and with the true rays held fixed depth reached
                         # abs rel 0.403 instead of 0.272 (the analytic oracle: 0.302), docs/learning_the_ray_surface.md
  window:                # k x k search window of the patch-based association (odd; null = full image)
    start: 11            # the paper: 41 at 192x640 on the half-resolution ray surface. Windows are centred on
    end: 11              # the template's flow (NRSModel.window_center), so 11 pixels (+-5) only have to cover
                         # the ray residual's deviation, not the motion (up to 31 px at 64x96)
    begin_fraction: 0.0
    end_fraction: 1.0
  ray_temperature_pitches: null  # decoupled ray gradient (nrs_known / nrs_dummy, experimental): the rays learn
                         # through a second projection of the detached depth and pose with this (wider) kernel,
                         # depth and pose through the detached rays at `temperature`;
                         # null = one joint projection (the paper). With TRUE depth and pose a 2-3 pitch kernel
                         # learns the fisheye rays to a ~3 deg median in 400 steps, 1 pitch to 7 (bench/ray_learning.py)
                         # In joint training from the true camera, though, a 2-pitch ray branch runs away (85 deg in
                         # 100 steps) where the joint projection stays within 2.5 deg (docs/learning_the_ray_surface.md)
                         # A dict {start, end, begin_fraction, end_fraction} ramps the width (linear); where it equals
                         # `temperature`'s width the loss is the joint projection again (computed once). Ramped
                         # 2 -> 1 pitch over 30-50 % (radial rays, lr x100) the rays no longer run away: 3.4 deg at
                         # 1000 steps (seed 0), 5.8 (seed 1); seed 2's depth is constant before the rays move (README)
  surface_centers_from: null  # experimental: from this fraction of training on the windows sit where the learned
                         # surface sees each point (as model.window_center: surface), before it the template's flow
  mask_match_from: null  # experimental: from this fraction of training on, model.mask_candidates: true acts as
                         # 'match' (every pixel a candidate, matches off the mask dropped): the cut mask's edge bias
                         # without its early pull, once the camera has moved out to the mask's edge. 0.5 on the
                         # catadioptric radial row: rays 8-10 deg median instead of 11-15, ATE lower in 3 seeds of 3;
                         # no gain on the fisheye (docs/learning_the_ray_surface.md, session 22)
  radial_analytic_from: null  # experimental: from this fraction of training on, a learned radial camera
                         # (model.ray_residual: radial) projects in closed form, as model.ray_radial_projection: analytic
                         # (other cameras ignore it, as the pinhole rows ignore the softmax's schedules)
  coarse_until: 0.0      # fraction of training that associates on the half-resolution ray surface (paper: all;
                         # at 64x96 the half-resolution search drops ~25% of the pixels and is ~0.5 px off)

fast:                    # dotted overrides applied when NRS_FAST=1 (command line overrides still win)
  train.steps: 20
  train.checkpoint_every: 10
