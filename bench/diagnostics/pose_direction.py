"""Does a trained model's pose network move the camera the right way? Predicted vs true relative
poses of a sequence, per context offset.

For every target frame of a sequence with true poses (``poses.txt``: a synthetic drive) and every
context offset (default the trained run's ``data.context``), the checkpoint's ``T_ctx_from_tgt``
(``NRSModel.pose`` with that offset, so the run's ``model.pose_order`` applies) is compared with the
true one: the cosine between the predicted and the true translation (1 = the right direction;
scale-free), the angle of the rotation error, and the rotation gain: the least-squares slope of the
predicted rotation (axis-angle vectors) on the true one over all frames (1 = the rotation is learned,
0 = the network predicts none, < 0 = turned the wrong way). Printed per offset: the median cosine, the
share of frames whose translation points backwards (cosine < 0), the median rotation error and true
rotation (degrees), and the gain.

    python bench/diagnostics/pose_direction.py --checkpoint results/fisheye/oracle/run/checkpoint.pt \
        --data data/synthetic/tables/fisheye_64x96_t160_v24_s0_pan8_nod3/train

Measured (docs/learning_the_ray_surface.md, "Depth collapse"): the fisheye oracle row with the
``pair`` pose order (before 2026-12-17) at step 150: seed 0 reversed at offset +1 in every frame,
seed 2 at offset -1 (the seed whose near road collapsed); with ``temporal`` neither. The finished
fisheye rows (1000 steps, ``temporal``, held-out drive) move the right way (cosine 0.997-0.999) but
do not learn the rotation: gain -0.34 to -0.04 (oracle seeds 0/1 -0.30/-0.20 at offset -1) on the
+-8 deg pan drive, where a frame turns by a median 0.75 deg (~0.4 fisheye pixel at 64x96).
The table's oracle (2000 steps) has a gain of 0.94-0.95 on the training drive and -0.25 to -0.31 held
out, with the angles at x10 (``model.pose_rotation_scale: 0.1``) 1.00-1.02 and -0.09 to -0.16: on the
held-out drive its yaw follows the pan angle (correlation -0.91 / -0.93 with the true translation's
sideways direction), the turn learned per place from one image.
With the training street driven four times (``data.synthetic.train_drives: 4``) the held-out gain is
0.75 (session 37, docs/learning_the_ray_surface.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from kornia.geometry.conversions import rotation_matrix_to_axis_angle

from nrs_lite.data import SequenceDataset
from nrs_lite.poses import rotation_angle_deg
from nrs_lite.train import load_checkpoint


def rotation_gain(pred: torch.Tensor, true: torch.Tensor) -> float:
    """Least-squares slope of predicted on true axis-angle vectors (N,3): 1 = learned, 0 = none, < 0 = reversed."""
    return float((pred * true).sum() / (true * true).sum().clamp(min=1e-12))


@torch.no_grad()
def pose_agreement(model, dataset: SequenceDataset, offsets, every: int = 1) -> dict:
    """{offset: (median cosine of the translations, share with cosine < 0, median rotation error deg,
    median true rotation deg, rotation gain)} over every ``every``-th item of ``dataset`` (built with
    ``context=offsets``)."""
    cos = {o: [] for o in offsets}
    rot_err = {o: [] for o in offsets}
    rot_true = {o: [] for o in offsets}
    axis = {o: [] for o in offsets}  # (predicted, true) axis-angle vectors
    for index in range(0, len(dataset), every):
        item = dataset[index]
        if "T_ctx_from_tgt" not in item:
            raise ValueError("expected a sequence with true poses (poses.txt, a synthetic drive), got none")
        for c, offset in enumerate(offsets):
            T = model.pose(item["image"][None], item["context"][None, c], offset)[0].double()
            true = item["T_ctx_from_tgt"][c].double()
            t, tt = T[:3, 3], true[:3, 3]
            cos[offset].append(float(t @ tt / (t.norm() * tt.norm()).clamp(min=1e-12)))
            rot_err[offset].append(rotation_angle_deg(T[:3, :3] @ true[:3, :3].T))
            rot_true[offset].append(rotation_angle_deg(true[:3, :3]))
            axis[offset].append(rotation_matrix_to_axis_angle(torch.stack([T[:3, :3], true[:3, :3]]).float()))
    out = {}
    for o in offsets:
        c = torch.tensor(cos[o])
        pred, true = torch.stack(axis[o]).double().unbind(1)  # (N,3) each
        out[o] = (float(c.median()), float((c < 0).double().mean()),
                  float(torch.tensor(rot_err[o]).median()), float(torch.tensor(rot_true[o]).median()), rotation_gain(pred, true))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", required=True, help="a sequence folder with poses.txt")
    p.add_argument("--context", type=int, nargs="+", default=None, help="context offsets (default: the run's)")
    p.add_argument("--every", type=int, default=4, help="use every n-th target frame")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    model, cfg = load_checkpoint(args.checkpoint)
    offsets = tuple(args.context or cfg["data"]["context"])
    path = Path(args.data)
    if not (path / "meta.json").is_file():
        raise SystemExit(f"--data: expected a sequence folder with meta.json, got {path}")
    dataset = SequenceDataset(path.parent, sequences=[path.name], context=offsets)
    print(f"pose order: {model.pose_order}")
    print("offset  cos(t, true t)  reversed  rotation error / true rotation (deg)  rotation gain")
    for o, (c, rev, err, true, gain) in pose_agreement(model, dataset, offsets, args.every).items():
        print(f"{o:+6d}  {c:14.3f}  {rev:8.2f}  {f'{err:.2f} / {true:.2f}':>36}  {gain:13.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
