"""Metrics checked against hand-computed cases and independent numpy re-implementations."""

import math

import numpy as np
import pytest
import torch

from nrs_lite import metrics


# ---------------------------------------------------------------------------------------------
# independent references (written from the papers' formulas, numpy only)
# ---------------------------------------------------------------------------------------------
def monodepth2_errors(gt, pred):
    """monodepth2 ``compute_errors`` on 1-D arrays of valid pixels."""
    thresh = np.maximum(gt / pred, pred / gt)
    a1 = (thresh < 1.25).mean()
    a2 = (thresh < 1.25**2).mean()
    a3 = (thresh < 1.25**3).mean()
    rmse = np.sqrt(((gt - pred) ** 2).mean())
    rmse_log = np.sqrt(((np.log(gt) - np.log(pred)) ** 2).mean())
    abs_rel = np.mean(np.abs(gt - pred) / gt)
    sq_rel = np.mean(((gt - pred) ** 2) / gt)
    return dict(abs_rel=abs_rel, sq_rel=sq_rel, rmse=rmse, rmse_log=rmse_log, a1=a1, a2=a2, a3=a3)


def monodepth2_eval(pred, gt, min_depth, max_depth, crop_mask=None, median_scaling=True):
    """Per-image loop of monodepth2's ``evaluate_depth.py`` on (B,H,W) arrays."""
    rows = []
    for p, g in zip(pred, gt):
        mask = np.logical_and(g > min_depth, g < max_depth)
        if crop_mask is not None:
            mask = np.logical_and(mask, crop_mask)
        p, g = p[mask], g[mask]
        if median_scaling:
            p = p * (np.median(g) / np.median(p))
        p = np.clip(p, min_depth, max_depth)
        rows.append(monodepth2_errors(g, p))
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


def umeyama_sim3(src, dst):
    """Umeyama (1991): s, R, t minimising sum ||dst - (s R src + t)||^2; src, dst (N,3)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1
    rot = u @ sign @ vt
    var_s = (xs**2).sum() / len(src)
    s = np.trace(np.diag(d) @ sign) / var_s
    t = mu_d - s * rot @ mu_s
    return s, rot, t


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def random_trajectory(rng, n):
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(1, n):
        step = np.eye(4)
        step[:3, :3] = random_rotation(rng) if i % 3 == 0 else np.eye(3)
        step[:3, 3] = rng.normal(size=3) * 0.5 + np.array([0.0, 0.0, 1.0])
        poses[i] = poses[i - 1] @ step
    return poses


# ---------------------------------------------------------------------------------------------
# depth
# ---------------------------------------------------------------------------------------------
def test_depth_double_prediction_by_hand():
    # pred = 2 gt: |2g - g|/g = 1; (2g-g)^2/g = g; ratio 2 > 1.25^3 = 1.953 so every delta is 0.
    gt = torch.tensor([[1.0, 2.0], [4.0, 8.0]]).reshape(1, 1, 2, 2)
    m = metrics.depth_metrics(2 * gt, gt, median_scaling=False)
    assert m["abs_rel"] == pytest.approx(1.0)
    assert m["sq_rel"] == pytest.approx((1 + 2 + 4 + 8) / 4)
    assert m["rmse"] == pytest.approx(math.sqrt((1 + 4 + 16 + 64) / 4))
    assert m["rmse_log"] == pytest.approx(math.log(2))
    assert (m["a1"], m["a2"], m["a3"]) == (0.0, 0.0, 0.0)
    # median scaling removes a global factor exactly
    m = metrics.depth_metrics(2 * gt, gt, median_scaling=True)
    assert m["abs_rel"] == pytest.approx(0.0, abs=1e-12) and m["a1"] == 1.0


def test_depth_thresholds_by_hand():
    # ratios 1.2, 1.5, 1.9, 3: a1 counts < 1.25 -> 1/4; a2 (< 1.5625) -> 2/4; a3 (< 1.953) -> 3/4.
    gt = np.ones((1, 1, 1, 4))
    pred = np.array([1.2, 1 / 1.5, 1.9, 3.0]).reshape(1, 1, 1, 4)
    m = metrics.depth_metrics(pred, gt, median_scaling=False)
    assert (m["a1"], m["a2"], m["a3"]) == (0.25, 0.5, 0.75)


def test_depth_per_image_average_and_invalid_pixels():
    # image 0: one valid pixel with abs_rel 0.5; image 1: abs_rel 0; gt 0 and gt >= max are ignored;
    # the per-image average is (0.5 + 0)/2, not the pixel average 0.5/3.
    gt = torch.tensor([[[2.0, 0.0, 100.0]], [[1.0, 3.0, 0.0]]])[:, None]
    pred = torch.tensor([[[3.0, 7.0, 7.0]], [[1.0, 3.0, 9.0]]])[:, None]
    m = metrics.depth_metrics(pred, gt, median_scaling=False)
    assert m["abs_rel"] == pytest.approx(0.25)


def test_depth_clamps_prediction():
    gt = torch.full((1, 1, 1, 2), 10.0)
    pred = torch.tensor([[[[500.0, 10.0]]]])  # 500 is clamped to max_depth = 80 -> abs_rel 7
    m = metrics.depth_metrics(pred, gt, median_scaling=False, max_depth=80.0)
    assert m["abs_rel"] == pytest.approx((70 / 10 + 0) / 2)


@pytest.mark.parametrize("median_scaling", [True, False])
@pytest.mark.parametrize("crop", [None, "garg", "mask"])
def test_depth_matches_numpy_monodepth2(median_scaling, crop):
    rng = np.random.default_rng(0)
    b, h, w = 3, 24, 40
    gt = rng.uniform(0.5, 100.0, size=(b, h, w))
    gt[rng.random((b, h, w)) < 0.3] = 0.0  # sparse ground truth
    pred = gt * rng.uniform(0.5, 1.8, size=(b, h, w)) * 0.3 + rng.uniform(0, 5, size=(b, h, w))
    crop_mask = None
    if crop == "garg":
        crop_mask = metrics.garg_crop_mask(h, w)
    elif crop == "mask":
        crop_mask = rng.random((h, w)) < 0.5
    expected = monodepth2_eval(pred, gt, 1e-3, 80.0, crop_mask, median_scaling)
    arg = crop if crop != "mask" else crop_mask
    got = metrics.depth_metrics(
        torch.from_numpy(pred)[:, None].float(), gt[:, None], crop=arg, median_scaling=median_scaling, kind="z_depth"
    )
    assert got["kind"] == "z_depth"
    for k, v in expected.items():
        assert got[k] == pytest.approx(v, rel=1e-5, abs=1e-6), k


def test_garg_crop_selects_fraction():
    h, w = 100, 200
    mask = metrics.garg_crop_mask(h, w)
    rows = np.where(mask.any(1))[0]
    cols = np.where(mask.any(0))[0]
    assert (rows[0], rows[-1] + 1) == (int(0.40810811 * h), int(0.99189189 * h))
    assert (cols[0], cols[-1] + 1) == (int(0.03594771 * w), int(0.96405229 * w))
    # pixels outside the crop do not change the result
    rng = np.random.default_rng(1)
    gt = rng.uniform(1, 50, size=(1, 1, h, w))
    pred = gt * rng.uniform(0.8, 1.2, size=gt.shape)
    a = metrics.depth_metrics(pred, gt, crop="garg")
    pred2 = pred.copy()
    pred2[..., ~mask] = 1e3
    assert metrics.depth_metrics(pred2, gt, crop="garg") == a
    assert metrics.depth_metrics(pred2, gt)["abs_rel"] > a["abs_rel"]


def test_depth_float32_float64_agree_and_cuda():
    rng = np.random.default_rng(2)
    gt = torch.from_numpy(rng.uniform(1, 50, size=(2, 1, 8, 8)))
    pred = gt * torch.from_numpy(rng.uniform(0.7, 1.3, size=gt.shape))
    a = metrics.depth_metrics(pred.float(), gt.float())
    b = metrics.depth_metrics(pred, gt)
    for k in metrics.DEPTH_KEYS:
        assert a[k] == pytest.approx(b[k], rel=1e-5)
    if torch.cuda.is_available():
        c = metrics.depth_metrics(pred.cuda(), gt.cuda())
        for k in metrics.DEPTH_KEYS:
            assert c[k] == pytest.approx(b[k], rel=1e-9)


def test_constant_baseline_is_beaten_by_a_good_prediction():
    rng = np.random.default_rng(3)
    gt = rng.uniform(2, 60, size=(2, 1, 10, 10))
    base = metrics.constant_depth_metrics(gt)
    # the constant (per-image median) equals predicting ones + median scaling
    same = metrics.depth_metrics(np.ones_like(gt), gt)
    assert base == same
    good = metrics.depth_metrics(gt * rng.uniform(0.95, 1.05, size=gt.shape), gt)
    assert good["abs_rel"] < 0.6 * base["abs_rel"]


def test_depth_bad_input_messages():
    gt = torch.ones(1, 1, 4, 4)
    with pytest.raises(ValueError, match="same shape"):
        metrics.depth_metrics(torch.ones(1, 1, 4, 5), gt)
    with pytest.raises(ValueError, match=r"\(B,1,H,W\)"):
        metrics.depth_metrics(torch.ones(1, 2, 4, 4), torch.ones(1, 2, 4, 4))
    with pytest.raises(ValueError, match="no pixel"):
        metrics.depth_metrics(gt, torch.zeros(1, 1, 4, 4))
    with pytest.raises(ValueError, match="kind"):
        metrics.depth_metrics(gt, gt, kind="inverse")
    with pytest.raises(ValueError, match="finite"):
        metrics.depth_metrics(torch.full_like(gt, float("nan")), gt)
    with pytest.raises(TypeError, match="torch.Tensor or numpy"):
        metrics.depth_metrics([[1.0]], gt)
    with pytest.raises(ValueError, match="crop"):
        metrics.depth_metrics(gt, gt, crop="eigen")
    with pytest.raises(ValueError, match="crop"):
        metrics.depth_metrics(gt, gt, crop=np.ones((3, 3), dtype=bool))


# ---------------------------------------------------------------------------------------------
# odometry
# ---------------------------------------------------------------------------------------------
def test_snippet_ate_exact_scale_is_zero():
    rng = np.random.default_rng(4)
    gt = np.cumsum(rng.normal(size=(5, 3)), axis=0)
    pred = (gt - gt[0]) / 3.0 + np.array([5.0, -2.0, 1.0])  # other origin, other scale
    assert metrics.snippet_ate(gt, pred) == pytest.approx(0.0, abs=1e-12)


def test_snippet_ate_by_hand():
    # gt (0,0,0),(1,0,0); pred (0,0,0),(1,1,0): s = 1/2, residual (-1/2, 1/2, 0) -> sqrt(1/2) / 2
    gt = np.array([[0.0, 0, 0], [1, 0, 0]])
    pred = np.array([[0.0, 0, 0], [1, 1, 0]])
    assert metrics.snippet_ate(gt, pred) == pytest.approx(math.sqrt(0.5) / 2)
    # shifting either snippet changes nothing (both start at the origin)
    assert metrics.snippet_ate(gt + 3, pred - 1) == pytest.approx(math.sqrt(0.5) / 2)


def test_consecutive_runs_split_on_jumps_and_new_sequences():
    # frames 3 4 5 | 9 10 | (new sequence) 11 12 | 12 (a repeat is a jump too)
    index = [3, 4, 5, 9, 10, 11, 12, 12]
    seq = ["a", "a", "a", "a", "a", "b", "b", "b"]
    runs = metrics.consecutive_runs(index, seq)
    assert [(r.start, r.stop) for r in runs] == [(0, 3), (3, 5), (5, 7), (7, 8)]
    assert [(r.start, r.stop) for r in metrics.consecutive_runs(index)] == [(0, 3), (3, 7), (7, 8)]
    assert metrics.consecutive_runs([]) == []
    with pytest.raises(ValueError, match="one name per index"):
        metrics.consecutive_runs([0, 1], ["a"])


def test_chain_relative_poses_and_snippet_stats():
    rng = np.random.default_rng(5)
    gt = random_trajectory(rng, 12)
    rel = np.stack([np.linalg.inv(gt[i + 1]) @ gt[i] for i in range(11)])  # T_{i+1 from i}
    chained = metrics.chain_relative_poses(torch.from_numpy(rel)).numpy()
    # the chain starts at identity: equals gt expressed in frame 0
    np.testing.assert_allclose(chained, np.linalg.inv(gt[0]) @ gt, atol=1e-9)
    stats = metrics.snippet_ate_stats(gt, chained)
    assert stats["n_snippets"] == 12 - 4
    assert stats["snippet_ate_mean"] == pytest.approx(0.0, abs=1e-9)
    # a global scale on the predicted translations is absorbed by the per-snippet scale
    scaled = chained.copy()
    scaled[:, :3, 3] *= 0.1
    assert metrics.snippet_ate_stats(gt, scaled)["snippet_ate_mean"] == pytest.approx(0.0, abs=1e-9)
    # a perturbed trajectory: stats equal the mean/std of the independently cut snippets
    noisy = chained.copy()
    noisy[:, :3, 3] += rng.normal(scale=0.2, size=(12, 3))
    per = []
    for k in range(0, 8, 2):
        g = np.linalg.inv(gt[k]) @ gt[k : k + 5]
        p = np.linalg.inv(noisy[k]) @ noisy[k : k + 5]
        per.append(metrics.snippet_ate(g[:, :3, 3], p[:, :3, 3]))
    stats = metrics.snippet_ate_stats(gt, noisy, stride=2)
    assert stats["n_snippets"] == 4
    assert stats["snippet_ate_mean"] == pytest.approx(np.mean(per))
    assert stats["snippet_ate_std"] == pytest.approx(np.std(per))
    assert stats["snippet_ate_mean"] > 0.01


def test_mean_odometry_is_exact_on_a_drive_at_constant_speed_and_turn():
    # a circle driven at one speed and one turn: the mean step is that step, the baseline is perfect
    step = np.eye(4)
    c, s = np.cos(0.1), np.sin(0.1)
    step[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]  # a yaw of 0.1 rad each frame
    step[:3, 3] = [0.05, 0.0, 1.0]
    circle = [np.eye(4)]
    for _ in range(9):
        circle.append(circle[-1] @ step)
    circle = np.stack(circle)
    np.testing.assert_allclose(metrics.mean_step([circle]), step, atol=1e-12)
    errors = metrics.mean_odometry_errors([circle])
    assert errors.shape == (10 - 4,) and errors.max() < 1e-12
    # two runs in other places of the world share the step; a run shorter than a snippet adds none
    moved = np.eye(4)
    moved[:3, 3] = [5.0, 1.0, -3.0]
    assert metrics.mean_odometry_errors([circle, moved @ circle, circle[:3]]).shape == (2 * 6,)
    # the turn matters on this circle: the same steps driven straight are far off it
    straight = step.copy()
    straight[:3, :3] = np.eye(3)
    line = np.stack([np.linalg.matrix_power(straight, k) for k in range(10)])
    assert metrics.snippet_ate_errors(circle, line).mean() > 0.01


def test_mean_odometry_by_hand():
    # steps (0, 0, 1) and (0.2, 0, 1) in turn, no turn of the car: the mean of the five steps is (0.08, 0, 1)
    gt = np.tile(np.eye(4), (6, 1, 1))
    for i in range(1, 6):
        gt[i, :3, 3] = gt[i - 1, :3, 3] + [0.2 * (i % 2 == 0), 0.0, 1.0]
    np.testing.assert_allclose(metrics.mean_step([gt])[:3, 3], [0.08, 0.0, 1.0])  # 2 of 5 steps sideways
    pred_xyz = np.outer(np.arange(5), [0.08, 0.0, 1.0])
    expected = []
    for k in (0, 1):  # the two 5-frame snippets, both started at the origin, scale by least squares
        g = gt[k:k + 5, :3, 3] - gt[k, :3, 3]
        s = (g * pred_xyz).sum() / (pred_xyz ** 2).sum()
        expected.append(np.sqrt(((g - s * pred_xyz) ** 2).sum()) / 5)
    np.testing.assert_allclose(metrics.mean_odometry_errors([gt]), expected, rtol=1e-12)
    with pytest.raises(ValueError, match="gt_runs\\[1\\]: expected poses of shape"):
        metrics.mean_odometry_errors([gt, gt[:1]])
    with pytest.raises(ValueError, match="at least one trajectory"):
        metrics.mean_step([])


def test_trajectory_ate_matches_independent_umeyama():
    rng = np.random.default_rng(6)
    gt = random_trajectory(rng, 30)
    # prediction: gt in another similarity frame, plus noise
    s_true, r_true, t_true = 0.3, random_rotation(rng), rng.normal(size=3)
    pred = gt.copy()
    pred[:, :3, :3] = r_true @ gt[:, :3, :3]
    pred[:, :3, 3] = s_true * gt[:, :3, 3] @ r_true.T + t_true
    exact = metrics.trajectory_ate(gt, pred)
    assert exact["rmse"] == pytest.approx(0.0, abs=1e-8)
    assert exact["scale"] == pytest.approx(1 / s_true)
    pred[:, :3, 3] += rng.normal(scale=0.05, size=(30, 3))
    got = metrics.trajectory_ate(gt, pred, align="sim3")
    s, rot, t = umeyama_sim3(pred[:, :3, 3], gt[:, :3, 3])
    err = np.linalg.norm(gt[:, :3, 3] - (s * pred[:, :3, 3] @ rot.T + t), axis=1)
    assert got["rmse"] == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-6)
    assert got["mean"] == pytest.approx(err.mean(), rel=1e-6)
    assert got["max"] == pytest.approx(err.max(), rel=1e-6)
    assert got["scale"] == pytest.approx(s, rel=1e-6)
    # no alignment: plain distances
    raw = metrics.trajectory_ate(gt, pred, align="none")
    assert raw["rmse"] == pytest.approx(np.sqrt(np.mean(np.sum((gt - pred)[:, :3, 3] ** 2, 1))), rel=1e-9)


def test_odometry_bad_input_messages():
    with pytest.raises(ValueError, match=r"\(N,3\)"):
        metrics.snippet_ate(np.zeros((5, 2)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="same shape"):
        metrics.snippet_ate(np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="at least 5"):
        metrics.snippet_ate_stats(np.tile(np.eye(4), (3, 1, 1)), np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(ValueError, match="align"):
        metrics.trajectory_ate(np.tile(np.eye(4), (3, 1, 1)), np.tile(np.eye(4), (3, 1, 1)), align="affine")
    with pytest.raises(ValueError, match=r"\(N,4,4\)"):
        metrics.trajectory_ate(np.zeros((3, 3, 4)), np.zeros((3, 3, 4)))


# ---------------------------------------------------------------------------------------------
# rays
# ---------------------------------------------------------------------------------------------
def _unit_rays(rng, b, h, w):
    r = rng.normal(size=(b, 3, h, w))
    r[:, 2] = np.abs(r[:, 2]) + 0.5
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def test_ray_angular_error_known_rotation():
    rng = np.random.default_rng(7)
    gt = _unit_rays(rng, 2, 6, 7)
    angle = math.radians(3.0)
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])  # rotation about z by 3 degrees
    axis_z = np.array([0, 0, 1.0])
    pred = np.einsum("ij,bjhw->bihw", rot, gt)
    # angle between r and R r for a rotation by a about z: cos = cos a + (1 - cos a) r_z^2
    rz = gt[:, 2]
    expected = np.degrees(np.arccos(np.clip(c + (1 - c) * rz**2, -1, 1)))
    got = metrics.ray_angular_error(torch.from_numpy(pred).float(), gt)
    assert got["mean_deg"] == pytest.approx(expected.mean(), rel=1e-3)
    assert got["median_deg"] == pytest.approx(np.median(expected), rel=1e-3)
    assert got["p95_deg"] == pytest.approx(np.percentile(expected, 95), rel=1e-3)
    assert got["p95_deg"] <= 3.0 + 1e-4
    # a ray on the rotation axis has zero error; mask selecting it
    gt2 = np.broadcast_to(axis_z[None, :, None, None], (1, 3, 2, 2)).copy()
    gt2[0, :, 0, 0] = [1.0, 0, 0]
    pred2 = np.einsum("ij,bjhw->bihw", rot, gt2)
    mask = np.zeros((2, 2), dtype=bool)
    mask[0, 0] = True
    assert metrics.ray_angular_error(pred2, gt2, mask=mask)["mean_deg"] == pytest.approx(3.0)
    assert metrics.ray_angular_error(pred2, gt2, mask=~mask)["mean_deg"] == pytest.approx(0.0, abs=1e-6)


def test_ray_angular_error_tiny_angle_and_normalisation():
    gt = np.zeros((1, 3, 1, 1))
    gt[0, 2] = 1.0
    eps = 1e-6
    pred = np.array([eps, 0.0, 1.0]).reshape(1, 3, 1, 1) * 5.0  # not unit: normalised inside
    got = metrics.ray_angular_error(pred, gt)
    assert got["mean_deg"] == pytest.approx(math.degrees(math.atan(eps)), rel=1e-6)


def test_ray_surface_cv_by_hand():
    # pixel rays (1,0,0) and (0,1,0) in two frames: mean (.5,.5,0), std (.5,.5,0) -> cv = 100 %
    rays = np.zeros((2, 3, 1, 2))
    rays[0, 0, 0, 0] = 1.0
    rays[1, 1, 0, 0] = 1.0
    rays[:, 2, 0, 1] = 1.0  # second pixel: identical rays -> cv 0
    assert metrics.ray_surface_cv(rays) == pytest.approx(50.0)
    mask = np.array([[True, False]])
    assert metrics.ray_surface_cv(rays, mask=mask) == pytest.approx(100.0)
    assert metrics.ray_surface_cv(rays, mask=~mask) == pytest.approx(0.0)


def test_ray_surface_cv_small_jitter_is_angle_spread():
    rng = np.random.default_rng(8)
    base = _unit_rays(rng, 1, 5, 5)
    sigma = 0.01
    jitter = base + rng.normal(scale=sigma, size=(400, 3, 5, 5))
    cv = metrics.ray_surface_cv(torch.from_numpy(jitter))
    # std of each component ~ sigma, so ||s|| ~ sqrt(3) sigma relative to a unit mean
    assert cv == pytest.approx(100 * math.sqrt(3) * sigma, rel=0.1)


def test_ray_bad_input_messages():
    with pytest.raises(ValueError, match=r"\(B,3,H,W\)"):
        metrics.ray_angular_error(np.zeros((1, 2, 3, 3)), np.zeros((1, 2, 3, 3)))
    with pytest.raises(ValueError, match="at least 2 frames"):
        metrics.ray_surface_cv(np.ones((1, 3, 2, 2)))
    with pytest.raises(TypeError, match="boolean"):
        metrics.ray_angular_error(np.ones((1, 3, 2, 2)), np.ones((1, 3, 2, 2)), mask=np.ones((2, 2)))
    with pytest.raises(ValueError, match="empty"):
        metrics.ray_angular_error(np.ones((1, 3, 2, 2)), np.ones((1, 3, 2, 2)), mask=np.zeros((2, 2), bool))


def test_ray_error_after_rotation_alignment():
    rng = np.random.default_rng(9)
    gt = _unit_rays(rng, 1, 6, 8)
    rot = random_rotation(rng)
    pred = np.einsum("ij,bjhw->bihw", rot, gt)  # the true surface in a rotated camera frame
    raw = metrics.ray_angular_error(pred, gt)
    aligned = metrics.ray_angular_error(pred, gt, align=True)
    assert raw["mean_deg"] > 1.0
    assert aligned["p95_deg"] == pytest.approx(0.0, abs=1e-5)
    expected_angle = math.degrees(math.acos((np.trace(rot) - 1) / 2))
    assert aligned["rotation_deg"] == pytest.approx(expected_angle, rel=1e-6)
    r = metrics.rotation_aligning_rays(pred, gt).numpy()
    np.testing.assert_allclose(r, rot.T, atol=1e-9)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_ray_moments_streaming_equals_batch():
    rng = np.random.default_rng(10)
    rays = _unit_rays(rng, 7, 4, 5) + rng.normal(scale=0.05, size=(7, 3, 4, 5))
    acc = metrics.RaySurfaceMoments()
    for chunk in (rays[:3], rays[3:4], rays[4:]):
        acc.update(torch.from_numpy(chunk).float())
    # independent per-pixel computation with numpy's std
    m = rays.mean(0)
    s = rays.std(0)
    expected = 100 * np.mean(np.linalg.norm(s, axis=0) / np.linalg.norm(m, axis=0))
    assert acc.cv() == pytest.approx(expected, rel=1e-5)
    assert metrics.ray_surface_cv(rays) == pytest.approx(expected, rel=1e-9)


def test_depth_errors_per_image_keeps_valid_images_and_scales():
    gt = np.ones((3, 1, 2, 2)) * np.array([2.0, 0.0, 5.0])[:, None, None, None]  # image 1 has no GT
    pred = np.ones_like(gt)
    per = metrics.depth_errors_per_image(pred, gt)
    assert per["index"].tolist() == [0, 2]
    np.testing.assert_allclose(per["scale"].numpy(), [2.0, 5.0])
    np.testing.assert_allclose(per["abs_rel"].numpy(), [0.0, 0.0], atol=1e-12)


def test_align_trajectory_recovers_gt():
    rng = np.random.default_rng(11)
    gt = random_trajectory(rng, 10)
    rot, t = random_rotation(rng), rng.normal(size=3)
    pred = gt.copy()
    pred[:, :3, :3] = rot @ gt[:, :3, :3]
    pred[:, :3, 3] = 2.5 * gt[:, :3, 3] @ rot.T + t
    aligned = metrics.align_trajectory(gt, pred)
    np.testing.assert_allclose(aligned[:, :3, 3], gt[:, :3, 3], atol=1e-8)
