"""Which part of the predicted motion makes the snippet ATE? The error split into rotation, translation
direction and translation length.

Reads the ``trajectory.npz`` that evaluation writes (``gt_cam_to_world``, ``pred_cam_to_world`` (N,4,4)
and ``index``, the frame numbers: a jump starts a new run, as in ``nrs_lite.evaluate._odometry``). Every
predicted frame-to-frame step ``S_i = inv(pred_i) @ pred_{i+1}`` is mixed with the true step
``G_i = inv(gt_i) @ gt_{i+1}``: one or more of its parts (the rotation, the unit direction of the
translation, the translation's length) are taken from the truth, the mixed steps are chained again from
the run's first predicted pose and scored with the 5-frame snippet ATE (``nrs_lite.metrics``, SfMLearner
convention: the least-squares scale of each snippet absorbs a uniform length error). Printed per mix: the
snippet ATE mean and, over the mixed steps, the median angle between their translation and the true one
and the median rotation error (degrees). A mix that brings the ATE near 0 names the part that was wrong.

    python bench/diagnostics/ate_parts.py results/catadioptric/oracle [more row folders or trajectory.npz ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from nrs_lite.metrics import consecutive_runs, snippet_ate_errors
from nrs_lite.poses import rotation_angle_deg

MIXES = {  # name: (rotation, direction, length) taken from the truth
    "predicted": (False, False, False),
    "true rotation": (True, False, False),
    "true direction": (False, True, False),
    "true length": (False, False, True),
    "true rotation + direction": (True, True, False),
    "true rotation + length": (True, False, True),
}


def _steps(c2w: np.ndarray) -> np.ndarray:
    return np.linalg.inv(c2w[:-1]) @ c2w[1:]


def _unit(t: np.ndarray) -> np.ndarray:
    return t / np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-12)


def mixed_trajectory(gt, pred, rotation=False, direction=False, length=False) -> np.ndarray:
    """The predicted trajectory (one run, cam_to_world (N,4,4)) with the chosen parts of every step taken
    from the true one, chained again from ``pred[0]``."""
    gt, pred = np.asarray(gt, np.float64), np.asarray(pred, np.float64)
    S, G = _steps(pred), _steps(gt)
    M = S.copy()
    if rotation:
        M[:, :3, :3] = G[:, :3, :3]
    t, tt = S[:, :3, 3], G[:, :3, 3]
    M[:, :3, 3] = _unit(tt if direction else t) * np.linalg.norm(tt if length else t, axis=-1, keepdims=True)
    out = [pred[0]]
    for m in M:
        out.append(out[-1] @ m)
    return np.stack(out)


def step_errors(gt, traj) -> tuple[np.ndarray, np.ndarray]:
    """Per step of one run: the angle (deg) between the translation of ``traj``'s step and the true one,
    and the rotation error (deg) of the step."""
    S, G = _steps(np.asarray(traj, np.float64)), _steps(np.asarray(gt, np.float64))
    cos = np.clip((_unit(S[:, :3, 3]) * _unit(G[:, :3, 3])).sum(-1), -1, 1)
    rot = [rotation_angle_deg(torch.from_numpy(s[:3, :3] @ g[:3, :3].T)) for s, g in zip(S, G)]
    return np.degrees(np.arccos(cos)), np.asarray(rot)


def parts(gt, pred, index=None, with_steps: bool = False) -> dict:
    """{mix name: snippet ATE mean} (see ``MIXES``) over the runs of ``index`` with >= 5 frames; with
    ``with_steps`` {mix name: (ATE mean, median direction error deg, median rotation error deg)}."""
    gt, pred = np.asarray(gt, np.float64), np.asarray(pred, np.float64)
    runs = [slice(0, len(gt))] if index is None else consecutive_runs(index)
    runs = [r for r in runs if r.stop - r.start >= 5]
    if not runs:
        raise ValueError(f"trajectory: expected a run of at least 5 consecutive frames, got {len(gt)} frames")
    out = {}
    for name, mix in MIXES.items():
        trajs = [(gt[r], mixed_trajectory(gt[r], pred[r], *mix)) for r in runs]
        out[name] = float(np.concatenate([snippet_ate_errors(g, m) for g, m in trajs]).mean())
        if with_steps:
            direction, rot = (np.concatenate(e) for e in zip(*(step_errors(g, m) for g, m in trajs)))
            out[name] = (out[name], float(np.median(direction)), float(np.median(rot)))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("paths", nargs="+", help="trajectory.npz files or run folders that contain one")
    args = p.parse_args(argv)
    for arg in args.paths:
        path = Path(arg) / "trajectory.npz" if Path(arg).is_dir() else Path(arg)
        if not path.is_file():
            print(f"{arg}: expected a trajectory.npz or a run folder with one, got no such file", file=sys.stderr)
            return 2
        with np.load(path) as f:
            if not {"gt_cam_to_world", "pred_cam_to_world"} <= set(f.files):
                print(f"{path}: expected arrays gt_cam_to_world and pred_cam_to_world, got {sorted(f.files)}",
                      file=sys.stderr)
                return 2
            try:
                table = parts(f["gt_cam_to_world"], f["pred_cam_to_world"], f["index"] if "index" in f.files else None,
                              with_steps=True)
            except ValueError as e:
                print(f"{path}: {e}", file=sys.stderr)
                return 2
        print(f"{path}\n{'mix':<26}  snippet ATE  direction error (deg)  rotation error (deg)")
        for name, (ate, direction, rot) in table.items():
            print(f"{name:<26}  {ate:11.4f}  {direction:21.2f}  {rot:20.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
