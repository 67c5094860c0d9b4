"""Evaluation metrics: depth (Eigen / monodepth2), odometry (snippet and full-trajectory ATE),
ray surfaces (angular error to the true rays, frame-to-frame stability).

Conventions (see DESIGN.md): maps are channel-first, depth maps (B,1,H,W); rays (B,3,H,W) unit
vectors in the OpenCV camera frame (x right, y down, z forward); poses are 4x4 ``cam_to_world``
matrices for trajectories. "depth" of a ray camera is the range along the ray; ``z_depth`` is the
z coordinate. :func:`depth_metrics` evaluates whatever map it is given and records which one in
``"kind"`` when told. Every function accepts torch tensors or numpy arrays.

The paper (sec. 4) reports, for depth, Abs Rel, Sq Rel, RMSE and delta<1.25 up to 80 m with per-image
median scaling (Tables 1, 2); for odometry the ATE over 5-frame snippets with the scale alignment of
Zhou et al. (SfMLearner, Table 3 and the OmniCam result); and the coefficient of variation of
the predicted ray surface across the KITTI test set (< 2.5 %).
"""

from __future__ import annotations

import numpy as np
import torch

from nrs_lite.poses import rotation_angle_deg

DEPTH_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")

# Garg et al. (ECCV 2016) evaluation crop for KITTI, as fractions of the image (rows, cols), the
# same numbers as monodepth2's ``evaluate_depth.py``: rows 0.4081..0.9919, cols 0.0359..0.9641.
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)


# --------------------------------------------------------------------------------------------
# input handling
# --------------------------------------------------------------------------------------------
def _as_tensor(x, name: str) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.detach()
    if isinstance(x, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(x))
    raise TypeError(f"{name}: expected a torch.Tensor or numpy.ndarray, got {type(x).__name__}")


def _as_depth_batch(x, name: str) -> torch.Tensor:
    """(B,1,H,W) | (B,H,W) | (H,W) -> float64 (B,H,W)."""
    t = _as_tensor(x, name)
    if t.dim() == 4 and t.shape[1] == 1:
        t = t[:, 0]
    elif t.dim() == 2:
        t = t[None]
    elif t.dim() != 3:
        raise ValueError(f"{name}: expected shape (B,1,H,W), (B,H,W) or (H,W), got {tuple(t.shape)}")
    if t.dtype == torch.bool or not (t.is_floating_point() or t.dtype in (torch.int32, torch.int64)):
        raise TypeError(f"{name}: expected a real-valued depth map, got dtype {t.dtype}")
    return t.to(torch.float64)


def _as_ray_batch(x, name: str) -> torch.Tensor:
    """(B,3,H,W) | (3,H,W) -> float64 (B,3,H,W)."""
    t = _as_tensor(x, name)
    if t.dim() == 3:
        t = t[None]
    if t.dim() != 4 or t.shape[1] != 3:
        raise ValueError(f"{name}: expected rays of shape (B,3,H,W) or (3,H,W), got {tuple(t.shape)}")
    if not t.is_floating_point():
        raise TypeError(f"{name}: expected a floating-point ray map, got dtype {t.dtype}")
    return t.to(torch.float64)


def _as_pixel_mask(mask, batch: int, height: int, width: int, device, name: str = "mask") -> torch.Tensor:
    """Boolean (B,1,H,W) | (B,H,W) | (1,H,W) | (H,W) -> bool (B,H,W) broadcast over the batch."""
    m = _as_tensor(mask, name)
    if m.dtype != torch.bool:
        raise TypeError(f"{name}: expected a boolean mask, got dtype {m.dtype}")
    if m.dim() == 4 and m.shape[1] == 1:
        m = m[:, 0]
    if m.dim() == 2:
        m = m[None]
    if m.dim() != 3 or m.shape[-2:] != (height, width) or m.shape[0] not in (1, batch):
        raise ValueError(
            f"{name}: expected a mask of shape ({batch},1,{height},{width}) or ({height},{width}), "
            f"got {tuple(mask.shape)}"
        )
    return m.to(device).expand(batch, height, width)


def _median(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """NaN-ignoring median with numpy's convention (mean of the two middle values, even counts).

    ``torch.nanmedian`` returns the lower middle value; the upper one is ``-nanmedian(-x)``.
    """
    lo = torch.nanmedian(x, dim=dim).values
    hi = -torch.nanmedian(-x, dim=dim).values
    return 0.5 * (lo + hi)


def garg_crop_mask(height: int, width: int) -> np.ndarray:
    """Boolean (H,W) mask of the Garg et al. crop used for KITTI (monodepth2's integer rounding)."""
    r0, r1, c0, c1 = GARG_CROP
    crop = np.array([r0 * height, r1 * height, c0 * width, c1 * width]).astype(np.int32)
    mask = np.zeros((height, width), dtype=bool)
    mask[crop[0] : crop[1], crop[2] : crop[3]] = True
    return mask


# --------------------------------------------------------------------------------------------
# depth
# --------------------------------------------------------------------------------------------
def depth_errors_per_image(
    pred,
    gt,
    min_depth: float = 1e-3,
    max_depth: float = 80.0,
    median_scaling: bool = True,
    crop=None,
) -> dict:
    """Per-image Eigen errors (see :func:`depth_metrics`): dict of float64 (B',) tensors.

    Images without any valid pixel are left out (B' <= B); ``"index"`` holds the positions of the
    images kept and ``"scale"`` the median-scaling factor applied to each (1 without scaling).
    Use it to accumulate a large evaluation set batch by batch; :func:`depth_metrics` is the mean.
    """
    if not (0.0 < min_depth < max_depth):
        raise ValueError(f"depth range: expected 0 < min_depth < max_depth, got ({min_depth}, {max_depth})")
    p = _as_depth_batch(pred, "pred")
    g = _as_depth_batch(gt, "gt").to(p.device)
    if p.shape != g.shape:
        raise ValueError(f"pred and gt: expected the same shape, got pred {tuple(p.shape)} and gt {tuple(g.shape)}")
    b, h, w = g.shape

    valid = (g > min_depth) & (g < max_depth)
    if crop is not None:
        if isinstance(crop, str):
            if crop != "garg":
                raise ValueError(f"crop: expected None, 'garg' or a boolean mask, got {crop!r}")
            crop_mask = torch.from_numpy(garg_crop_mask(h, w))
        else:
            crop_mask = crop
        valid &= _as_pixel_mask(crop_mask, b, h, w, g.device, "crop")
    if not torch.isfinite(p[valid]).all():
        raise ValueError("pred: expected finite depth at every valid ground-truth pixel, got NaN/inf")

    keep = valid.flatten(1).any(dim=1)
    p, g, valid = p[keep], g[keep], valid[keep].flatten(1)
    nan = torch.tensor(float("nan"), dtype=torch.float64, device=g.device)
    gv = torch.where(valid, g.flatten(1), nan)  # (B', H*W), NaN outside the valid set
    pv = torch.where(valid, p.flatten(1), nan)

    scale = torch.ones(gv.shape[0], dtype=torch.float64, device=g.device)
    if median_scaling:
        scale = _median(gv) / _median(pv)
        pv = pv * scale[:, None]
    pv = pv.clamp(min_depth, max_depth)  # NaN stays NaN

    def mean(x):  # mean over the valid pixels of each image
        return torch.nanmean(x, dim=1)

    def fraction(hit):
        return mean(hit.to(torch.float64).where(valid, nan))

    thresh = torch.maximum(gv / pv, pv / gv)
    err = pv - gv
    return {
        "abs_rel": mean(err.abs() / gv),
        "sq_rel": mean(err**2 / gv),
        "rmse": mean(err**2).sqrt(),
        "rmse_log": mean((pv.log() - gv.log()) ** 2).sqrt(),
        "a1": fraction(thresh < 1.25),
        "a2": fraction(thresh < 1.25**2),
        "a3": fraction(thresh < 1.25**3),
        "scale": scale,
        "index": torch.nonzero(keep).flatten(),
    }


def depth_metrics(
    pred,
    gt,
    min_depth: float = 1e-3,
    max_depth: float = 80.0,
    median_scaling: bool = True,
    crop=None,
    kind: str | None = None,
) -> dict:
    """Eigen et al. depth metrics with the monodepth2 evaluation protocol, averaged per image.

    For each image: valid pixels are ``min_depth < gt < max_depth`` (and inside ``crop``);
    with ``median_scaling`` the prediction is multiplied by ``median(gt) / median(pred)`` over the
    valid pixels (monocular self-supervision, eq. 4-6, only recovers depth up to scale); the
    (scaled) prediction is clamped to ``[min_depth, max_depth]``; then, with ``r = pred / gt``::

        abs_rel  = mean |pred - gt| / gt          sq_rel = mean (pred - gt)^2 / gt
        rmse     = sqrt(mean (pred - gt)^2)       rmse_log = sqrt(mean (log pred - log gt)^2)
        a_k      = mean [max(r, 1/r) < 1.25^k]    for k = 1, 2, 3   (a1 is the paper's delta<1.25)

    The per-image numbers are averaged over the images that have valid pixels (Tables 1 and 2 of
    the paper are computed this way, up to 80 m).

    Args:
        pred, gt: depth maps (B,1,H,W), (B,H,W) or (H,W); torch or numpy. ``gt`` is 0 (or any
            value outside the range) where there is no ground truth.
        crop: None, ``"garg"`` (the fractional crop of Garg et al. for KITTI) or a boolean mask
            (H,W) / (B,1,H,W) of pixels to evaluate.
        kind: ``"range"`` (distance along the ray, the ray-surface depth of eq. 7) or
            ``"z_depth"``; copied into the result so the number says what it measures.

    Returns:
        dict with the keys of ``DEPTH_KEYS`` (floats) and ``"kind"`` when given.
    """
    if kind is not None and kind not in ("range", "z_depth"):
        raise ValueError(f"kind: expected 'range', 'z_depth' or None, got {kind!r}")
    per_image = depth_errors_per_image(pred, gt, min_depth, max_depth, median_scaling, crop)
    if per_image["index"].numel() == 0:
        raise ValueError(f"gt: no pixel with {min_depth} < gt < {max_depth} (inside the crop) in any image")
    out = {k: float(per_image[k].mean()) for k in DEPTH_KEYS}
    if kind is not None:
        out["kind"] = kind
    return out


def constant_depth_metrics(gt, **kwargs) -> dict:
    """Depth metrics of the trivial "constant depth" predictor (a baseline to judge training).

    Every pixel gets the same depth; with median scaling (the default) that is each image's
    median valid ground truth, the best constant for the median-scaled protocol. A trained model
    that learned anything must beat it clearly (the project's criterion: abs_rel <= 0.6 x this).
    Accepts the keyword arguments of :func:`depth_metrics`.
    """
    g = _as_depth_batch(gt, "gt")
    return depth_metrics(torch.ones_like(g), g, **kwargs)


# --------------------------------------------------------------------------------------------
# odometry
# --------------------------------------------------------------------------------------------
def _as_xyz(x, name: str) -> np.ndarray:
    a = _as_tensor(x, name).to(torch.float64).cpu().numpy()
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 2:
        raise ValueError(f"{name}: expected positions of shape (N,3) with N >= 2, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite positions, got NaN/inf")
    return a


def _as_poses(x, name: str, min_n: int = 1) -> np.ndarray:
    a = _as_tensor(x, name).to(torch.float64).cpu().numpy()
    if a.ndim != 3 or a.shape[1:] != (4, 4) or a.shape[0] < min_n:
        raise ValueError(f"{name}: expected poses of shape (N,4,4) with N >= {min_n}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite poses, got NaN/inf")
    return a


def snippet_ate(gt_xyz, pred_xyz) -> float:
    """ATE of one snippet in the SfMLearner convention (Zhou et al. 2017, ``compute_ate``).

    This is the "5-frame snippet ATE" of the paper (sec. 4.3, Table 3, OmniCam 0.035 vs 0.408):
    both snippets are translated so their first frame is at the origin, the prediction is scaled
    by the least-squares factor ``s = sum(gt * pred) / sum(pred^2)`` (no rotation alignment), and
    the error is ``sqrt(sum_i ||gt_i - s pred_i||^2) / N`` (note: divided by N outside the square
    root, as in SfMLearner's code, so it is *not* a root-mean-square).

    Args:
        gt_xyz, pred_xyz: camera positions (N,3) of the snippet, in any common frame.
    """
    gt = _as_xyz(gt_xyz, "gt_xyz")
    pred = _as_xyz(pred_xyz, "pred_xyz")
    if gt.shape != pred.shape:
        raise ValueError(f"gt_xyz and pred_xyz: expected the same shape, got {gt.shape} and {pred.shape}")
    gt = gt - gt[0]
    pred = pred - pred[0]
    denom = np.sum(pred**2)
    scale = np.sum(gt * pred) / denom if denom > 0 else 0.0
    return float(np.sqrt(np.sum((gt - scale * pred) ** 2)) / gt.shape[0])


def consecutive_runs(index, sequence=None) -> list[slice]:
    """Runs of consecutive frames: slices of the items where ``index`` (frame numbers) grows by one and
    ``sequence`` (optional names, one per item) stays the same; a jump or a new sequence starts a new
    run. Each run is chained into its own trajectory (:func:`chain_relative_poses`)."""
    index = [int(i) for i in index]
    if sequence is not None and len(sequence) != len(index):
        raise ValueError(f"sequence: expected one name per index ({len(index)}), got {len(sequence)}")
    cuts = [0] + [k for k in range(1, len(index)) if index[k] != index[k - 1] + 1
                  or (sequence is not None and sequence[k] != sequence[k - 1])] + [len(index)]
    return [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]


def chain_relative_poses(T_next_from_prev) -> torch.Tensor:
    """Integrate frame-to-frame poses into a trajectory.

    Args:
        T_next_from_prev: (N-1,4,4); entry i is ``T_ctx_from_tgt`` with target frame i and context
            frame i+1 (it maps points of frame i into frame i+1), as the pose network predicts.
    Returns:
        cam_to_world (N,4,4) float64 with frame 0 as the world frame (first pose = identity).
    """
    rel = _as_tensor(T_next_from_prev, "T_next_from_prev").to(torch.float64).cpu()
    if rel.dim() != 3 or rel.shape[1:] != (4, 4):
        raise ValueError(f"T_next_from_prev: expected shape (N-1,4,4), got {tuple(rel.shape)}")
    poses = [torch.eye(4, dtype=torch.float64)]
    for t in rel:
        # cam_to_world(i+1) = cam_to_world(i) @ T_{i from i+1} = cam_to_world(i) @ inv(T_{i+1 from i})
        poses.append(poses[-1] @ torch.linalg.inv(t))
    return torch.stack(poses)


def snippet_ate_errors(gt_cam_to_world, pred_cam_to_world, snippet: int = 5, stride: int = 1) -> np.ndarray:
    """:func:`snippet_ate` of every ``snippet``-frame window (start frames 0, stride, 2 stride, ...).

    Within each window starting at frame k, positions are expressed in frame k
    (``inv(c2w_k) @ c2w_{k+j}``), so only the relative motion inside the window matters -- global
    drift of the predicted trajectory (e.g. from :func:`chain_relative_poses`) does not.
    """
    gt = _as_poses(gt_cam_to_world, "gt_cam_to_world")
    pred = _as_poses(pred_cam_to_world, "pred_cam_to_world")
    if gt.shape != pred.shape:
        raise ValueError(f"gt and pred trajectories: expected the same shape, got {gt.shape} and {pred.shape}")
    if snippet < 2 or stride < 1:
        raise ValueError(f"snippet/stride: expected snippet >= 2 and stride >= 1, got {snippet}/{stride}")
    if gt.shape[0] < snippet:
        raise ValueError(
            f"trajectories: expected at least {snippet} poses for {snippet}-frame snippets, got {gt.shape[0]}"
        )
    errors = []
    for k in range(0, gt.shape[0] - snippet + 1, stride):
        g = np.linalg.inv(gt[k]) @ gt[k : k + snippet]
        p = np.linalg.inv(pred[k]) @ pred[k : k + snippet]
        errors.append(snippet_ate(g[:, :3, 3], p[:, :3, 3]))
    return np.asarray(errors)


def mean_step(gt_runs) -> np.ndarray:
    """The mean frame-to-frame motion ``T_{i from i+1}`` (4,4) over one or more trajectories.

    Translation: the mean of the steps' translations; rotation: the chordal L2 mean of the steps'
    rotations (the sum of the matrices projected onto SO(3) by an SVD; for the small turns between
    video frames it is the average turn).

    Args:
        gt_runs: a list of cam_to_world trajectories (N_k,4,4), each with N_k >= 2.
    """
    steps = []
    for k, run in enumerate(gt_runs):
        g = _as_poses(run, f"gt_runs[{k}]", min_n=2)
        steps.append(np.linalg.inv(g[:-1]) @ g[1:])
    if not steps:
        raise ValueError("gt_runs: expected at least one trajectory, got none")
    steps = np.concatenate(steps)
    u, _, vt = np.linalg.svd(steps[:, :3, :3].sum(0))
    mean = np.eye(4)
    mean[:3, :3] = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    mean[:3, 3] = steps[:, :3, 3].mean(0)
    return mean


def mean_odometry_errors(gt_runs, snippet: int = 5, stride: int = 1) -> np.ndarray:
    """Snippet ATE errors (:func:`snippet_ate_errors`) of the "mean odometry" baseline: every step of
    every run is the runs' :func:`mean_step`, i.e. the drive at constant speed and turn.

    The odometry analogue of :func:`constant_depth_metrics`, and the "Mean Odom." row of SfMLearner's
    Table 3 (Zhou et al. 2017): a pose network that learned the motion must beat it. Like the
    per-image median of the constant depth, the mean step is taken from the ground truth being
    scored (the snippet's scale alignment makes its length irrelevant; its direction and turn count).

    Args:
        gt_runs: a list of cam_to_world trajectories (N_k,4,4); runs shorter than ``snippet`` add no
            snippet but still count in the mean step.
    Returns:
        the errors of every snippet of every run, in order (empty if no run has ``snippet`` frames).
    """
    runs = [_as_poses(run, f"gt_runs[{k}]", min_n=2) for k, run in enumerate(gt_runs)]
    step_next_from_prev = np.linalg.inv(mean_step(runs))  # what a pose network would predict each frame
    errors = []
    for g in runs:
        if g.shape[0] < snippet:
            continue
        # chained like evaluation chains the network's poses, from the run's true first pose
        pred = g[0] @ chain_relative_poses(np.tile(step_next_from_prev, (g.shape[0] - 1, 1, 1))).numpy()
        errors.append(snippet_ate_errors(g, pred, snippet=snippet, stride=stride))
    return np.concatenate(errors) if errors else np.zeros(0)


def snippet_ate_stats(gt_cam_to_world, pred_cam_to_world, snippet: int = 5, stride: int = 1) -> dict:
    """Cut two trajectories (cam_to_world (N,4,4)) into ``snippet``-frame windows and average
    :func:`snippet_ate` (see :func:`snippet_ate_errors`); the paper's KITTI/OmniCam ATE.

    Returns:
        dict ``snippet_ate_mean``, ``snippet_ate_std`` (population std, like SfMLearner's
        ``np.std``) and ``n_snippets``.
    """
    errors = snippet_ate_errors(gt_cam_to_world, pred_cam_to_world, snippet, stride)
    return {
        "snippet_ate_mean": float(errors.mean()),
        "snippet_ate_std": float(errors.std()),
        "n_snippets": int(errors.size),
    }


def _evo_paths(gt_poses, pred_poses, align: str):
    from evo.core.trajectory import PosePath3D

    if align not in ("sim3", "se3", "scale", "none"):
        raise ValueError(f"align: expected 'sim3', 'se3', 'scale' or 'none', got {align!r}")
    gt = _as_poses(gt_poses, "gt_poses", min_n=3 if align != "none" else 1)
    pred = _as_poses(pred_poses, "pred_poses")
    if gt.shape != pred.shape:
        raise ValueError(f"gt_poses and pred_poses: expected the same shape, got {gt.shape} and {pred.shape}")
    ref = PosePath3D(poses_se3=list(gt))
    est = PosePath3D(poses_se3=list(pred))
    scale = 1.0
    if align != "none":
        _, _, s = est.align(ref, correct_scale=align == "sim3", correct_only_scale=align == "scale")
        scale = float(s)
    return ref, est, scale


def align_trajectory(gt_poses, pred_poses, align: str = "sim3") -> np.ndarray:
    """``pred_poses`` (N,4,4) aligned to ``gt_poses`` with evo's Umeyama alignment (for plots)."""
    _, est, _ = _evo_paths(gt_poses, pred_poses, align)
    return np.stack(est.poses_se3)


def trajectory_ate(gt_poses, pred_poses, align: str = "sim3") -> dict:
    """Absolute trajectory error of a whole trajectory, computed with ``evo``.

    The prediction is aligned to the ground truth with Umeyama's method (``evo``'s
    ``PosePath3D.align``): ``"sim3"`` rotation + translation + scale (monocular, up to scale),
    ``"se3"`` without scale, ``"scale"`` scale only, ``"none"`` no alignment. Then
    ``evo.core.metrics.APE`` on the translation part gives the statistics.

    Args:
        gt_poses, pred_poses: cam_to_world (N,4,4).
    Returns:
        dict rmse, mean, median, std, min, max, sse (metres of the ground truth) and ``scale``
        (the alignment scale, 1.0 when not estimated).
    """
    from evo.core import metrics as evo_metrics

    ref, est, scale = _evo_paths(gt_poses, pred_poses, align)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    stats = {k: float(v) for k, v in ape.get_all_statistics().items()}
    stats["scale"] = scale
    return stats


# --------------------------------------------------------------------------------------------
# ray surfaces
# --------------------------------------------------------------------------------------------
def rotation_aligning_rays(pred_rays, gt_rays, mask=None) -> torch.Tensor:
    """The rotation R (3,3) minimising ``sum ||gt - R pred||^2`` over the (masked) pixels.

    Self-supervision fixes a ray surface only up to a global rotation of the camera frame (a
    rotated surface with correspondingly rotated poses explains the video equally well), so a
    learned surface is compared to the true one both as is and after this alignment. Orthogonal
    Procrustes (Kabsch without centring: all rays start at the camera centre): with
    ``M = sum gt pred^T = U S V^T``, ``R = U diag(1, 1, det(U V^T)) V^T``.
    """
    p, g, sel = _ray_pairs(pred_rays, gt_rays, mask)
    m = torch.einsum("ni,nj->ij", g[sel], p[sel])
    u, _, vt = torch.linalg.svd(m)
    d = torch.ones(3, dtype=m.dtype, device=m.device)
    d[2] = torch.sign(torch.det(u @ vt))
    return u @ torch.diag(d) @ vt


def _ray_pairs(pred_rays, gt_rays, mask):
    """Normalised (B*H*W, 3) pred and gt rays and the boolean selection of pixels to use."""
    p = _as_ray_batch(pred_rays, "pred_rays")
    g = _as_ray_batch(gt_rays, "gt_rays").to(p.device)
    if g.shape[0] == 1 and p.shape[0] > 1:
        g = g.expand_as(p)
    if p.shape != g.shape:
        raise ValueError(f"pred_rays and gt_rays: expected the same shape, got {tuple(p.shape)} and {tuple(g.shape)}")
    b, _, h, w = p.shape
    p = torch.nn.functional.normalize(p, dim=1).permute(0, 2, 3, 1).reshape(-1, 3)
    g = torch.nn.functional.normalize(g, dim=1).permute(0, 2, 3, 1).reshape(-1, 3)
    if mask is None:
        sel = torch.ones(p.shape[0], dtype=torch.bool, device=p.device)
    else:
        sel = _as_pixel_mask(mask, b, h, w, p.device).reshape(-1)
    if not bool(sel.any()):
        raise ValueError("mask: expected at least one pixel to evaluate, got an empty mask")
    if not bool(torch.isfinite(p[sel]).all()):
        raise ValueError("pred_rays: expected finite rays, got NaN/inf")
    return p, g, sel


def ray_angles_deg(pred_rays, gt_rays, mask=None, align: bool = False) -> np.ndarray:
    """Per-pixel angles (degrees, float64 1-D array over the masked pixels) between two ray maps.

    ``atan2(||a x b||, a . b)`` of the normalised vectors (accurate for tiny angles, where
    ``acos`` of the dot product loses half the digits). With ``align`` the prediction is first
    rotated by :func:`rotation_aligning_rays`.
    """
    p, g, sel = _ray_pairs(pred_rays, gt_rays, mask)
    p, g = p[sel], g[sel]
    if align:
        p = p @ rotation_aligning_rays(pred_rays, gt_rays, mask).T
    ang = torch.atan2(torch.linalg.cross(p, g, dim=1).norm(dim=1), (p * g).sum(dim=1))
    return np.degrees(ang.cpu().numpy())


def angle_summary(deg) -> dict:
    """mean_deg, median_deg, p95_deg of an array of angles in degrees."""
    deg = np.asarray(deg, dtype=np.float64).ravel()
    if deg.size == 0:
        raise ValueError("angles: expected at least one angle, got an empty array")
    return {
        "mean_deg": float(deg.mean()),
        "median_deg": float(np.median(deg)),
        "p95_deg": float(np.percentile(deg, 95)),
    }


def ray_angular_error(pred_rays, gt_rays, mask=None, align: bool = False) -> dict:
    """Angle between predicted and true rays (the Q of eq. 7), in degrees.

    Args:
        pred_rays, gt_rays: (B,3,H,W) or (3,H,W); a single gt surface broadcasts over the batch.
        mask: optional boolean (B,1,H,W) / (H,W) of pixels to use (e.g. the camera's valid mask).
        align: first remove the best global rotation (:func:`rotation_aligning_rays`); the
            result then also holds ``rotation_deg``, the angle of that rotation.
    Returns:
        dict mean_deg, median_deg, p95_deg (+ rotation_deg with ``align``).
    """
    out = angle_summary(ray_angles_deg(pred_rays, gt_rays, mask, align=align))
    if align:
        out["rotation_deg"] = rotation_angle_deg(rotation_aligning_rays(pred_rays, gt_rays, mask))
    return out


class RaySurfaceMoments:
    """Running per-pixel sums of rays over frames, for :func:`ray_surface_cv` on long sequences.

    ``update(rays (B,3,H,W))`` adds frames; ``cv(mask)`` returns the coefficient of variation in
    percent (float64 sums, so a spread of 1e-3 rad is resolved to ~1e-10).
    """

    def __init__(self):
        self.n = 0
        self.sum = None
        self.sum_sq = None

    def update(self, rays) -> "RaySurfaceMoments":
        r = _as_ray_batch(rays, "rays")
        if not bool(torch.isfinite(r).all()):
            raise ValueError("rays: expected finite rays, got NaN/inf")
        if self.sum is None:
            self.sum = torch.zeros_like(r[0])
            self.sum_sq = torch.zeros_like(r[0])
        elif r.shape[1:] != self.sum.shape:
            raise ValueError(f"rays: expected shape (B,{','.join(map(str, self.sum.shape))}), got {tuple(r.shape)}")
        self.n += r.shape[0]
        self.sum += r.sum(dim=0).to(self.sum.device)
        self.sum_sq += (r**2).sum(dim=0).to(self.sum.device)
        return self

    def mean(self) -> torch.Tensor:
        """The mean ray surface (3,H,W) (not normalised)."""
        if self.n == 0:
            raise ValueError("RaySurfaceMoments: no frames added yet")
        return self.sum / self.n

    def cv(self, mask=None) -> float:
        if self.n < 2:
            raise ValueError(f"rays: expected at least 2 frames for a coefficient of variation, got {self.n}")
        mean = self.sum / self.n
        var = (self.sum_sq / self.n - mean**2).clamp_min(0.0)  # population variance per component
        cv = var.sum(dim=0).sqrt() / mean.norm(dim=0).clamp_min(1e-12)  # (H,W)
        if mask is not None:
            _, h, w = mean.shape
            cv = cv[_as_pixel_mask(mask, 1, h, w, cv.device)[0]]
        if cv.numel() == 0:
            raise ValueError("mask: expected at least one pixel to evaluate, got an empty mask")
        return float(cv.mean()) * 100.0


def ray_surface_cv(rays_per_frame, mask=None) -> float:
    """Coefficient of variation of a per-frame ray surface across frames, in percent.

    The paper (sec. 4.2.1) reports it below 2.5 % for the KITTI model to show the per-frame ray
    decoder predicts a stable camera. Definition used here: for each pixel, with ``m`` the mean
    ray over the N frames and ``s`` the per-component population standard deviation (3-vectors),

        cv(pixel) = ||s|| / ||m||,        result = 100 * mean over (masked) pixels of cv(pixel).

    ``||s||^2`` is the mean squared distance of the rays to their mean, so for unit rays cv is the
    RMS spread of the ray directions in radians (for small spreads) relative to a unit mean.

    Args:
        rays_per_frame: (N,3,H,W) rays predicted for N >= 2 frames of one camera.
        mask: optional boolean (H,W) / (1,1,H,W) of pixels to include.
    """
    r = _as_ray_batch(rays_per_frame, "rays_per_frame")
    if r.shape[0] < 2:
        raise ValueError(f"rays_per_frame: expected at least 2 frames, got shape {tuple(r.shape)}")
    return RaySurfaceMoments().update(r).cv(mask)
