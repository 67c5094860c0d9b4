"""Which way does the translation go in the first steps of training? A run's config is trained as usual
and, at the steps asked for, the pose network's translation is compared with the synthetic drive's
true one (``pose_direction.pose_agreement``: the cosine per context offset) and the depth network's
level printed (median and 5th / 95th percentiles of the last batch's predicted depth).

    python bench/diagnostics/pose_race.py --config configs/tables/fisheye/oracle.yaml \
        --out /tmp/race --steps 2 10 20 50 100 400 -- train.steps=400 data.synthetic.train_frames=60 \
        data.synthetic.val_frames=16 data.root=data/synthetic/tables/fisheye_64x96_t60_v16_s0_pan8_nod3

Measured (docs/learning_the_ray_surface.md, "Auto-masking at the start confirms the initial motion"):
the fisheye oracle of the fast profile (400 steps on 60 frames) had its translation reversed for both
contexts from step 2 on (cosine -0.96, -1.00 at 20) and never turned; without auto-masking for the
first 20 steps (``train.automask_from: 20``) it pointed the right way from step 2 (0.84, 0.98 at 20).
Session 42 ("The catadioptric radial row on a second machine"): the probe leaves the run as it is (the
same ``losses.csv`` bit for bit with and without it); the fisheye radial row with its template in
closed form (``model.ray_radial_projection=template_analytic``) had seed 0's translation reversed in
every frame over steps 50-300 and right at 400, while the catadioptric radial row's pointed the right
way from step 50.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pose_direction import pose_agreement  # noqa: E402

from nrs_lite.data import SequenceDataset  # noqa: E402
from nrs_lite.train import Trainer, load_config, prepare_data  # noqa: E402


def race(cfg: dict, steps, sequence: str = "train", every: int = 6, printer=print) -> list[dict]:
    """Train ``cfg`` from scratch; at each step in ``steps`` record {step, photometric, depth
    quantiles (5, 50, 95 %), per offset (median cosine, share reversed)}; returns the records."""
    root = prepare_data(cfg)
    offsets = tuple(cfg["data"]["context"])
    dataset = SequenceDataset(root, sequences=[sequence], context=offsets)
    wanted, records = set(int(s) for s in steps), []

    def probe(trainer, row, out):
        if trainer.step not in wanted:
            return
        model = trainer.model
        was = model.training
        model.eval()
        agree = pose_agreement(model, dataset, offsets, every=every)
        model.train(was)
        depth = out["pred"]["depth"].detach().flatten()
        q = depth.quantile(torch.tensor([0.05, 0.5, 0.95], dtype=depth.dtype))
        rec = {"step": trainer.step, "photometric": row["photometric"], "depth": [float(v) for v in q],
               "offsets": {o: (a[0], a[1]) for o, a in agree.items()}}
        records.append(rec)
        printer(f"step {rec['step']:5d}  photometric {rec['photometric']:.4f}  depth p5/50/95 "
                + "/".join(f"{v:.2f}" for v in rec["depth"]) + "  "
                + "  ".join(f"{o:+d}: cos {c:+.2f} reversed {r:.2f}" for o, (c, r) in rec["offsets"].items()))

    Trainer(cfg, resume=False, callback=probe).train()
    return records


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True)
    p.add_argument("--out", required=True, help="run folder (overwritten: the run starts from scratch)")
    p.add_argument("--steps", type=int, nargs="+", required=True, help="steps at which to probe")
    p.add_argument("--every", type=int, default=6, help="use every n-th frame of the training drive")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("overrides", nargs="*", help="dotted config overrides (after --)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = load_config(args.config, list(args.overrides) + [f"out={args.out}", "train.progress=false"])
    race(cfg, args.steps, every=args.every)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
