"""evaluate.py: exact answers for a model that knows the truth, baselines, CLI and a real checkpoint."""

import hashlib
import json
import math

import numpy as np
import pytest
import torch
from PIL import Image

from nrs_lite import cameras, evaluate, metrics

H, W, N = 8, 12, 9


def _drive(n):
    """cam_to_world (n,4,4): forward 0.8 m per frame with a slow yaw and a little sideways drift."""
    poses = []
    for i in range(n):
        yaw = 0.05 * i
        T = np.eye(4)
        T[:3, :3] = [[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]]
        T[:3, 3] = [0.1 * i + 0.02 * i**2, 0.0, 0.8 * i]
        poses.append(T)
    return np.stack(poses)


def write_sequence(root, kind="range", n=N):
    """A tiny sequence in the on-disk format, written by hand (random images, known truth)."""
    rng = np.random.default_rng(0)
    root.mkdir(parents=True)
    (root / "rgb").mkdir()
    (root / "depth").mkdir()
    cam = cameras.Pinhole(6.0, 6.0, (W - 1) / 2, (H - 1) / 2, H, W)
    rays = cam.rays()[0].numpy().astype(np.float32)
    valid = np.ones((H, W), np.uint8)
    valid[0, :] = 0  # a row the camera does not see
    np.save(root / "rays.npy", rays)
    np.save(root / "valid.npy", valid)
    poses = _drive(n)
    (root / "poses.txt").write_text("".join(" ".join(f"{v:.12g}" for v in T[:3].ravel()) + "\n" for T in poses))
    ranges = []
    for i in range(n):
        Image.fromarray(rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)).save(root / "rgb" / f"{i:06d}.png")
        rng_range = rng.uniform(2.0, 30.0, size=(H, W)).astype(np.float32)
        rng_range[1, 1] = 0.0  # no ground truth here
        ranges.append(rng_range)
        gt = rng_range * rays[2] if kind == "z_depth" else rng_range
        np.save(root / "depth" / f"{i:06d}.npy", gt.astype(np.float32))
    meta = {
        "height": H,
        "width": W,
        "fps": 10.0,
        "source": "test",
        "licence": "test",
        "depth": kind,
        "camera": cam.to_meta(),
    }
    (root / "meta.json").write_text(json.dumps(meta))
    return np.stack(ranges), rays, poses


def _key(img):
    return hashlib.sha1((img * 255).round().to(torch.uint8).cpu().numpy().tobytes()).hexdigest()


class TruthModel(torch.nn.Module):
    """Knows every frame (looked up by its pixels): returns the true range, rays and poses.

    ``depth_scale``/``pose_scale`` scale the predictions (monocular: up to scale);
    ``constant`` predicts a constant depth; ``pose_noise`` perturbs the translations.
    """

    def __init__(
        self, root, ranges, rays, poses, depth_scale=1.0, pose_scale=1.0, constant=False, pose_noise=0.0, top_rows=0
    ):
        super().__init__()
        self.top_rows = top_rows  # corrupt the depth of these top rows
        from nrs_lite.data import load_image

        self.lookup = {_key(load_image(root / "rgb" / f"{i:06d}.png")): i for i in range(len(ranges))}
        self.ranges = torch.from_numpy(ranges).double()
        self.rays = torch.from_numpy(rays).double()
        self.poses = torch.from_numpy(poses)
        self.depth_scale, self.pose_scale, self.constant = depth_scale, pose_scale, constant
        self.noise = torch.from_numpy(np.random.default_rng(1).normal(scale=pose_noise, size=(len(ranges), 3)))

    def _ids(self, images):
        return [self.lookup[_key(im)] for im in images]

    def predict(self, images):
        ids = self._ids(images)
        depth = self.ranges[ids][:, None] * self.depth_scale
        # the truth has no range at the hole: fill with anything positive
        depth = torch.where(depth > 0, depth, torch.full_like(depth, 5.0))
        if self.constant:
            depth = torch.full_like(depth, 7.0)
        depth[:, :, : self.top_rows] *= 3.0
        return {"depth": depth.float(), "rays": self.rays.expand(len(ids), 3, H, W).float()}

    def pose(self, target, context):
        t, c = self._ids(target), self._ids(context)
        T = torch.linalg.inv(self.poses[c]) @ self.poses[t]
        T[:, :3, 3] = T[:, :3, 3] * self.pose_scale + self.noise[t]
        return T.float()


@pytest.fixture
def seq(tmp_path):
    root = tmp_path / "data" / "seq"
    return (root, *write_sequence(root))


def test_truth_model_scores_perfectly(seq, tmp_path):
    root, ranges, rays, poses = seq
    model = TruthModel(root, ranges, rays, poses, depth_scale=3.0, pose_scale=0.25)
    out = tmp_path / "out"
    m = evaluate.evaluate_model(model, evaluate.open_sequence(root), out_dir=out, progress=False)
    assert m["n_frames"] == N - 1  # the last frame has no successor
    d = m["depth"]
    assert d["kind"] == "range"
    assert d["abs_rel"] == pytest.approx(0.0, abs=1e-6) and d["a1"] == 1.0
    assert m["abs_rel_vs_constant"] == pytest.approx(0.0, abs=1e-5)
    assert m["depth_constant"]["abs_rel"] > 0.2
    assert m["pose"]["snippet_ate_mean"] == pytest.approx(0.0, abs=1e-6)
    assert m["pose"]["snippet_ate_mean_odometry"] > 1e-3  # the drive is not at constant speed and turn
    assert m["pose"]["n_snippets"] == N - 4  # N poses (frames 0..N-1) -> N-4 snippets
    assert m["pose"]["trajectory_ate_rmse"] == pytest.approx(0.0, abs=1e-5)
    assert m["pose"]["trajectory_scale"] == pytest.approx(4.0, rel=1e-5)
    assert m["rays"]["p95_deg"] == pytest.approx(0.0, abs=1e-3)
    assert m["ray_cv"] == pytest.approx(0.0, abs=1e-6)
    saved = np.load(out / "rays.npy")
    assert saved.shape == (3, H, W) and saved.dtype == np.float32
    np.testing.assert_allclose(saved, rays, atol=1e-6)
    traj = np.load(out / "trajectory.npz")
    assert traj["index"].tolist() == list(range(N))
    np.testing.assert_allclose(traj["gt_cam_to_world"], poses, atol=1e-5)
    samples = np.load(out / "samples.npz")
    assert samples["image"].shape == (evaluate.N_SAMPLES, 3, H, W)


def test_z_depth_ground_truth_is_compared_in_z(tmp_path):
    root = tmp_path / "zseq"
    ranges, rays, poses = write_sequence(root, kind="z_depth")
    model = TruthModel(root, ranges, rays, poses)  # predicts range; evaluation converts with Q_z
    m = evaluate.evaluate_model(model, evaluate.open_sequence(root), progress=False)
    assert m["depth"]["kind"] == "z_depth"
    assert m["depth"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    # without the conversion the error would be that of range vs z (rays off-axis are longer)
    wrong = metrics.depth_metrics(ranges, ranges * rays[2], crop=np.load(root / "valid.npy") > 0)
    assert wrong["abs_rel"] > 0.01


class AspectModel(TruthModel):
    """A camera with the wrong pixel aspect (fy 4 instead of 6) whose depth puts every 3D point at
    the true z: what forward motion cannot tell apart (the range differs, the z-depth does not)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        wrong = cameras.Pinhole(6.0, 4.0, (W - 1) / 2, (H - 1) / 2, H, W).rays()[0].double()
        self.ranges = self.ranges * self.rays[2] / wrong[2]  # same z along the wrong rays
        self.rays = wrong


def test_depth_z_is_the_z_of_the_predicted_points(seq):
    root, ranges, rays, poses = seq
    valid = np.load(root / "valid.npy") > 0
    model = AspectModel(root, ranges, rays, poses, depth_scale=2.0)
    m = evaluate.evaluate_model(model, evaluate.open_sequence(root), progress=False)
    assert m["depth"]["kind"] == "range" and m["depth_z"]["kind"] == "z_depth"
    assert m["depth"]["abs_rel"] > 0.01  # the ranges along the wrong rays are off...
    assert m["depth_z"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)  # ...their points' z are not
    # an imperfect prediction: the evaluation's z-depth errors equal the same metrics computed here
    model = TruthModel(root, ranges, rays, poses, top_rows=3)
    m = evaluate.evaluate_model(model, evaluate.open_sequence(root), progress=False)
    pred = np.where(ranges > 0, ranges, 5.0)
    pred[:, :3] *= 3.0
    frames = slice(0, N - 1)  # the last frame has no successor and is not evaluated
    want = metrics.depth_metrics(pred[frames] * rays[2], ranges[frames] * rays[2], crop=valid)
    for k in ("abs_rel", "sq_rel", "rmse", "a1"):
        assert m["depth_z"][k] == pytest.approx(want[k], rel=1e-5)
    assert m["depth_z"]["abs_rel"] != pytest.approx(m["depth"]["abs_rel"], rel=1e-3)


def test_no_depth_z_for_a_camera_that_sees_sideways(tmp_path):
    root = tmp_path / "wide"
    ranges, rays, poses = write_sequence(root)
    wide = cameras.Pinhole(0.5, 0.5, (W - 1) / 2, (H - 1) / 2, H, W).rays()[0].numpy().astype(np.float32)
    np.save(root / "rays.npy", wide)  # edge rays ~85 deg off the axis
    model = TruthModel(root, ranges, wide, poses)
    m = evaluate.evaluate_model(model, evaluate.open_sequence(root), progress=False)
    assert "depth" in m and "depth_z" not in m


def test_constant_model_equals_constant_baseline_and_noisy_poses_score(seq):
    root, ranges, rays, poses = seq
    model = TruthModel(root, ranges, rays, poses, constant=True, pose_noise=0.3)
    m = evaluate.evaluate_model(model, evaluate.open_sequence(root), progress=False)
    for k in metrics.DEPTH_KEYS:
        assert m["depth"][k] == pytest.approx(m["depth_constant"][k], rel=1e-9)
    assert m["abs_rel_vs_constant"] == pytest.approx(1.0)
    assert m["pose"]["snippet_ate_mean"] > 0.01


def test_frames_selection_and_runs(seq):
    root, ranges, rays, poses = seq
    model = TruthModel(root, ranges, rays, poses, pose_noise=0.1)
    m = evaluate.evaluate_model(model, evaluate.open_sequence(root, frames="2:6"), progress=False)
    assert m["n_frames"] == 4
    assert m["pose"]["n_snippets"] == 1  # frames 2..6 = one 5-frame snippet
    # the same snippet by hand: the model's relative poses T_{i+1 from i} of frames 2..6, chained
    rel = []
    for i in range(2, 6):
        T = np.linalg.inv(poses[i + 1]) @ poses[i]
        T[:3, 3] += model.noise[i].numpy()
        rel.append(T)
    pred = metrics.chain_relative_poses(np.stack(rel)).numpy()
    gt = np.linalg.inv(poses[2]) @ poses[2:7]
    assert m["pose"]["snippet_ate_mean"] == pytest.approx(metrics.snippet_ate(gt[:, :3, 3], pred[:, :3, 3]), rel=1e-5)
    # the mean-odometry baseline of the same frames, from their true poses alone
    assert m["pose"]["snippet_ate_mean_odometry"] == pytest.approx(metrics.mean_odometry_errors([poses[2:7]])[0], rel=1e-5)
    # two separate runs: no snippet spans the gap; the baseline's mean step pools both runs' steps
    m2 = evaluate.evaluate_model(model, evaluate.open_sequence(root, frames=[0, 1, 2, 3, 5, 6]), progress=False)
    assert m2["pose"]["n_snippets"] == 1 and "trajectory_ate_rmse" not in m2["pose"]
    pooled = metrics.mean_odometry_errors([poses[0:5], poses[5:8]])
    assert m2["pose"]["snippet_ate_mean_odometry"] == pytest.approx(pooled[0], rel=1e-5)
    assert pooled[0] != pytest.approx(metrics.mean_odometry_errors([poses[0:5]])[0])  # the pooling shows


def test_garg_crop_ignores_the_top_rows(seq):
    root, ranges, rays, poses = seq
    model = TruthModel(root, ranges, rays, poses, top_rows=3)  # the Garg crop starts at row int(0.408 * 8) = 3
    full = evaluate.evaluate_model(model, evaluate.open_sequence(root), progress=False)
    cropped = evaluate.evaluate_model(model, evaluate.open_sequence(root), progress=False, crop="garg")
    assert full["depth"]["abs_rel"] > 0.05
    assert cropped["depth"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="crop"):
        evaluate.evaluate_model(model, evaluate.open_sequence(root), progress=False, crop="eigen")


def test_parse_frames_and_errors(tmp_path):
    assert evaluate.parse_frames("3:7") == [3, 4, 5, 6]
    assert evaluate.parse_frames("0:10:4") == [0, 4, 8]
    assert evaluate.parse_frames("5,1,3") == [1, 3, 5]
    assert evaluate.parse_frames(None) is None
    with pytest.raises(ValueError, match="frames"):
        evaluate.parse_frames("a:b")
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        evaluate.evaluate(tmp_path / "missing.pt", tmp_path)
    assert evaluate.main(["--checkpoint", str(tmp_path / "missing.pt"), "--data", str(tmp_path)]) == 2


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A real checkpoint: 2 training steps of nrs_dummy on a tiny synthetic fisheye drive."""
    from nrs_lite import train

    tmp = tmp_path_factory.mktemp("trained")
    cfg = train.load_config(
        None,
        {
            "data.root": str(tmp / "data"),
            "data.val_sequence": "val",
            "out": str(tmp / "run"),
            "data.synthetic": {"camera": "fisheye", "size": [32, 64], "train_frames": 5, "val_frames": 6, "seed": 0},
            "train.steps": 2,
            "train.batch_size": 2,
            "train.progress": False,
            "model.camera_mode": "nrs_dummy",
            "schedules.window.start": 5,
            "schedules.window.end": 5,
        },
        fast=False,
    )
    train.Trainer(cfg).train()
    return tmp


def test_cli_on_a_real_checkpoint(trained):
    from nrs_lite.__main__ import main

    out = trained / "eval" / "metrics.json"
    rc = main(
        [
            "evaluate",
            "--checkpoint",
            str(trained / "run" / "checkpoint.pt"),
            "--data",
            str(trained / "data" / "val"),
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    m = json.loads(out.read_text())
    assert set(metrics.DEPTH_KEYS) <= set(m["depth"]) and m["depth"]["kind"] == "range"
    assert {"snippet_ate_mean", "snippet_ate_std"} <= set(m["pose"])
    assert {"mean_deg", "median_deg", "p95_deg"} <= set(m["rays"])
    assert m["camera_mode"] == "nrs_dummy" and m["n_frames"] == 5
    assert all(math.isfinite(v) for v in m["depth"].values() if isinstance(v, float))
    assert np.load(out.parent / "rays.npy").shape == (3, 32, 64)
