"""Do the association windows hold the true matches? Misses per window centre, by the ray's polar angle.

The patch-based association (paper sec. 4.3) searches each target pixel's match in a k x k window of
the context image. With the drive's TRUE rays, range and poses the true match is known (eq. 8/9's argmax
over the whole context image), so every way of placing the window can be scored by how often that match
falls outside it (Chebyshev distance > k // 2): then eq. 10 cannot find it, whatever the rays.

Window centres scored (``model.window_center``):

* ``template``  where the dummy pinhole template sees the point for the true range (the default,
  ``NRSModel.window_center``: the target pixel moved by the template's flow);
* ``pixel``     the target pixel itself (the paper's windows);
* ``surface``   where the true ray surface sees the point (``projection.surface_center``: what
  ``window_center: surface`` gives once the learned rays are right).

Printed per band of the true ray's angle from the camera axis (degrees): the pixels, the share of
misses (%) and the median distance (px) of each centre.

    python bench/diagnostics/window_coverage.py \
        --data data/synthetic/tables/catadioptric_64x96_t160_v24_s0_pan8_nod3/train [--every 4] [--window 11]

Measured (docs/learning_the_ray_surface.md, session 21): on the catadioptric table's drive (default
``--every 4``) the template's flow misses 48.5 % of the true matches at 50-60 degrees (the near road at
the mirror's inner edge), 16.7 % at 60-70, 0-1 % beyond 80; the target pixel misses 0-0.4 % everywhere,
the true surface's centre 0-0.1 %.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from nrs_lite import cameras, poses, projection
from nrs_lite.data import SequenceDataset
from nrs_lite.model import NRSModel

CENTERS = ("template", "pixel", "surface")


def coverage(sequence, window: int = 11, every: int = 4, bands=(0, 30, 50, 60, 70, 80, 90, 100, 120, 180)) -> list:
    """Rows ``(lo, hi, pixels, {centre: (miss %, median px)})`` per polar-angle band of a sequence folder
    (with meta.json, rays.npy, depth), over every ``every``-th frame and both contexts (-1, +1)."""
    if window < 1 or window % 2 == 0:
        raise ValueError(f"expected an odd window >= 1, got {window!r}")
    sequence = Path(sequence)
    if not (sequence / "rays.npy").is_file():
        raise FileNotFoundError(f"expected a rendered sequence with rays.npy in {sequence}, found none")
    ds = SequenceDataset(sequence.parent, sequences=[sequence.name], context=(-1, 1))
    items = [ds[i] for i in range(0, len(ds), every)]
    meta = json.loads((sequence / "meta.json").read_text())
    depth = torch.stack([it["depth"] for it in items])  # (N,1,H,W) true range, 0 where unknown (sky)
    N, _, H, W = depth.shape
    rays = items[0]["rays"][None].expand(N, 3, H, W)
    valid = items[0]["valid"][None].expand(N, 1, H, W).bool()
    model = NRSModel({"camera_mode": "nrs_dummy", "height": H, "width": W, "camera": meta["camera"]})
    template = model._template_pinhole(torch.zeros(N, dtype=torch.bool), N, "cpu", torch.float32)
    polar = torch.rad2deg(torch.acos(rays[:1, 2].clamp(-1, 1)))[0]  # (H,W) angle from the optical axis
    grid = cameras.pixel_grid(H, W, torch.float32, None).expand(N, H, W, 2)
    used = (depth[:, 0] > 0) & valid[:, 0]
    dist = {c: [] for c in CENTERS}
    for c in range(items[0]["context"].shape[0]):
        T = torch.stack([it["T_ctx_from_tgt"][c] for it in items])
        P = poses.transform_points(T, depth * rays)
        match = projection.argmax_project(P, rays, ray_mask=valid)  # eq. 8/9 over the whole image
        centres = {"template": model.window_center(template, depth, T), "pixel": grid,
                   "surface": projection.surface_center(P, rays, ray_mask=valid)}
        for name, centre in centres.items():
            dist[name].append((match - centre).abs().amax(-1))
    dist = {k: torch.cat(v) for k, v in dist.items()}  # (C*N,H,W): the contexts one after the other
    C = items[0]["context"].shape[0]
    used, polar = used.repeat(C, 1, 1), polar.expand(C * N, H, W)
    rows = []
    for lo, hi in zip(bands[:-1], bands[1:]):
        m = used & (polar >= lo) & (polar < hi)
        if m.any():
            rows.append((lo, hi, int(m.sum()), {k: (100.0 * float((d[m] > window // 2).float().mean()),
                                                    float(d[m].median())) for k, d in dist.items()}))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="a rendered sequence folder (meta.json, rays.npy, depth)")
    p.add_argument("--window", type=int, default=11, help="k of the k x k window (odd; the table configs: 11)")
    p.add_argument("--every", type=int, default=4, help="every n-th frame")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        rows = coverage(args.data, args.window, args.every)
    except (ValueError, FileNotFoundError) as e:
        print(f"window_coverage: {e}", file=sys.stderr)
        return 2
    print(f"true matches outside a {args.window}x{args.window} window, per polar angle of the true ray "
          f"(miss % / median distance px)")
    print("  polar (deg)   pixels  " + "  ".join(f"{c:>16}" for c in CENTERS))
    for lo, hi, n, res in rows:
        print(f"  {lo:4d}-{hi:<4d}  {n:9d}  " + "  ".join(f"{res[c][0]:7.1f} % {res[c][1]:5.1f}" for c in CENTERS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
