"""Where in the image does a trained model's depth fail? Abs Rel and ray error per image block.

For every frame of a held-out sequence the checkpoint's depth is median-scaled as in the
evaluation (per image, over the valid pixels within 1e-3..80 m, then clamped), and its absolute
relative error is averaged per block of a rows x cols grid over all frames (pixel-weighted, valid
pixels only; "-" = a block with none, e.g. outside a fisheye's image circle). Beside it: the mean
angle between the predicted and the true rays per block (valid pixels only).

    python bench/diagnostics/depth_by_region.py --checkpoint results/fisheye/nrs_radial/run/checkpoint.pt \
        --data data/synthetic/tables/fisheye_64x96_t160_v24_s0_pan8_nod3/val [--blocks 4 6]

Measured (docs/learning_the_ray_surface.md, update 2026-12-16): the fisheye radial row whose rays
reach 1.9 degrees has Abs Rel 2-3.7 in the bottom row of blocks (the near road) and 0.16-0.49
above it; the decoder row (rays at the template) 0.29-0.43 there.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from nrs_lite import metrics
from nrs_lite.evaluate import open_sequence
from nrs_lite.train import load_checkpoint


def block_means(values: np.ndarray, mask: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """(H,W) sums of ``values`` and counts of ``mask`` -> (rows, cols) means per block (nan if empty);
    the blocks split H and W as evenly as numpy.array_split does."""
    out = np.full((rows, cols), np.nan)
    for i, ys in enumerate(np.array_split(np.arange(values.shape[0]), rows)):
        for j, xs in enumerate(np.array_split(np.arange(values.shape[1]), cols)):
            n = mask[np.ix_(ys, xs)].sum()
            if n:
                out[i, j] = values[np.ix_(ys, xs)].sum() / n
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", required=True, help="a sequence folder with depth (and rays.npy for the ray error)")
    p.add_argument("--blocks", type=int, nargs=2, default=(4, 6), metavar=("ROWS", "COLS"))
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    model, _ = load_checkpoint(args.checkpoint)
    dataset = open_sequence(args.data)
    err = cnt = ang = ang_cnt = None
    with torch.no_grad():
        for i in range(len(dataset)):
            item = dataset[i]
            pred = model.predict(item["image"][None])
            depth = pred["depth"][0, 0].double().numpy()
            gt = item["depth"][0].double().numpy()
            valid = item["valid"][0].numpy().astype(bool) if "valid" in item else np.ones_like(gt, bool)
            ok = valid & (gt > 1e-3) & (gt < 80.0)
            # the evaluation's own median scaling (nrs_lite.metrics), then its clamp
            scale = float(metrics.depth_errors_per_image(depth[None], gt[None], crop=valid[None])["scale"][0])
            scaled = np.clip(depth * scale, 1e-3, 80.0)
            e = np.where(ok, np.abs(scaled - gt) / np.maximum(gt, 1e-3), 0.0)
            err = e if err is None else err + e
            cnt = ok.astype(float) if cnt is None else cnt + ok
            if "rays" in item:
                q = torch.nn.functional.normalize(pred["rays"][0].double(), dim=0).numpy()
                cos = np.clip((q * item["rays"].double().numpy()).sum(0), -1.0, 1.0)
                a = np.where(valid, np.degrees(np.arccos(cos)), 0.0)
                ang = a if ang is None else ang + a
                ang_cnt = valid.astype(float) if ang_cnt is None else ang_cnt + valid
    rows, cols = args.blocks
    tables = [("Abs Rel per block (top row first)", block_means(err, cnt, rows, cols))]
    if ang is not None:
        tables.append(("ray error per block (deg)", block_means(ang, ang_cnt, rows, cols)))
    for title, table in tables:
        print(title)
        for line in table:
            print("  " + " ".join("     -" if np.isnan(v) else f"{v:6.2f}" for v in line))
    print(f"Abs Rel over all valid pixels (pixel-weighted): {err.sum() / max(cnt.sum(), 1):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
