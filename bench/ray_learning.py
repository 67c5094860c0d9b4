"""Can the ray surface be learned when depth and pose are TRUE? Angular error vs step per kernel width.

Only the ray surface is optimised (Adam): a residual grid on the dummy pinhole template, with
``--residual radial`` the learned radial camera (``model.RadialRays``) or, with ``--residual decoder``,
the paper's per-frame ray decoder with the encoder it shares with depth (``DepthRayNet``, lr 2e-4 as
in the paper unless ``--lr`` is given: each batch's rays are its images' own); depth, poses and images
are the synthetic drive's ground truth (fisheye, or ``--camera catadioptric`` / ``pinhole``), and the loss is the model's own path (window
centred on the template's flow or, with ``--center surface``, where the learned surface sees the
point; softmax projection eq. 10, warp, photometric loss with auto-mask).
This isolates the ray-surface part of NRS from depth and pose learning: it shows how fast the
rays can converge at all, and how the width of the softmax kernel changes that.

    python bench/ray_learning.py [--widths 1 2 3] [--steps 400] [--lr 0.05] [--window 11]
                                 [--center template|surface] [--init template|true]
                                 [--decay none|cosine] [--cell 8] [--levels 1]
                                 [--pitch-of template|surface] [--threads 1] [--size 64x96]
                                 [--camera fisheye|catadioptric|pinhole] [--residual grid|radial|decoder]
                                 [--mask cut|none|match] [--target photometric|rays]

``--init true`` starts from the grid closest to the true rays (least squares) instead of the
template: if the error then grows, the loss's minimum is not at the true camera (or the step size
keeps the rays from settling there); ``--decay cosine`` anneals the learning rate to 0.
``--mask`` is ``model.mask_candidates``: ``none`` (the default, how the fisheye numbers were measured)
lets every pixel be a candidate of eq. 10, ``cut`` only the drive's valid pixels (training's default),
``match`` every pixel with the matches masked. ``--target rays`` replaces the photometric loss by the
angular distance to the true rays (1 - cos, over the seen pixels): how fast the parametrisation can
reach the camera when it is told the answer, an upper bound on what the images can teach it.

Measured on the catadioptric drives (session 21, docs/learning_the_ray_surface.md), radial camera,
lr 0.02, 600 steps: with ``--mask cut`` and the default widths in template pitches (~0.44 of the
mirror's own pitch) 0.4-1.1 degrees median from step 350; with a kernel of 1 pitch of the surface
itself (as ``--pitch-of surface``, a loop on the table's 160-frame drive) 5.7 degrees with the cut mask,
3.0-3.1 with ``none`` / ``match``: the cut kernel spreads the learned camera out at the mirror's edges.
On the pinhole drive (session 33), grid residual, 1 pitch of the surface: from the true rays at lr 0.005
(cosine) they stay within 0.3 degrees median for 400 steps, so the loss's minimum is at the true camera;
from the dummy template at lr 0.05 they move towards it, 7.2 -> 4.1 degrees in 400 steps.
The paper's decoder on the fisheye drive (session 34, ``--residual decoder --widths 1 --pitch-of surface``,
lr 2e-4): told the rays (``--target rays``) it leaves the template's 38.8 degrees median for 8.4 at step 50
and 0.4 at 400; from the photometric loss with true depth and pose, 12.3 at step 50 and 9.9 at 400 (the
grid at lr 0.05: 3.9); at ``--lr 1e-3`` 8.2 at step 50 and 6.0-7.3 from step 200 (session 37). Session 39: ``--center surface``
9.5 at 400 (the window is not the floor); ``--widths 2`` 6.3-7.0 over steps 200-400, ``--widths 3``
6.5-7.9; ``--widths 2 --lr 1e-3`` 4.6-5.7 from step 250. Session 40: the same at ``--size 128x192``
(``--center surface``: 6.7-8.7 against 6.4-8.1 at 64x96) and over ``--steps 1600`` (4.8-5.9 from step
800); the error sits in the far upper half of the image. In joint training the same decoder ends
26-35 degrees off (README, fisheye table).

Prints, per width (in ray pitches), the mean / median angular error to the true rays every 50
steps, over the pixels that see a surface in some frame (sky pixels get no gradient here: their
true depth is unknown).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from nrs_lite import cameras, losses, metrics, poses, projection, warp
from nrs_lite.data import SequenceDataset
from nrs_lite.model import NRSModel
from nrs_lite.train import generate_synthetic

SPEC = {"camera": "fisheye", "size": [64, 96], "train_frames": 60, "val_frames": 0, "seed": 0,
        "pan_deg": 8.0, "nod_deg": 3.0}
CAMERAS = ("fisheye", "catadioptric", "pinhole")


def load(root: Path):
    """The drive as tensors (targets, their two contexts, true range, T_ctx_from_tgt) via SequenceDataset."""
    ds = SequenceDataset(root, context=(-1, 1))
    items = [ds[i] for i in range(len(ds))]
    stack = lambda key: torch.stack([it[key] for it in items])  # noqa: E731
    meta = json.loads((root / "meta.json").read_text())
    return (meta, stack("image"), stack("context"), stack("depth"), stack("T_ctx_from_tgt"),
            items[0]["rays"][None], items[0]["valid"][None])


def parse_size(text: str) -> list:
    """``--size HxW`` -> [H, W], both positive multiples of 32 (the depth network's strides)."""
    try:
        h, w = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HxW such as 64x96, got {text!r}") from None
    if h <= 0 or w <= 0 or h % 32 or w % 32:
        raise argparse.ArgumentTypeError(f"expected positive multiples of 32, got {h}x{w}")
    return [h, w]


def drive_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The ``--threads``, ``--camera``, ``--size`` and ``--data`` options of the benches on this drive."""
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--camera", default="fisheye", choices=CAMERAS, help="the drive's camera")
    ap.add_argument("--size", type=parse_size, default=SPEC["size"],
                    help="the drive's image size HxW (default 64x96; the same street, poses and camera)")
    ap.add_argument("--data", default=None, help="where the drive is rendered (default data/synthetic/bench_<camera>_<size>_t60_pan8_nod3)")
    return ap


def open_drive(args):
    """Set the thread count, render the drive where it is missing (resumable) and :func:`load` it."""
    torch.set_num_threads(args.threads)
    camera = getattr(args, "camera", "fisheye")
    h, w = getattr(args, "size", SPEC["size"])
    root = Path(args.data or f"data/synthetic/bench_{camera}_{h}x{w}_t60_pan8_nod3")
    generate_synthetic(root, dict(SPEC, camera=camera, size=[h, w]))
    return load(root / "train")


def surface(q0: torch.Tensor, grids) -> torch.Tensor:
    """Rays of the template + the sum of the upsampled residual grids (one grid: NRSModel with
    ``ray_residual: grid``; several: a pyramid of ever coarser cells)."""
    up = sum(F.interpolate(g, size=q0.shape[-2:], mode="bilinear", align_corners=True) for g in grids)
    return cameras.unit(q0 + up)


def fit_grid(q0: torch.Tensor, grids, true: torch.Tensor, mask: torch.Tensor, iters: int = 1500) -> None:
    """Set ``grids`` (in place) to the residual whose rays are closest to ``true`` on ``mask`` (least squares)."""
    gs = [g.detach().clone().requires_grad_(True) for g in grids]
    opt = torch.optim.Adam(gs, lr=0.02)
    for _ in range(iters):
        loss = ((surface(q0, gs) - true) ** 2).sum(1, keepdim=True)[mask].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        for g, fitted in zip(grids, gs):
            g.copy_(fitted)


MASKS = {"cut": True, "none": False, "match": "match"}  # --mask: model.mask_candidates
TARGETS = ("photometric", "rays")  # --target: what the rays learn from
DEFAULT_LR = {"grid": 0.05, "radial": 0.05, "decoder": 2e-4}  # --lr when not given


def run(width: float, steps: int, lr: float, data, cell: int = 8, batch: int = 4, seed: int = 0,
        window: int = 11, center: str = "template", init: str = "template", decay: str = "none",
        levels: int = 1, pitch_of: str = "template", residual: str = "grid", mask: str = "none",
        target: str = "photometric", every: int = 50) -> list:
    """Optimise the ray surface alone for ``steps``; rows (step, mean, median degrees off the true rays)
    every ``every`` steps and at the end."""
    meta, images, contexts, depth, T_all, true, valid = data
    H, W = images.shape[-2:]
    if target not in TARGETS:
        raise ValueError(f"target: expected one of {TARGETS}, got {target!r}")
    torch.manual_seed(seed)
    model = NRSModel({"camera_mode": "nrs_dummy", "height": H, "width": W, "camera": meta["camera"],
                      "ray_residual": residual, "ray_grid_cell": cell, "mask_candidates": MASKS[mask]})
    q0 = model.template.reshape(1, 3, H, W)
    if residual != "grid" and (init == "true" or levels != 1):
        raise ValueError(f"--residual {residual}: expected --init template and --levels 1, got {init!r} and {levels}")
    probe = torch.linspace(0, images.shape[0] - 1, 8).long()  # the frames the decoder's error is measured on
    if residual == "radial":
        params, grids = list(model.ray_radial.parameters()), None
    elif residual == "decoder":  # the ray decoder and the encoder it shares with depth (the paper's parameters)
        params, grids = list(model.depth_net.encoder.parameters()) + model.ray_parameters(), None
    else:
        grids = [model.ray_grid] + [torch.zeros(1, 3, H // (cell << k), W // (cell << k), requires_grad=True)
                                    for k in range(1, levels)]
        params = grids
    if init == "true":
        fit_grid(q0, grids, true, valid)
    opt = torch.optim.Adam(params, lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps) if decay == "cosine" else None
    pitch = float(projection.angular_pitch(model.template).nanmedian())
    temperature = projection.temperature_for_width(width * pitch)
    seen = (depth > 0).any(0, keepdim=True) & valid
    template = model._template_pinhole(torch.zeros(batch, dtype=torch.bool), batch, "cpu", torch.float32)
    candidates = None if mask == "none" else valid.expand(batch, 1, H, W)
    rows = []
    for step in range(steps + 1):
        if step % every == 0 or step == steps:
            with torch.no_grad():
                if residual == "decoder":  # per frame: the mean over the probe frames of each one's error
                    qp = model.predict(images[probe])["rays"]
                    es = [metrics.ray_angular_error(qp[i:i + 1], true, mask=seen) for i in range(len(probe))]
                    e = {k: sum(x[k] for x in es) / len(es) for k in ("mean_deg", "median_deg")}
                else:
                    e = metrics.ray_angular_error(model.ray_radial() if grids is None else surface(q0, grids),
                                                  true, mask=seen)
            rows.append((step, e["mean_deg"], e["median_deg"]))
        if step == steps:
            break
        t = torch.randint(0, images.shape[0], (batch,))
        d = depth[t]
        if residual == "decoder":
            qb = model.predict(images[t])["rays"]
        else:
            qb = (model.ray_radial() if grids is None else surface(q0, grids)).expand(batch, 3, H, W)
        if target == "rays":  # told the answer: the angular distance to the true rays where a surface is seen
            loss = (1.0 - (qb * true).sum(1, keepdim=True))[seen.expand(batch, 1, H, W)].mean()
        else:
            loss = photometric(model, template, qb, images[t], contexts[t], d, T_all[t], valid, seen, pitch,
                               temperature, pitch_of, window, center, candidates)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if sched is not None:
            sched.step()
    return rows


def photometric(model, template, q, images, contexts, depth, T, valid, seen, pitch, temperature, pitch_of,
                window, center, candidates, automask: bool = True) -> torch.Tensor:
    """The model's loss of a batch through rays ``q`` (B,3,H,W), with its true depth and poses ``T`` (B,C,4,4)."""
    B, _, H, W = q.shape
    tau = temperature
    if pitch_of == "surface":  # the width counts pitches of the surface now searched (seen pixels)
        tau = temperature * float(projection.angular_pitch(q[:1].detach(), seen)) ** 2 / pitch ** 2
    synths, masks = [], []
    for c in range(contexts.shape[1]):
        P = poses.transform_points(T[:, c], depth * q)
        if center == "surface":
            c0 = projection.surface_center(P, q.detach(), ray_mask=candidates)
        else:
            c0 = model.window_center(template, depth, T[:, c])
        uv, ok = model.project(cameras.RaySurface(q, torch.ones_like(valid.expand(B, 1, H, W))), P,
                               {"temperature": tau, "window": window}, center=c0, ray_mask=candidates)
        s, m = warp.warp(contexts[:, c], uv, ok)
        synths.append(s)
        masks.append(m)
    return losses.reprojection_loss(images, synths, masks, contexts=list(contexts.unbind(1)),
                                    target_mask=(depth > 0) & valid, automask=automask)["loss"]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--widths", type=float, nargs="+", default=[1.0, 2.0, 3.0], help="kernel widths in ray pitches")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--lr", type=float, default=None,
                    help="Adam learning rate (default 0.05 for a grid or the radial camera, 2e-4 for the decoder)")
    ap.add_argument("--window", type=int, default=11, help="association window (odd)")
    ap.add_argument("--center", default="template", choices=["template", "surface"], help="window centres")
    ap.add_argument("--init", default="template", choices=["template", "true"],
                    help="start from the template or from the grid closest to the true rays")
    ap.add_argument("--decay", default="none", choices=["none", "cosine"], help="learning-rate schedule")
    ap.add_argument("--cell", type=int, default=8, help="residual grid cell in pixels")
    ap.add_argument("--levels", type=int, default=1,
                    help="residual = sum of this many grids, cells cell * 2^k (a pyramid; 1 = one grid)")
    ap.add_argument("--pitch-of", default="template", choices=["template", "surface"],
                    help="kernel widths in pitches of the template (fixed) or of the surface at each step")
    ap.add_argument("--residual", default="grid", choices=list(DEFAULT_LR),
                    help="what is learned: a residual grid on the template, the radial camera (model.RadialRays) "
                         "or the paper's per-frame ray decoder")
    ap.add_argument("--mask", default="none", choices=list(MASKS),
                    help="model.mask_candidates: cut = valid pixels only are candidates, none = all, match = all, matches masked")
    ap.add_argument("--target", default="photometric", choices=list(TARGETS),
                    help="photometric: the model's loss with true depth and pose; rays: the true rays themselves")
    args = drive_arguments(ap).parse_args(argv)
    lr = DEFAULT_LR[args.residual] if args.lr is None else args.lr
    data = open_drive(args)
    for width in args.widths:
        t0 = time.perf_counter()
        rows = run(width, args.steps, lr, data, cell=args.cell, window=args.window, center=args.center,
                   init=args.init, decay=args.decay, levels=args.levels, pitch_of=args.pitch_of,
                   residual=args.residual, mask=args.mask, target=args.target)
        trace = " ".join(f"{s}:{m:.1f}/{md:.1f}" for s, m, md in rows)
        print(f"{args.camera}, {args.residual} rays from the {args.target} loss, mask {args.mask}: width {width:g} pitches of the {args.pitch_of}, window {args.window} on the {args.center}, from the {args.init}, lr {lr:g}"
              f" ({args.decay} decay), cell {args.cell} x {args.levels} levels: step:mean/median deg {trace}  ({time.perf_counter() - t0:.0f} s)",
              flush=True)


if __name__ == "__main__":
    main()
