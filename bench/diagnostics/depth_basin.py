"""How well does the photometric loss observe depth in one image region? Its value as that region's
true depth is scaled.

With the data's true camera, depth and poses (synthetic drives), the loss of eq. 4's photometric term
(eq. 5, minimum over the two context frames, monodepth2 auto-masking; sec. 3.1) is evaluated while
the true range inside a region is multiplied by a factor k (the rest of the image keeps its true
depth). The loss's minimum sits at k = 1; how fast it rises around it is the basin a training run
must start in, and a second dip at large k (a far, nearly static surface, as good as not warping) is
the local minimum that auto-masking hides: pixels whose warp loses against the unwarped context are
dropped from the loss and get no gradient at all. Printed per factor, over the region's valid
pixels with ground truth: the median photometric error, the mean of min(error, identity error) (what the auto-masked
loss sees), and the share of pixels where the warp beats the identity (the mask).

With ``--checkpoint`` a trained model's camera (closed-form projection: pinhole, oracle, radial) takes
the true camera's place, the true range laid along its rays; with ``--own`` as well its depth and
poses, the factor scaling the model's own depth: is the model at the bottom of its own loss, and is
that bottom as deep as the truth's?

    python bench/diagnostics/depth_basin.py \
        --data data/synthetic/tables/fisheye_64x96_t160_v24_s0_pan8_nod3/train [--region 0.75 1 0.17 0.83] \
        [--checkpoint results/fisheye/nrs_radial/run/checkpoint.pt [--own]]

Measured (docs/learning_the_ray_surface.md, "Depth collapse of one seed in three"), the fisheye
table's training drive, near road (the bottom quarter, middle two thirds): median error 0.006 at
k = 1, 0.029 at 1.25, 0.048-0.055 at 1.6-8 and 0.036 at 100, against 0.033 for the unwarped
context: a basin of about +-25 % and a far minimum as good as identity. With ``--own`` (session 28,
"The radial camera's road is a second minimum"): the full run's fisheye radial and oracle models both
sit at k = 1 with the road's median error 0.0059 and 0.0064 against the truth's 0.0058, though the
radial model's road is 10-12 % farther (relative to the image) than the oracle's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from nrs_lite import cameras, losses, poses, warp
from nrs_lite.data import SequenceDataset
from nrs_lite.train import load_checkpoint

FACTORS = (0.5, 0.8, 1.0, 1.25, 1.6, 2.5, 4.0, 8.0, 100.0)


def region_mask(height: int, width: int, rows, cols) -> torch.Tensor:
    """(1,1,H,W) bool: the rows/cols fractions [a, b) of the image."""
    r0, r1 = (round(f * height) for f in rows)
    c0, c1 = (round(f * width) for f in cols)
    if not (0 <= r0 < r1 <= height and 0 <= c0 < c1 <= width):
        raise ValueError(f"--region: expected fractions 0 <= top < bottom <= 1 and 0 <= left < right <= 1, "
                         f"got rows {rows} and cols {cols}")
    m = torch.zeros(1, 1, height, width, dtype=torch.bool)
    m[..., r0:r1, c0:c1] = True
    return m


@torch.no_grad()
def basin(dataset: SequenceDataset, region: torch.Tensor, factors=FACTORS, every: int = 5, alpha: float = 0.85,
          model=None, own: bool = False):
    """{factor: (median error, mean min(error, identity), share won by the warp)} and the identity's
    median error, over ``region``'s valid pixels of every ``every``-th item of ``dataset``.

    With a trained ``model`` (an NRSModel) its camera of each frame (rays and projection; a radial
    camera in closed form) replaces the true one, the true range laid along the learned rays; with
    ``own`` also its depth and poses: the factor then scales the model's own depth, so a minimum at
    k = 1 says the model sits at the bottom of its own loss."""
    seq = dataset.sequences[dataset.items[0][0]]
    if seq.depth_kind != "range":
        raise ValueError(f"expected range depth (meta.json 'depth': 'range'), got {seq.depth_kind!r}")
    H, W = seq.size
    true_cam = cameras.from_meta(seq.meta["camera"], H, W)  # one camera for every frame
    errs = {k: [] for k in factors}
    seen = {k: [] for k in factors}
    won = {k: [] for k in factors}
    idents = []
    for index in range(0, len(dataset), every):
        item = dataset[index]
        if "depth" not in item or "T_ctx_from_tgt" not in item:
            raise ValueError("expected a sequence with depth/ and poses.txt (a synthetic drive), got neither")
        image, ctx = item["image"][None], item["context"][None]
        valid = item["valid"][None].bool() if "valid" in item else torch.ones(1, 1, H, W, dtype=torch.bool)
        sel = region & valid & (item["depth"][None] > 0)  # (no ground truth: sky)
        contexts = list(ctx.unbind(1))
        cam, depth0, Ts = true_cam, item["depth"][None], list(item["T_ctx_from_tgt"][:, None])
        if model is not None:
            pred = model.predict(image, radial_analytic=True)
            if isinstance(pred["camera"], cameras.RaySurface):
                raise ValueError("--checkpoint: expected a camera that projects in closed form (pinhole, oracle, "
                                 "radial), got a per-pixel ray surface")
            cam = pred["camera"]
            if own:
                depth0 = pred["depth"]
                Ts = [model.pose(image, c, offset) for c, offset in zip(contexts, dataset.context)]
        rays = cam.rays()
        ident = torch.cat([losses.photometric_error(image, c, alpha) for c in contexts], 1).min(1, keepdim=True)[0]
        idents.append(ident[sel])
        for k in factors:
            depth = torch.where(region, depth0 * k, depth0)
            synths, masks = [], []
            for c, T in zip(contexts, Ts):
                uv, projected = cam.project(poses.transform_points(T, depth * rays))
                s, m = warp.warp(c, uv, projected)
                synths.append(s)
                masks.append(m)
            rep = losses.reprojection_loss(image, synths, masks, contexts=contexts, target_mask=valid, alpha=alpha)
            e, i = rep["per_pixel"][sel], ident[sel]
            synthesized = e < 1e3  # pixels some context could synthesize
            errs[k].append(e[synthesized])
            seen[k].append(torch.minimum(e, i)[synthesized])
            won[k].append(rep["automask"][sel].float())
    out = {k: (float(torch.cat(errs[k]).median()), float(torch.cat(seen[k]).mean()), float(torch.cat(won[k]).mean()))
           for k in factors}
    return out, float(torch.cat(idents).median())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="a sequence folder with depth/, poses.txt and an analytic camera in meta.json")
    p.add_argument("--region", type=float, nargs=4, default=(0.75, 1.0, 1 / 6, 5 / 6),
                   metavar=("TOP", "BOTTOM", "LEFT", "RIGHT"), help="image fractions (default: the near road)")
    p.add_argument("--factors", type=float, nargs="+", default=FACTORS)
    p.add_argument("--every", type=int, default=5, help="use every n-th frame")
    p.add_argument("--checkpoint", help="a trained model whose learned camera replaces the true one")
    p.add_argument("--own", action="store_true", help="with --checkpoint: the model's own depth and poses too")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.own and not args.checkpoint:
        p.error("--own: expected --checkpoint too (the model whose depth and poses to use), got none")
    model = load_checkpoint(args.checkpoint)[0] if args.checkpoint else None
    path = Path(args.data)
    dataset = SequenceDataset(path.parent, sequences=[path.name], context=(-1, 1))
    H, W = dataset.sequences[path.name].size
    table, ident = basin(dataset, region_mask(H, W, args.region[:2], args.region[2:]), args.factors, args.every,
                         model=model, own=args.own)
    print(f"region rows {args.region[0]:.2f}-{args.region[1]:.2f}, cols {args.region[2]:.2f}-{args.region[3]:.2f}; "
          f"unwarped context (identity): median error {ident:.4f}")
    print("  depth x   median error   mean min(error, identity)   warp beats identity")
    for k, (med, seen, won) in table.items():
        print(f"  {k:7g}   {med:12.4f}   {seen:25.4f}   {won:19.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
