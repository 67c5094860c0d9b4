"""Does a trained model's warp use its depth? Its photometric loss with the predicted depth against
the same loss with every pixel at ``model.max_depth`` (no parallax: the warp is the rotation alone).

For a checkpoint and training frames (or, with ``--sequence``, another drive of its data folder),
the model's own loss (eq. 4's photometric term, eq. 5's minimum over the contexts, auto-masking as
trained; schedule values of the checkpoint's step) is evaluated three times: with the predicted
depth, with the far depth everywhere, and with the data's true range rescaled to the prediction's
median (synthetic drives). A healthy run explains the motion with depth
(``far / predicted`` well above 1: 1.86 for the finished pinhole PH-K row); a ratio near or below 1
means the camera, pose and depth have found a warp that parallax does not improve, and the depth
drifts to ``max_depth`` until its sigmoid saturates (the trainer's warning "predicts ... at every
pixel"). Printed: the three losses and the ratio. With ``model.depth_normalization: mean_inverse``
the loss rescales every depth map to a mean inverse depth of 1, so "far" becomes a constant depth
there: the ratio then tells how much the depth's structure, not its parallax, explains.

    python bench/diagnostics/depth_use.py --checkpoint results/pinhole/nrs_dummy/run/checkpoint.pt
    python bench/diagnostics/depth_use.py --checkpoint ... --sequence val   # the held-out drive instead

Measured (docs/learning_the_ray_surface.md, "The pinhole RS-L row's depth went to max_depth"):
the pinhole table's RS-L row (seed 0, ``pose_order: temporal``, PyTorch's PoseNet init) at steps
100 / 200 / 250: far / predicted 0.94 / 1.03 / 1.01 (PH-K at 1000: 1.86); its translation was
reversed for both contexts from step 50 on (``pose_direction.py``), and the depth saturated at
step ~300.
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

import torch

from nrs_lite.schedules import TrainingSchedules
from nrs_lite.train import _collate, load_checkpoint, make_datasets


@contextlib.contextmanager
def depth_replaced(model, inv_depth_of):
    """Within the block ``model.depth_net`` returns ``inv_depth_of(image, inv_depth list)`` as its
    inverse depth (None: the prediction unchanged)."""
    forward = model.depth_net.forward

    def patched(image):
        out = forward(image)
        if inv_depth_of is not None:
            out["inv_depth"] = inv_depth_of(image, out["inv_depth"])
            out["depth"] = [1.0 / d for d in out["inv_depth"]]
        return out

    model.depth_net.forward = patched
    try:
        yield model
    finally:
        model.depth_net.forward = forward


def schedule_values(checkpoint: dict) -> dict:
    """The schedules' values at a training checkpoint's step."""
    cfg = checkpoint["config"]
    state = checkpoint["schedules"]
    s = cfg["schedules"]
    sched = TrainingSchedules(state["total_steps"], s["lambda_r"], s["temperature"], s["window"], s["coarse_until"],
                              pitch=state["config"].get("pitch"),
                              ray_temperature_pitches=s.get("ray_temperature_pitches"),
                              surface_centers_from=s.get("surface_centers_from"))
    return sched.at(int(state["step"]))


@torch.no_grad()
def depth_use(model, batch: dict, sched: dict, offsets, automask: bool = True) -> dict:
    """Photometric loss of ``batch`` (a collated training batch) with the predicted depth
    (``predicted``), every pixel at ``model.depth_net.max_depth`` (``far``) and, when the batch has
    true range (``depth_kind`` range), that range rescaled to the predicted median (``true``)."""
    model.eval()
    far = 1.0 / model.depth_net.max_depth

    def loss(inv_depth_of):
        with depth_replaced(model, inv_depth_of):
            out = model(batch["image"], batch["context"], sched, target_mask=batch.get("valid"),
                        automask=automask, context_offsets=tuple(offsets))
        return out["photometric"]

    result = {"predicted": loss(None), "far": loss(lambda image, inv: [torch.full_like(i, far) for i in inv])}
    if "depth" in batch and all(k == "range" for k in batch["depth_kind"]):
        true = batch["depth"].reshape(-1, 1, *batch["image"].shape[-2:]).float()
        lo, hi = model.depth_net.min_depth, model.depth_net.max_depth

        def rescaled(image, inv):
            t = 1.0 / true.clamp(lo, hi)
            return [t * (inv[0].flatten(1).median(1).values / t.flatten(1).median(1).values).view(-1, 1, 1, 1)]

        result["true"] = loss(rescaled)
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--frames", type=int, default=16, help="frames in the batch (spread over the training frames or --sequence)")
    p.add_argument("--sequence", default=None,
                   help="evaluate on this sequence of the data folder (e.g. val, the held-out drive); default: the training frames")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    path = Path(args.checkpoint)
    model, cfg = load_checkpoint(path)
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    if "schedules" not in checkpoint:
        raise SystemExit(f"--checkpoint: expected a training checkpoint with its schedules, got {path}")
    if args.sequence is not None:
        cfg["data"]["train_sequences"] = [args.sequence]
    dataset = make_datasets(cfg, Path(cfg["data"]["root"]))[0]
    every = max(1, len(dataset) // args.frames)
    batch = _collate([dataset[i] for i in range(0, len(dataset), every)][: args.frames])
    result = depth_use(model, batch, schedule_values(checkpoint), cfg["data"]["context"],
                       automask=bool(cfg["train"].get("automask", True)))
    print(f"step {checkpoint['step']} ({args.sequence or 'training frames'}): photometric loss, predicted depth {result['predicted']:.4f}, "
          f"every pixel at max_depth {result['far']:.4f}"
          + (f", true range rescaled {result['true']:.4f}" if "true" in result else "")
          + f"; far / predicted {result['far'] / result['predicted']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
