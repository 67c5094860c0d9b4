"""How far is the softmax projection (eq. 10) from the exact one at the TRUE camera, depth and pose?

Every target pixel of the synthetic fisheye drive (``--camera``: another of bench/ray_learning.py's
drives) is lifted with its true ray and range, moved into each context frame with the true pose and
projected twice: exactly (the data's analytic camera, Kannala-Brandt for the fisheye) and with the
softmax over the true ray surface (11 x 11 windows centred on the exact match, candidates limited to
the image circle as in training). Their difference is the
projection's bias; it is what a ray kernel of that width pulls the learned rays towards. Printed
per kernel width (pitches of the true surface): the median distance, and the mean radial component
(negative = towards the image centre) per ring of exact-match radius.

    python bench/projection_bias.py [--widths 0.5 1 2 3] [--pairs 20] [--threads 1] [--camera fisheye|pinhole]

Measured (``--pairs 10``): the interior is unbiased to 0.01-0.03 px (median 0.007 px at 1 pitch,
0.034 at 2), the image circle's last pixels (29-32 px from the centre) are pulled 0.32 px (1 pitch)
/ 0.99 px (2 pitches) inwards, where the candidate mask cuts the kernel
(docs/learning_the_ray_surface.md, late update). ``--camera pinhole`` (session 33): median 0.041 px at
1 pitch, the match a little outward, +0.007 px near the centre to +0.045 px at the edges (the pinhole's
pixels get denser in angle away from its centre; 2 pitches: 0.120 px, +0.03 to +0.13).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from nrs_lite import cameras, projection

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ray_learning import drive_arguments, open_drive  # noqa: E402  (the same drive and loader)

RINGS = ((0, 10), (10, 20), (20, 26), (26, 29), (29, 32), (32, 60))


def bias(data, widths, pairs: int, window: int = 11):
    meta, images, contexts, depth, T_all, true, valid = data
    H, W = meta["height"], meta["width"]
    cam = cameras.from_meta(meta["camera"], H, W)
    rays, mask = true[:1].float(), valid[:1].bool()
    pitch = float(projection.angular_pitch(rays, mask))
    c = torch.tensor([float(meta["camera"]["cx"]), float(meta["camera"]["cy"])])
    idx = torch.linspace(0, len(depth) - 1, min(pairs, len(depth))).round().long()
    out = {}
    for w in widths:
        tau = projection.temperature_for_width(w * pitch)
        dist, radial, radius = [], [], []
        for i in idx.tolist():
            d = depth[i : i + 1].float()
            for k in range(T_all.shape[1]):
                T = T_all[i, k].float()
                X = (T[:3, :3] @ (rays * d).reshape(3, -1) + T[:3, 3:]).reshape(1, 3, H, W)
                exact, ok = cam.project(X)
                uv, ok_soft = projection.softmax_project(X, rays, tau, window=window, center=exact,
                                                         ray_mask=mask, return_valid=True)
                keep = ok & ok_soft & mask[:, 0] & (d[:, 0] > 0)
                e = uv - exact
                out_dir = exact - c
                r = out_dir.norm(dim=-1)
                dist.append(e.norm(dim=-1)[keep])
                radial.append(((e * out_dir).sum(-1) / r.clamp(min=1e-6))[keep])
                radius.append(r[keep])
        dist, radial, radius = torch.cat(dist), torch.cat(radial), torch.cat(radius)
        rings = {f"{lo}-{hi}": float(radial[(radius >= lo) & (radius < hi)].mean())
                 for lo, hi in RINGS if ((radius >= lo) & (radius < hi)).any()}
        out[w] = {"median_px": float(dist.median()), "radial_mean_px_by_ring": rings}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--widths", type=float, nargs="+", default=[0.5, 1.0, 2.0, 3.0], help="kernel widths in pitches")
    ap.add_argument("--pairs", type=int, default=20, help="target frames used (each with its contexts)")
    args = drive_arguments(ap).parse_args()
    for w, row in bias(open_drive(args), args.widths, args.pairs).items():
        rings = " ".join(f"[{k}) {v:+.3f}" for k, v in row["radial_mean_px_by_ring"].items())
        print(f"width {w:g} pitches: median |soft - exact| {row['median_px']:.3f} px; "
              f"mean radial offset by ring (px from the centre): {rings}", flush=True)


if __name__ == "__main__":
    main()
