"""Evaluate a trained model on a sequence: depth, odometry, learned rays, ray-surface stability.

``python -m nrs_lite evaluate --checkpoint C --data D [--out metrics.json] [--frames 40:60]``

writes ``metrics.json``::

    {"depth": {abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3, "kind": "range" | "z_depth"},
     "depth_constant": {...},              # median-scaled constant-depth baseline, same pixels
     "depth_z": {..., "kind": "z_depth"},  # range ground truth with true rays: the same in z-depth
     "abs_rel_vs_constant": float,         # depth abs_rel / constant abs_rel (learning: <= 0.6)
     "pose": {"snippet_ate_mean", "snippet_ate_std", "n_snippets",
              "snippet_ate_mean_odometry",                         # the drive's mean step, every step
              "trajectory_ate_rmse", "trajectory_scale"},          # where poses exist
     "rays": {mean_deg, median_deg, p95_deg},                       # where true rays exist
     "rays_aligned": {mean_deg, median_deg, p95_deg, rotation_deg}, # after a global rotation
     "ray_cv": float,                      # coefficient of variation across frames, percent
     "n_frames", "height", "width", "camera_mode", "checkpoint", "data"}

and beside it ``rays.npy`` (the learned ray surface: mean over the evaluated frames, normalised,
float32 (3,H,W)), ``trajectory.npz`` (``index``, ``gt_cam_to_world``, ``pred_cam_to_world``: the
chained frame-to-frame predictions, each run of consecutive frames started at its true first
pose) and ``samples.npz``
(a few frames: ``image``, ``gt_depth``, ``pred_depth``, ``valid``) for figures.

Protocol (the paper's, sec. 4): depth up to 80 m with per-image median scaling, evaluated in the
ground truth's own kind -- the model predicts range along its rays (eq. 7), which is converted
to z-depth with the predicted rays (``z = D * Q_z``) when the data holds z-depth; pixels outside
the camera's valid mask (e.g. the mirror's ring of a catadioptric camera) are excluded. Where the
ground truth is range and the data has its true rays, ``depth_z`` evaluates the same frames in
z-depth as KITTI's ground truth is (the paper's Table 1): the truth's ``z = D Q_z`` with the true
rays against the prediction's with its own rays, i.e. the z coordinate of each predicted 3D point
(only for forward-facing cameras, every valid true ray within 80 degrees of the axis). Under
forward motion the focal length hardly shows in the image flow, so a learned camera can be off by
a pixel aspect that the range feels (its rays' lengths differ) and z-depth does not. For a
non-central camera (the synthetic underwater port) the true range starts at each ray's own
origin while the model's starts at its single centre; that small offset counts as error. Odometry:
the pose network's ``T_{i+1 from i}`` for consecutive frames, chained, cut into 5-frame snippets
(SfMLearner ATE, :func:`nrs_lite.metrics.snippet_ate_stats`), beside the same snippets of the
"mean odometry" baseline (every step the evaluated drive's mean true step, SfMLearner's "Mean Odom.",
:func:`nrs_lite.metrics.mean_odometry_errors`), and, for the whole trajectory, the Sim(3)-aligned ATE
with evo.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

import numpy as np
import torch

from nrs_lite import metrics

N_SAMPLES = 4  # frames kept in samples.npz for figures
FORWARD_COS = math.cos(math.radians(80.0))  # depth_z only where every true ray is within 80 deg of the axis


def parse_frames(spec) -> list[int] | None:
    """``None`` | list of ints | ``"a:b"`` | ``"a:b:step"`` | ``"1,5,9"`` -> sorted list of frame indices."""
    if spec is None:
        return None
    if isinstance(spec, (list, tuple, range)):
        return sorted(int(i) for i in spec)
    text = str(spec).strip()
    try:
        if ":" in text:
            parts = [int(p) if p else None for p in text.split(":")]
            if len(parts) not in (2, 3) or parts[1] is None:
                raise ValueError
            return list(range(parts[0] or 0, parts[1], parts[2] or 1 if len(parts) == 3 else 1))
        return sorted(int(p) for p in text.split(","))
    except (TypeError, ValueError):
        raise ValueError(f"frames: expected 'a:b', 'a:b:step' or 'i,j,k', got {spec!r}") from None


def open_sequence(data, frames=None):
    """A :class:`nrs_lite.data.SequenceDataset` on one sequence folder (or a root of sequences)."""
    from nrs_lite.data import SequenceDataset

    path = Path(data)
    if not path.exists():
        raise FileNotFoundError(f"data: expected a sequence folder (with meta.json) or a root of them, got {path}")
    # context (+1,): each item brings the next frame, for the pose T_{i+1 from i}; the last frame of
    # a sequence has no successor and is not evaluated.
    return SequenceDataset(path, context=(1,), frames=parse_frames(frames))


def _model_device(model) -> torch.device:
    try:
        return next(model.parameters()).device
    except (AttributeError, StopIteration):
        return torch.device("cpu")


def _batches(dataset, batch_size):
    """Items of the dataset in its order, in batches of ``batch_size`` that never mix sequences."""
    batch = []
    for i in range(len(dataset)):
        item = dataset[i]
        if batch and item["sequence"] != batch[-1]["sequence"]:
            yield batch
            batch = []
        batch.append(item)
        if len(batch) == batch_size:
            yield batch
            batch = []
    if batch:
        yield batch


@torch.no_grad()
def evaluate_model(
    model,
    dataset,
    out_dir=None,
    batch_size: int = 4,
    min_depth: float = 1e-3,
    max_depth: float = 80.0,
    progress: bool = True,
    crop: str | None = None,
) -> dict:
    """Evaluate ``model`` (``predict(image)`` -> dict(depth, rays); ``pose(target, context)`` ->
    ``T_ctx_from_tgt``) on every item of ``dataset`` (items as :class:`nrs_lite.data.SequenceDataset`).

    Returns the metrics dict described in the module docstring; with ``out_dir`` also writes
    ``rays.npy``, ``trajectory.npz`` and ``samples.npz`` there. ``crop="garg"`` adds the Garg et
    al. crop (KITTI protocol) to the valid mask of the depth evaluation.
    """
    if crop not in (None, "garg"):
        raise ValueError(f"crop: expected None or 'garg', got {crop!r}")
    from tqdm.auto import tqdm

    if len(dataset) == 0:
        raise ValueError("dataset: expected at least one frame to evaluate, got an empty dataset")
    device = _model_device(model)
    if hasattr(model, "eval"):
        model.eval()

    depth_rows, const_rows, z_rows = [], [], []
    depth_kind = None
    angles, ray_pairs = [], []  # ray pairs kept (on CPU) for the rotation alignment
    moments = metrics.RaySurfaceMoments()
    cv_mask = None
    traj = {"index": [], "sequence": [], "gt": [], "gt_next": [], "rel": []}
    samples = {"image": [], "gt_depth": [], "pred_depth": [], "valid": []}
    shape = None

    bar = tqdm(total=len(dataset), desc="evaluate", disable=not progress, leave=False)
    for batch in _batches(dataset, batch_size):
        images = torch.stack([b["image"] for b in batch]).to(device)
        shape = tuple(images.shape[-2:])
        pred = model.predict(images)
        depth = pred["depth"].to(torch.float64)
        rays = torch.nn.functional.normalize(pred["rays"].to(torch.float64), dim=1)
        valid = torch.stack([b["valid"] for b in batch]).to(device) if "valid" in batch[0] else None
        moments.update(rays)
        if valid is not None:
            cv_mask = valid[0] if cv_mask is None else cv_mask & valid[0]

        true_rays = None
        if "rays" in batch[0]:
            true_rays = torch.stack([b["rays"] for b in batch]).to(device, torch.float64)

        if "depth" in batch[0]:
            kind = batch[0].get("depth_kind") or "range"
            if depth_kind is not None and kind != depth_kind:
                raise ValueError(f"depth_kind: expected one kind of ground truth, got {depth_kind!r} and {kind!r}")
            depth_kind = kind
            gt = torch.stack([b["depth"] for b in batch]).to(device, torch.float64)
            evaluated = depth * rays[:, 2:3] if kind == "z_depth" else depth
            pixels = valid if valid is not None else torch.ones_like(gt, dtype=torch.bool)
            if crop == "garg":
                pixels = pixels & torch.from_numpy(metrics.garg_crop_mask(*shape)).to(device)
            per = metrics.depth_errors_per_image(evaluated, gt, min_depth, max_depth, True, crop=pixels)
            depth_rows.append(per)
            const_rows.append(
                metrics.depth_errors_per_image(torch.ones_like(gt), gt, min_depth, max_depth, True, crop=pixels)
            )
            if kind == "range" and true_rays is not None and z_rows is not None:
                true_z = torch.nn.functional.normalize(true_rays, dim=1)[:, 2:3]
                if bool((true_z[pixels] >= FORWARD_COS).all()):  # z-depth needs a forward-facing camera
                    z_rows.append(
                        metrics.depth_errors_per_image(depth * rays[:, 2:3], gt * true_z, min_depth, max_depth,
                                                       True, crop=pixels)
                    )
                else:
                    z_rows = None  # a ray more than 80 deg off the axis (a fisheye): no z-depth for this data
            for j in range(min(len(batch), N_SAMPLES - len(samples["image"]))):
                samples["image"].append(images[j].float().cpu().numpy())
                samples["gt_depth"].append(gt[j, 0].float().cpu().numpy())
                samples["pred_depth"].append(evaluated[j, 0].float().cpu().numpy())
                samples["valid"].append(valid[j, 0].cpu().numpy() if valid is not None else np.ones(shape, bool))

        if true_rays is not None:
            angles.append(metrics.ray_angles_deg(rays, true_rays, mask=valid))
            if len(ray_pairs) < 16:  # the first 16 batches: plenty to estimate one global rotation
                ray_pairs.append((rays.cpu(), true_rays.cpu(), None if valid is None else valid.cpu()))

        # odometry: T_{i+1 from i} for each frame i and its successor (the item's context frame)
        if "cam_to_world" in batch[0]:
            nxt = torch.stack([b["context"][0] for b in batch]).to(device)
            t_next_from_this = model.pose(images, nxt).to(torch.float64).cpu()
            for b, t in zip(batch, t_next_from_this):
                c2w = b["cam_to_world"].to(torch.float64)
                traj["index"].append(int(b["index"]))
                traj["sequence"].append(b["sequence"])
                traj["gt"].append(c2w)
                traj["gt_next"].append(c2w @ torch.linalg.inv(b["T_ctx_from_tgt"][0].to(torch.float64)))
                traj["rel"].append(t)
        bar.update(len(batch))
    bar.close()

    result: dict = {"n_frames": len(dataset), "height": shape[0], "width": shape[1]}
    if depth_rows:
        result["depth"] = _mean_rows(depth_rows, depth_kind)
        result["depth_constant"] = _mean_rows(const_rows, depth_kind)
        result["abs_rel_vs_constant"] = result["depth"]["abs_rel"] / result["depth_constant"]["abs_rel"]
    if z_rows:
        result["depth_z"] = _mean_rows(z_rows, "z_depth")
    if traj["gt"]:
        result.update(_odometry(traj, out_dir))
    if angles:
        result["rays"] = metrics.angle_summary(np.concatenate(angles))
        pred_r = torch.cat([p for p, _, _ in ray_pairs])
        true_r = torch.cat([t for _, t, _ in ray_pairs])
        mask = None if ray_pairs[0][2] is None else torch.cat([m for _, _, m in ray_pairs])
        result["rays_aligned"] = metrics.ray_angular_error(pred_r, true_r, mask=mask, align=True)
    if moments.n >= 2:
        result["ray_cv"] = moments.cv(cv_mask)

    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        mean_rays = torch.nn.functional.normalize(moments.mean(), dim=0)
        _atomic_save(out_dir / "rays.npy", lambda f: np.save(f, mean_rays.float().cpu().numpy()))
        if samples["image"]:
            arrays = {k: np.stack(v) for k, v in samples.items()}
            _atomic_save(out_dir / "samples.npz", lambda f: np.savez_compressed(f, **arrays))
    return result


def _mean_rows(rows: list[dict], kind) -> dict:
    if not any(r["index"].numel() for r in rows):
        raise ValueError("depth: no frame of the sequence has valid ground truth within the depth range")
    out = {k: float(torch.cat([r[k].cpu() for r in rows]).mean()) for k in metrics.DEPTH_KEYS}
    out["kind"] = kind
    return out


def _odometry(traj: dict, out_dir) -> dict:
    """Chain the relative poses into trajectories (one per run of consecutive frames), score them."""
    runs = [range(r.start, r.stop) for r in metrics.consecutive_runs(traj["index"], traj["sequence"])]
    snippet_errors, gt_runs, pred_runs, index_all = [], [], [], []
    for run in runs:
        # frames i0 .. ik and ik + 1 (the last item's successor)
        gt = torch.stack([traj["gt"][k] for k in run] + [traj["gt_next"][run[-1]]]).numpy()
        pred = gt[0] @ metrics.chain_relative_poses(torch.stack([traj["rel"][k] for k in run])).numpy()
        gt_runs.append(gt)
        pred_runs.append(pred)  # each predicted run starts at the true first pose (for plots)
        index_all.extend([traj["index"][k] for k in run] + [traj["index"][run[-1]] + 1])
        if len(gt) >= 5:
            snippet_errors.append(metrics.snippet_ate_errors(gt, pred))
    gt_all, pred_all = np.concatenate(gt_runs), np.concatenate(pred_runs)
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        arrays = {"index": np.asarray(index_all), "gt_cam_to_world": gt_all, "pred_cam_to_world": pred_all}
        _atomic_save(out_dir / "trajectory.npz", lambda f: np.savez_compressed(f, **arrays))
    if not snippet_errors:
        return {}
    errors = np.concatenate(snippet_errors)
    pose = {
        "snippet_ate_mean": float(errors.mean()),
        "snippet_ate_std": float(errors.std()),
        "n_snippets": int(errors.size),
        "snippet_ate_mean_odometry": float(metrics.mean_odometry_errors(gt_runs).mean()),
    }
    if len(runs) == 1:
        ate = metrics.trajectory_ate(gt_all, pred_all, align="sim3")
        pose["trajectory_ate_rmse"] = ate["rmse"]
        pose["trajectory_scale"] = ate["scale"]
    return {"pose": pose}


def _atomic_save(path: Path, write) -> None:
    """Write through a temporary file in the same folder, then rename (never a half-written file)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
    os.replace(tmp, path)


def write_json(path, obj) -> None:
    """Atomically write ``obj`` as indented JSON."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_save(path, lambda f: f.write((json.dumps(obj, indent=2) + "\n").encode()))


def evaluate(
    checkpoint, data, out=None, frames=None, batch_size: int = 4, device=None, progress: bool = True, crop=None,
    average: bool = True,
) -> dict:
    """Load ``checkpoint`` (:func:`nrs_lite.train.load_checkpoint`), evaluate it on ``data``.

    Args:
        checkpoint: path of a training checkpoint.
        data: a sequence folder (with ``meta.json``) or a root of sequences.
        out: path of ``metrics.json`` to write (rays.npy etc. go beside it), or None.
        frames: frame indices to evaluate (list, ``"a:b"``...), e.g. the held-out frames.
        crop: ``"garg"`` for the KITTI depth protocol (Garg et al. crop), else None.
        average: a run trained with ``train.ema_decay`` is evaluated with its weight average (the
            default) or, with False, with its last weights (``"weights"`` in the result says which).
    Returns:
        the metrics dict (see the module docstring).
    """
    from nrs_lite.train import load_checkpoint

    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise FileNotFoundError(f"checkpoint: expected a checkpoint file, got {checkpoint} (not found)")
    model, config = load_checkpoint(checkpoint, average=average)
    if device is not None:
        model = model.to(device)
    dataset = open_sequence(data, frames)
    out_dir = Path(out).parent if out is not None else None
    result = evaluate_model(model, dataset, out_dir=out_dir, batch_size=batch_size, progress=progress, crop=crop)
    result["camera_mode"] = _config_get(config, "camera_mode")
    result["checkpoint"] = str(checkpoint)
    result["weights"] = model.weights
    result["data"] = str(data)
    if out is not None:
        write_json(out, result)
    return result


def _config_get(config, key):
    if isinstance(config, dict):
        if key in config:
            return config[key]
        for value in config.values():
            if isinstance(value, dict) and key in value:
                return value[key]
        return None
    return getattr(config, key, None)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m nrs_lite evaluate", description="Evaluate a checkpoint on a sequence.")
    p.add_argument("--checkpoint", required=True, help="training checkpoint (.pt)")
    p.add_argument("--data", required=True, help="sequence folder (with meta.json) or a root of sequences")
    p.add_argument("--out", default=None, help="metrics.json to write (rays.npy etc. beside it)")
    p.add_argument("--frames", default=None, help="frames to evaluate: 'a:b', 'a:b:step' or 'i,j,k' (default all)")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--device", default=None, help="cpu | cuda (default: cpu)")
    p.add_argument("--crop", default=None, choices=["garg"], help="depth crop: garg (KITTI protocol)")
    p.add_argument("--last-weights", action="store_true",
                   help="a run trained with train.ema_decay: its last weights, not their average")
    return p


def main(args_or_argv=None) -> int:
    """CLI entry point; accepts an argv list or an argparse Namespace with the same fields."""
    if isinstance(args_or_argv, argparse.Namespace):
        args = args_or_argv
    else:
        args = build_parser().parse_args(args_or_argv)
    try:
        result = evaluate(
            args.checkpoint,
            args.data,
            out=getattr(args, "out", None),
            frames=getattr(args, "frames", None),
            batch_size=getattr(args, "batch_size", 4),
            crop=getattr(args, "crop", None),
            device=getattr(args, "device", None),
            average=not getattr(args, "last_weights", False),
        )
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}")
        return 2
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
