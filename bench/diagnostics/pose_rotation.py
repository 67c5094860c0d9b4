"""Can the pose network learn the drive's rotation when everything else is true? PoseNet alone is
trained from the photometric loss (eq. 4-5, the model's softmax projection, eq. 10) with the drive's
true range and true camera (its rays), so nothing but the pose network can explain the motion;
``--given translation`` also hands it the true translation, so only the rotation is left to learn.
Printed every ``--every`` steps, per context offset over all frames of the drive: the rotation gain
(least-squares slope of the predicted axis-angle vectors on the true ones: 1 = learned, 0 = none),
the median rotation error, and the median cosine and length ratio of the translation against the true
one (with ``--given translation`` these are of PoseNet's own, unused translation).

    python bench/diagnostics/pose_rotation.py --steps 600                      # 64x96 fisheye drive
    python bench/diagnostics/pose_rotation.py --steps 600 --given translation
    python bench/diagnostics/pose_rotation.py --steps 600 --depth-scale 0.01   # the translation PoseNet starts at
    python bench/diagnostics/pose_rotation.py --steps 400 --depth-scale 0.01 --no-automask [--pose-net split]
    python bench/diagnostics/pose_rotation.py --steps 400 --depth-scale 0.01 --rotation-scale 0.1 [--no-automask]

The question behind it (docs/learning_the_ray_surface.md, "The pose network's rotation and the
paper's decoder"): in joint training no model here learns the +-8 deg look-around's rotation (a frame turns
by a median 0.75 deg, ~0.4 pixel of the 64x96 fisheye), and with the true rotation the paper's decoder
learns the fisheye (38.6 -> 13.7 deg). Whether the pose network cannot see the turn at this
resolution or the learned depth explains it away decides where a fix belongs.

Measured (the 60-frame drive, seed 0; docs, same section): handed the translation, PoseNet learns
the rotation by step 100 (gain 0.99, error 0.16 of 0.93 deg). Learning both, it does not: metric
scene, gain -0.34 and error 5.72 deg at step 800 (its translation x0.10 of the true length); scene
x0.01 without auto-masking, translation right (cosine 0.999) and gain 0.03 at step 400, the
symptom of joint training. With ``--pose-net split`` in that setting: gain 0.84, error 0.30 deg at 400
(in joint training the split network's gain stays at 0.01-0.06). ``--rotation-scale 0.1``
(``model.pose_rotation_scale``, the angles x10 from the same initial turn), scene x0.01: gain 0.71 at
step 400 with auto-masking (0.60 at the shared scale), 0.10 without (0.03); docs, "The rotation's
output scale".
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from kornia.geometry.conversions import rotation_matrix_to_axis_angle

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from pose_direction import rotation_gain  # noqa: E402
from ray_learning import SPEC, load, photometric  # noqa: E402

from nrs_lite import poses, projection  # noqa: E402
from nrs_lite.model import NRSModel  # noqa: E402
from nrs_lite.train import generate_synthetic  # noqa: E402

GIVEN = ("nothing", "translation")
OFFSETS = (-1, 1)


def rotation_report(model, images, contexts, T_true) -> dict:
    """{offset: (gain, median rotation error deg, median true rotation deg, median translation cosine,
    median ratio of the predicted translation's length to the true one's)}."""
    out = {}
    with torch.no_grad():
        for c, offset in enumerate(OFFSETS):
            T = torch.cat([model.pose(images[i:i + 8], contexts[i:i + 8, c], offset) for i in range(0, len(images), 8)]).double()
            true = T_true[:, c].double()
            pred_v = rotation_matrix_to_axis_angle(T[:, :3, :3].float().contiguous()).double()
            true_v = rotation_matrix_to_axis_angle(true[:, :3, :3].float().contiguous()).double()
            gain = rotation_gain(pred_v, true_v)
            err = torch.tensor([poses.rotation_angle_deg(a @ b.T) for a, b in zip(T[:, :3, :3], true[:, :3, :3])])
            rot = torch.tensor([poses.rotation_angle_deg(b) for b in true[:, :3, :3]])
            t, tt = T[:, :3, 3], true[:, :3, 3]
            cos = (t * tt).sum(1) / (t.norm(dim=1) * tt.norm(dim=1)).clamp(min=1e-12)
            ratio = t.norm(dim=1) / tt.norm(dim=1).clamp(min=1e-12)
            out[offset] = (gain, float(err.median()), float(rot.median()), float(cos.median()), float(ratio.median()))
    return out


def run(data, steps: int, given: str = "nothing", lr: float = 2e-4, batch: int = 4, seed: int = 0,
        width: float = 1.0, window: int = 11, every: int = 100, depth_scale: float = 1.0, automask: bool = True,
        pose_net: str | None = None, rotation_scale: float | None = None, printer=print) -> list:
    """Train PoseNet alone for ``steps``; rows (step, {offset: rotation_report tuple}) every ``every`` steps.

    ``depth_scale`` multiplies the true range and translation (the same scene, smaller): PoseNet's
    output starts near zero (x 0.01), so a metric translation of ~0.75 m a frame takes it many steps
    to reach, while at scale 0.01 the translation is where the untrained network already is."""
    if given not in GIVEN:
        raise ValueError(f"given: expected one of {GIVEN}, got {given!r}")
    meta, images, contexts, depth, T_all, true, valid = data
    if depth_scale <= 0:
        raise ValueError(f"depth_scale: expected a positive factor, got {depth_scale}")
    depth, T_all = depth * depth_scale, T_all.clone()
    T_all[..., :3, 3] *= depth_scale
    H, W = images.shape[-2:]
    torch.manual_seed(seed)
    model = NRSModel({"camera_mode": "nrs_dummy", "height": H, "width": W, "camera": meta["camera"],
                      "pose_order": "temporal", "pose_net": pose_net,
                      "pose_rotation_scale": rotation_scale})
    nets = [model.pose_net] + ([model.rot_net] if model.rot_net is not None else [])
    opt = torch.optim.Adam([p for net in nets for p in net.parameters()], lr=lr)
    seen = (depth > 0).any(0, keepdim=True) & valid
    pitch = float(projection.angular_pitch(true, seen).nanmedian())
    temperature = projection.temperature_for_width(width * pitch)
    rows = []
    for step in range(steps + 1):
        if step % every == 0 or step == steps:
            model.eval()
            rep = rotation_report(model, images, contexts, T_all)
            rows.append((step, rep))
            printer(f"{step:5d}  " + "  ".join(f"{o:+d}: gain {g:5.2f}  rot err {e:4.2f} / {r:4.2f} deg  cos t {c:5.3f}  |t| x{n:.3f}"
                                            for o, (g, e, r, c, n) in rep.items()))
        if step == steps:
            break
        model.train()
        t = torch.randint(0, images.shape[0], (batch,))
        Ts = [model.pose(images[t], contexts[t, c], o) for c, o in enumerate(OFFSETS)]
        if given == "translation":
            Ts = [poses._from_rt(T[:, :3, :3], T_all[t, c, :3, 3]) for c, T in enumerate(Ts)]
        q = true.expand(batch, 3, H, W)
        loss = photometric(model, None, q, images[t], contexts[t], depth[t], torch.stack(Ts, 1), valid, seen,
                           pitch, temperature, "template", window, "surface", None, automask=automask)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--given", default="nothing", choices=GIVEN, help="true parts of the pose handed to the warp")
    ap.add_argument("--lr", type=float, default=2e-4)
    ap.add_argument("--every", type=int, default=100)
    ap.add_argument("--depth-scale", type=float, default=1.0,
                    help="scale of the true range and translation (0.01: the translation PoseNet's output starts at)")
    ap.add_argument("--size", type=int, nargs=2, default=[64, 96], metavar=("H", "W"))
    ap.add_argument("--camera", default="fisheye", choices=("fisheye", "catadioptric", "pinhole"))
    ap.add_argument("--pan", type=float, default=8.0, help="look-around yaw amplitude (deg); nod = 3/8 of it")
    ap.add_argument("--pose-net", default=None, choices=["split"],
                    help="model.pose_net: split = the rotation from a second PoseNet (default: one network)")
    ap.add_argument("--rotation-scale", type=float, default=None,
                    help="model.pose_rotation_scale: the output scale of PoseNet's angles (default: 0.01, the translation's)")
    ap.add_argument("--no-automask", action="store_true", help="every pixel counts (default: monodepth2's auto-masking, as in training)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--data", default=None, help="where the drive is rendered (default data/synthetic/bench_<camera>_<H>x<W>_t60_pan<p>)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    H, W = args.size
    spec = dict(SPEC, camera=args.camera, size=[H, W], pan_deg=args.pan, nod_deg=args.pan * 3 / 8)
    root = Path(args.data or f"data/synthetic/bench_{args.camera}_{H}x{W}_t60_pan{args.pan:g}")
    generate_synthetic(root, spec)
    print(f"{args.camera} {H}x{W}, pan {args.pan:g} deg, given {args.given}, lr {args.lr:g}, depth scale {args.depth_scale:g}, "
          f"auto-masking {'off' if args.no_automask else 'on'}, pose net {args.pose_net or 'one'}, "
          f"rotation scale {args.rotation_scale or 0.01:g}")
    run(load(root / "train"), args.steps, args.given, args.lr, every=args.every, depth_scale=args.depth_scale,
        automask=not args.no_automask, pose_net=args.pose_net, rotation_scale=args.rotation_scale)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
