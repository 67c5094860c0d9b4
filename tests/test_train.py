"""Trainer: flips, exact resume, torchrun (2 CPU ranks stay identical), config errors, checkpoints.

Tiny sizes: one 32x64 fisheye drive of 6 frames generated once for the whole module.
"""

import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

from nrs_lite import cameras, losses, poses, projection, warp
from nrs_lite.checks import is_int, is_number
from nrs_lite.model import CAMERA_MODES, NRSModel, flip_pose, flip_rays
from nrs_lite.train import ConfigError, Trainer, flip_batch, generate_synthetic, load_checkpoint, load_config

ROOT = Path(__file__).resolve().parent.parent
SPEC = {"camera": "fisheye", "size": [32, 64], "train_frames": 6, "val_frames": 0, "seed": 0}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("data") / "fisheye"
    generate_synthetic(root, SPEC)
    return root


def tiny(data, out, **over):
    o = {"data.root": str(data), "out": str(out), "train.steps": 5, "train.batch_size": 2,
         "train.log_every": 1, "train.checkpoint_every": 100, "train.progress": False,
         "schedules.window.start": 5, "schedules.window.end": 5}
    o.update(over)
    return load_config(None, o, fast=False)


def read_log(out):
    with open(Path(out) / "losses.csv", newline="") as f:
        return list(csv.DictReader(f))


# ----------------------------------------------------------------------------------------------
# flips
# ----------------------------------------------------------------------------------------------
def _two_views():
    """Target and context rendered through a 48x96 fisheye (zoo) with a strong yaw + sideways step
    between them: a mirrored world differs from the original only through such motion."""
    from nrs_lite import synth, zoo

    H, W = 48, 96
    zc = zoo.make_camera("fisheye", H, W)
    scene = synth.urban_canyon(0)
    C0 = synth.drive(scene, 1, start=20.0)[0] @ zc.mount
    a = torch.tensor(0.12, dtype=torch.float64)
    step = torch.eye(4, dtype=torch.float64)
    step[0, 0], step[0, 2], step[2, 0], step[2, 2] = a.cos(), a.sin(), -a.sin(), a.cos()  # yaw
    step[:3, 3] = torch.tensor([0.6, 0.0, 1.0], dtype=torch.float64)
    C1 = C0 @ step
    rays = zc.rays().double()
    out = synth.render(scene, rays, torch.stack([C0, C1]), supersample=2)
    batch = {"image": out["image"][:1].float(), "context": out["image"][1:][None].float(),
             "depth": out["range"][:1].float(), "valid": out["valid"][:1] & zc.valid_mask(),
             "rays": rays.float(), "T_ctx_from_tgt": (torch.linalg.inv(C1) @ C0)[None, None].float()}
    return batch, zc.to_meta()


def _warp_error(batch, rays, project):
    """Mean photometric error (eq. 5) of the context warped into the target with the given
    geometry, over the target pixels the projection maps into the context."""
    points = batch["depth"] * rays
    uv, valid = project(poses.transform_points(batch["T_ctx_from_tgt"][:, 0], points))
    synth, m = warp.warp(batch["context"][:, 0], uv, valid)
    seen = batch["valid"] & (batch["depth"] > 0)
    use = m & seen
    assert use.sum() > 0.5 * seen.sum()  # most pixels compared
    return float(losses.photometric_error(batch["image"], synth)[use].mean())


def test_flip_gives_the_images_of_the_mirrored_world():
    batch, meta = _two_views()
    model = NRSModel({"camera_mode": "oracle", "height": 64, "width": 96, "camera": meta})
    model.height, model.width = 48, 96  # the camera of these two views
    tau = float(projection.angular_pitch(batch["rays"]).item()) ** 2 * 0.09

    def softmax(rays):
        return lambda p: projection.softmax_project(p, rays, tau, window=21, return_valid=True)

    def analytic(flipped):
        return lambda p: model._camera({}, torch.tensor([flipped]), 1, p.device, p.dtype).project(p)

    identity = float(losses.photometric_error(batch["image"], batch["context"][:, 0])[batch["valid"]].mean())
    base = _warp_error(batch, batch["rays"], analytic(False))
    assert base < 0.7 * identity  # the true geometry explains the images
    flipped = flip_batch(batch, torch.tensor([True]))
    assert torch.equal(flipped["rays"], flip_rays(batch["rays"]))
    assert torch.equal(flipped["image"], batch["image"].flip(-1))
    # flipped images + flipped-and-negated rays + mirrored poses S T S: as consistent as the
    # original, with the mirrored analytic camera (cx -> W-1-cx) and with the softmax on the rays
    assert abs(_warp_error(flipped, flipped["rays"], analytic(True)) - base) < 0.01
    assert _warp_error(flipped, flipped["rays"], softmax(flipped["rays"])) < 1.1 * base
    # wrong flips do not explain the images: rays flipped without negating x, or poses not mirrored
    wrong_rays = batch["rays"].flip(-1)
    assert _warp_error(flipped, wrong_rays, softmax(wrong_rays)) > 1.8 * base
    not_mirrored = dict(flipped, T_ctx_from_tgt=batch["T_ctx_from_tgt"])
    assert _warp_error(not_mirrored, flipped["rays"], analytic(True)) > 1.8 * base


def _true_batch(data):
    from nrs_lite.data import SequenceDataset

    ds = SequenceDataset(data, context=(-1, 1))
    return {k: (v[None] if isinstance(v, torch.Tensor) else v) for k, v in ds[1].items()}, ds


def test_flip_batch_flips_only_selected_items(data):
    batch, _ = _true_batch(data)
    two = {k: torch.cat([v, v]) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
    out = flip_batch(two, torch.tensor([False, True]))
    assert torch.equal(out["image"][0], two["image"][0])
    assert torch.equal(out["image"][1], two["image"][1].flip(-1))
    assert torch.equal(out["depth"][1], two["depth"][1].flip(-1))
    assert torch.allclose(out["rays"][1, 0], -two["rays"][1, 0].flip(-1))


def test_jittered_network_inputs_are_contiguous_nchw(data, tmp_path):
    # torchvision's ColorJitter returns channels-last strides; fed to the networks as they are, every
    # convolution copied its weights to that layout in the forward and the backward (bench/train_step.py)
    trainer = Trainer(tiny(data, tmp_path, **{"augment.jitter_prob": 1.0}))
    batch = next(iter(trainer._loader()))
    out = trainer._augment(batch)
    assert out["net_image"].is_contiguous() and out["net_context"].is_contiguous()
    assert not torch.equal(out["net_image"], out["image"])  # the jitter was applied


# ----------------------------------------------------------------------------------------------
# exact resume, determinism, checkpoints
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def full_run(data, tmp_path_factory):
    """An uninterrupted 5-step run (2 epochs of 2 batches + 1 step), shared by the tests below."""
    out = tmp_path_factory.mktemp("full")
    Trainer(tiny(data, out)).train()
    return out


def test_resume_continues_exactly(data, full_run, tmp_path):
    part = Trainer(tiny(data, tmp_path / "part", **{"train.stop_after": 3}))
    part.train()
    assert part.step == 3 and len(read_log(tmp_path / "part")) == 3  # stopped mid-epoch 1
    resumed = Trainer(tiny(data, tmp_path / "part"), resume=True)
    assert resumed.step == 3 and resumed.epoch == 1 and resumed.position == 1
    resumed.train()
    a, b = read_log(full_run), read_log(tmp_path / "part")
    assert [r["step"] for r in b] == ["1", "2", "3", "4", "5"]
    for ra, rb in zip(a, b):
        assert ra["loss"] == rb["loss"], (ra, rb)  # bitwise: the printed floats are identical
    fa = torch.load(full_run / "checkpoint.pt", weights_only=True)["model"]
    fb = torch.load(tmp_path / "part" / "checkpoint.pt", weights_only=True)["model"]
    assert all(torch.equal(fa[k], fb[k]) for k in fa)


def test_weight_average_follows_the_formula_resumes_exactly_and_is_what_evaluation_loads(data, tmp_path):
    """train.ema_decay: after each step avg <- avg + w (weights - avg), w = 1 - min(decay, (1+n)/(10+n)),
    checked against the weights recorded after every step; a run stopped and resumed ends with the same
    average bit for bit; load_checkpoint gives the average (average=False: the last weights)."""
    decay, snaps = 0.5, []
    over = {"train.ema_decay": decay, "model.camera_mode": "oracle"}
    record = lambda tr, row, out: snaps.append({k: v.detach().clone() for k, v in tr.model.state_dict().items()})  # noqa: E731
    tr = Trainer(tiny(data, tmp_path / "full", **over), callback=record)
    start = {k: v.detach().clone() for k, v in tr.model.state_dict().items()}
    tr.train()
    names = tr.ema.names
    assert any(n.endswith("running_mean") for n in names) and "lambda_r" not in names
    expected = {n: start[n].double() for n in names}
    for n_update, snap in enumerate(snaps):
        w = 1 - min(decay, (1 + n_update) / (10 + n_update))
        for n in names:
            expected[n] = expected[n] + w * (snap[n].double() - expected[n])
    got = dict(zip(names, tr.ema.values))
    for n in names:
        assert torch.allclose(got[n].double(), expected[n], atol=1e-6, rtol=1e-5), n
    moved = [n for n in names if not torch.equal(got[n], snaps[-1][n])]
    assert moved, "the average equals the last weights: nothing was averaged"

    part = Trainer(tiny(data, tmp_path / "part", **over, **{"train.stop_after": 2}))
    part.train()
    resumed = Trainer(tiny(data, tmp_path / "part", **over), resume=True)
    resumed.train()
    fa = torch.load(tmp_path / "full" / "checkpoint.pt", weights_only=True)["ema"]
    fb = torch.load(tmp_path / "part" / "checkpoint.pt", weights_only=True)["ema"]
    assert fa["updates"] == fb["updates"] == len(snaps)
    ta, tb = fa["tensors"], fb["tensors"]
    assert ta.keys() == tb.keys() == set(names) and all(torch.equal(ta[k], tb[k]) for k in ta)

    averaged, _ = load_checkpoint(tmp_path / "full" / "checkpoint.pt")
    last, _ = load_checkpoint(tmp_path / "full" / "checkpoint.pt", average=False)
    for n in moved:
        assert torch.equal(averaged.state_dict()[n], got[n]) and torch.equal(last.state_dict()[n], snaps[-1][n])
    from nrs_lite import evaluate

    ck = tmp_path / "full" / "checkpoint.pt"
    on_avg, on_last = (evaluate.evaluate(ck, data, frames=[2, 3], progress=False, average=a) for a in (True, False))
    assert (on_avg["weights"], on_last["weights"]) == ("average", "last")
    assert on_avg["depth"]["abs_rel"] != on_last["depth"]["abs_rel"]
    # "weights" says what was loaded, not what the config asked for: a checkpoint of an ema_decay run
    # without its average (e.g. edited by hand) is evaluated, and reported, with its last weights
    stripped = torch.load(ck, weights_only=True)
    del stripped["ema"]
    torch.save(stripped, tmp_path / "stripped.pt")
    on_stripped = evaluate.evaluate(tmp_path / "stripped.pt", data, frames=[2, 3], progress=False)
    assert on_stripped["weights"] == "last" and on_stripped["depth"] == on_last["depth"]

    with pytest.raises(ConfigError, match="train.ema_decay: expected null or a number in \\(0, 1\\), got 1"):
        Trainer(tiny(data, tmp_path / "bad", **{"train.ema_decay": 1}))
    Trainer(tiny(data, tmp_path / "plain", **{"model.camera_mode": "oracle"})).train()  # no average in it
    with pytest.raises(ConfigError, match="has no weight average"):
        Trainer(tiny(data, tmp_path / "plain", **over), resume=True)


def test_another_seed_gives_another_run(data, full_run, tmp_path):
    tr = Trainer(tiny(data, tmp_path / "c", seed=1))
    row, _ = tr.train_step(next(iter(tr._loader())))
    assert row["loss"] != float(read_log(full_run)[0]["loss"])


def test_a_runs_config_yaml_is_a_config_that_trains_it_again(data, full_run, tmp_path):
    """<out>/config.yaml is the config as given (no height, width or camera from the data), so
    load_config takes it, and with another out it trains the same run again."""
    given = tiny(data, full_run)
    assert load_config(full_run / "config.yaml", fast=False) == given
    again = Trainer(load_config(full_run / "config.yaml", {"out": str(tmp_path / "again")}, fast=False))
    again.train()
    assert [r["loss"] for r in read_log(tmp_path / "again")] == [r["loss"] for r in read_log(full_run)]


def test_load_checkpoint_gives_a_model_for_evaluation(full_run):
    model, cfg = load_checkpoint(full_run / "checkpoint.pt")
    assert cfg["model"]["camera_mode"] == "nrs_dummy" and cfg["model"]["height"] == 32
    assert not model.training and model.lambda_r.item() == 1.0  # the residual fully in at the end
    with torch.no_grad():
        pred = model.predict(torch.rand(2, 3, 32, 64))
        T = model.pose(torch.rand(2, 3, 32, 64), torch.rand(2, 3, 32, 64))
    assert pred["depth"].shape == (2, 1, 32, 64) and pred["rays"].shape == (2, 3, 32, 64)
    assert torch.allclose(pred["rays"].norm(dim=1), torch.ones(2, 32, 64), atol=1e-5)
    assert T.shape == (2, 4, 4)


@pytest.mark.parametrize("mode", CAMERA_MODES)
def test_every_camera_mode_takes_a_step(data, tmp_path, mode):
    tr = Trainer(tiny(data, tmp_path / mode, **{"model.camera_mode": mode}))
    before = {k: v.clone() for k, v in tr.model.depth_net.state_dict().items()}
    row, out = tr.train_step(next(iter(tr._loader())))
    assert 0 < row["loss"] < 1 and out["mask"].any()
    changed = [k for k, v in tr.model.depth_net.state_dict().items() if not torch.equal(v, before[k])]
    assert changed
    assert torch.allclose(out["pred"]["rays"].norm(dim=1), torch.ones(()), atol=1e-5)
    if mode in ("nrs_dummy", "nrs_known"):
        assert out["pred"]["ray_residual"] is not None
    if mode == "pinhole_learned":
        assert out["pred"]["intrinsics"].shape == (2, 4)


def _template_vs_pinhole(data, step_fraction):
    """template_known (softmax projection on the known-K template) against pinhole_known (eq. 3)
    with the TRUE range and pose of the tiny drive, at the default schedules' ``step_fraction``.
    Returns (fraction of pinhole-usable pixels whose two syntheses agree, median and 10th
    percentile over them of |d uv/d range| softmax / pinhole)."""
    from nrs_lite.schedules import TrainingSchedules

    batch, ds = _true_batch(data)
    meta = ds.meta(ds.items[0][0])["camera"]
    cfg = {"height": 32, "width": 64, "camera": meta}
    tk, pk = NRSModel({**cfg, "camera_mode": "template_known"}), NRSModel({**cfg, "camera_mode": "pinhole_known"})
    s = load_config(None, {}, fast=False)["schedules"]
    steps = 100
    sched = TrainingSchedules(steps, s["lambda_r"], s["temperature"], s["window"], s["coarse_until"],
                              pitch=float(projection.angular_pitch(tk.template).nanmedian()))
    at = sched.at(int(step_fraction * (steps - 1)))
    with torch.no_grad():
        pred_t, pred_p = tk.predict(batch["image"]), pk.predict(batch["image"])
    seen = (batch["depth"][:, 0] > 0) & batch["valid"][:, 0]
    agree, used, ratios = 0, 0, []
    for c in range(batch["context"].shape[1]):
        T = batch["T_ctx_from_tgt"][:, c]
        out = []
        for model, pred in ((pk, pred_p), (tk, pred_t)):
            depth = batch["depth"].clone().requires_grad_(True)
            pt = depth * pred_t["rays"]  # the same points for both cameras
            center = None if pred["template"] is None else model.window_center(pred["template"], depth, T)
            uv, valid = model.project(pred["camera"], poses.transform_points(T, pt), at, center=center)
            synth, m = warp.warp(batch["context"][:, c], uv.detach(), valid)
            grad = torch.stack([torch.autograd.grad(uv[..., k].sum(), depth, retain_graph=True)[0][:, 0]
                                for k in range(2)], -1)
            out.append((synth, m[:, 0] & seen, grad))
        (sp, mp, gp), (st, mt, gt) = out
        agree += int((mp & mt & ((st - sp).abs().mean(1) < 0.05)).sum())
        used += int(mp.sum())
        both = mp & mt
        ratios.append(gt[both].norm(dim=-1) / gp[both].norm(dim=-1).clamp_min(1e-9))
    r = torch.cat(ratios)
    assert used > 0.2 * seen.numel()  # the true geometry maps most pixels into the contexts
    return agree / used, float(r.median()), float(r.quantile(0.1))


@pytest.mark.parametrize("step_fraction", [0.0, 1.0])
def test_template_known_projects_like_pinhole_known(data, step_fraction):
    """PH-K is geometrically the pinhole of the known K: with true depth and pose its softmax
    projection (window, coarse association, temperature of the default schedules) must give the
    same synthesized image as the analytic projection on >= 90% of the usable pixels, and the same
    depth gradient d uv / d range (the training signal), at the start and the end of training."""
    agree, ratio_median, ratio_p10 = _template_vs_pinhole(data, step_fraction)
    assert agree >= 0.9, f"syntheses agree on {agree:.3f} of the pixels"
    assert 0.7 < ratio_median < 1.3 and ratio_p10 > 0.2, f"gradient ratio median {ratio_median:.3f}, p10 {ratio_p10:.3f}"


def test_coarse_temperature_counts_half_resolution_pitches():
    """A width in pitches is a width in pitches of the searched surface: the coarse association's
    half-resolution rays have twice the pitch, so 4x the temperature; absolute temperatures stay."""
    from nrs_lite.schedules import TrainingSchedules

    pitch = 0.01
    s = TrainingSchedules(10, temperature={"start_pitches": 1.0, "end_pitches": 1.0}, window={"start": 5},
                          coarse_until=0.5, pitch=pitch)
    assert s.at(0)["coarse"] and not s.at(9)["coarse"]
    assert s.at(9)["temperature"] == pytest.approx(pitch ** 2)
    assert s.at(0)["temperature"] == pytest.approx((2 * pitch) ** 2)
    a = TrainingSchedules(10, temperature={"start": 1e-3, "end": 1e-3}, window={"start": 5}, coarse_until=0.5)
    assert a.at(0)["temperature"] == pytest.approx(1e-3) == a.at(9)["temperature"]


# ----------------------------------------------------------------------------------------------
# torchrun: 2 CPU ranks, gloo, DDP, weights identical on both ranks
# ----------------------------------------------------------------------------------------------
def test_torchrun_two_ranks_keep_identical_weights(data, tmp_path):
    cfg = {"data": {"root": str(data)}, "out": str(tmp_path / "ddp"),
           "train": {"steps": 3, "batch_size": 1, "log_every": 1, "progress": False, "write_rank_hashes": True},
           "schedules": {"window": {"start": 5, "end": 5}}}
    path = tmp_path / "ddp.yaml"
    path.write_text(yaml.safe_dump(cfg))
    env = dict(os.environ, OMP_NUM_THREADS="1", NRS_FAST="0")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "nrs_lite", "train", "--config", str(path)]
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    h0 = (tmp_path / "ddp" / "weights_rank0.sha256").read_text().split()
    h1 = (tmp_path / "ddp" / "weights_rank1.sha256").read_text().split()
    assert len(h0) == 2 and h0 == h1  # parameters as trained, then the full state
    rows = read_log(tmp_path / "ddp")
    assert [r["step"] for r in rows] == ["1", "2", "3"]  # rank 0 alone logs
    ck = torch.load(tmp_path / "ddp" / "checkpoint.pt", weights_only=True)
    assert ck["data"]["world_size"] == 2 and ck["step"] == 3


# ----------------------------------------------------------------------------------------------
# configuration errors: one clear line each
# ----------------------------------------------------------------------------------------------
def _one_line(exc):
    msg = str(exc)
    assert msg and "\n" not in msg
    return msg


def test_unknown_mode_is_one_line():
    with pytest.raises(ConfigError) as info:
        load_config(None, {"model.camera_mode": "fisheye_magic"}, fast=False)
    msg = _one_line(info.value)
    assert "fisheye_magic" in msg and "nrs_dummy" in msg


def test_unknown_key_is_one_line():
    with pytest.raises(ConfigError) as info:
        load_config(None, ["train.stepz=3"], fast=False)
    assert "stepz" in _one_line(info.value)


@pytest.mark.parametrize("key, value", [("train.steps", "true"), ("train.batch_size", "false"), ("train.lr", "true"),
                                        ("train.ray_lr_scale", "true"), ("train.automask_from", "true"),
                                        ("model.pose_rotation_scale", "true")])
def test_a_flag_where_a_number_belongs_is_one_line(key, value, data, tmp_path):
    # YAML's true is Python's True, an int: without nrs_lite.checks steps=true would train one step
    with pytest.raises(ConfigError) as info:
        Trainer(tiny(data, tmp_path / "f", **{key: yaml.safe_load(value)}))
    msg = _one_line(info.value)
    assert key in msg and ("True" in msg or "False" in msg)


def test_number_predicates_take_numpy_numbers_and_refuse_bools():
    assert is_int(3) and is_int(np.int64(3)) and not is_int(True) and not is_int(3.0) and not is_int("3")
    assert is_number(0.5) and is_number(np.float32(0.5)) and is_number(2) and not is_number(False)
    assert not is_number(None) and not is_number("0.5") and not is_number(torch.tensor(0.5))


def test_overrides_read_numbers_as_numbers():
    cfg = load_config(None, ["train.lr=1e-3", "train.steps=7", "out=runs/x1", "model.camera_mode=oracle"], fast=False)
    assert cfg["train"]["lr"] == 1e-3 and cfg["train"]["steps"] == 7
    assert cfg["out"] == "runs/x1" and cfg["model"]["camera_mode"] == "oracle"


def test_window_larger_than_image_is_one_line(data, tmp_path):
    with pytest.raises(ConfigError) as info:
        Trainer(tiny(data, tmp_path / "w", **{"schedules.window.start": 41, "schedules.window.end": 41}))
    msg = _one_line(info.value)
    assert "41" in msg and "32x64" in msg


def test_missing_data_is_one_line(tmp_path):
    with pytest.raises(ConfigError) as info:
        Trainer(load_config(None, {"data.root": str(tmp_path / "nowhere"), "out": str(tmp_path / "o")}, fast=False))
    msg = _one_line(info.value)
    assert "nowhere" in msg and "data.synthetic" in msg


def test_the_camera_has_its_own_learning_rate_group(data, tmp_path):
    trainer = Trainer(tiny(data, tmp_path / "lr", **{"train.ray_lr_scale": 25.0}))
    groups = {g["name"]: g for g in trainer.optimizer.param_groups}
    assert groups["camera"]["lr"] == pytest.approx(25.0 * groups["networks"]["lr"])
    ray = {id(p) for p in trainer.model.depth_net.ray_decoder.parameters()}
    assert {id(p) for p in groups["camera"]["params"]} == ray
    assert not ray & {id(p) for p in groups["networks"]["params"]}
    n = sum(len(g["params"]) for g in trainer.optimizer.param_groups)
    assert n == len(list(trainer.model.parameters()))
    with pytest.raises(ConfigError) as info:
        Trainer(tiny(data, tmp_path / "lr0", **{"train.ray_lr_scale": 0}))
    assert "ray_lr_scale" in _one_line(info.value)


def test_step_decay_scales_every_learning_rate_from_its_fraction_on(data, tmp_path):
    over = {"train.lr_decay_at": 0.6, "train.lr_decay_factor": 0.1, "train.ray_lr_scale": 10.0}
    trainer = Trainer(tiny(data, tmp_path / "decay", **over))
    trainer.train()
    lrs = [float(r["lr"]) for r in read_log(tmp_path / "decay")]
    assert lrs == pytest.approx([2e-4] * 3 + [2e-5] * 2)  # steps 1-3 before 0.6 x 5, steps 4-5 after
    groups = {g["name"]: g["lr"] for g in trainer.optimizer.param_groups}
    assert groups["camera"] == pytest.approx(10 * 2e-5)
    # train.ray_lr_decay_at: the ray group alone, on top of the common decay
    ray_only = Trainer(tiny(data, tmp_path / "raydecay", **{"train.ray_lr_decay_at": 0.2, "train.ray_lr_scale": 10.0}))
    ray_only.train()
    assert [float(r["lr"]) for r in read_log(tmp_path / "raydecay")] == pytest.approx([2e-4] * 5)
    groups = {g["name"]: g["lr"] for g in ray_only.optimizer.param_groups}
    assert groups["camera"] == pytest.approx(10 * 2e-4 * 0.1) and groups["networks"] == pytest.approx(2e-4)
    both = Trainer(tiny(data, tmp_path / "both", **dict(over, **{"train.ray_lr_decay_at": 0.2})))
    both.train()
    assert {g["name"]: g["lr"] for g in both.optimizer.param_groups}["camera"] == pytest.approx(10 * 2e-4 * 0.01)
    for bad in ({"train.lr_decay_at": 1.5}, {"train.lr_decay_at": 0.5, "train.lr_decay_factor": 0},
                {"train.ray_lr_decay_at": -0.1}):
        with pytest.raises(ConfigError) as info:
            Trainer(tiny(data, tmp_path / "bad", **bad))
        assert "lr_decay" in _one_line(info.value)


def test_a_checkpoint_naming_the_camera_group_ray_decoder_resumes_with_its_decay(data, tmp_path):
    """Checkpoints before 2026-12-25 named the camera's Adam group "ray_decoder": resumed, the group is
    "camera" again and train.ray_lr_decay_at still reaches it (as in one uninterrupted run)."""
    over = {"train.ray_lr_decay_at": 0.6, "train.ray_lr_scale": 10.0}
    part = Trainer(tiny(data, tmp_path / "old", **over, **{"train.stop_after": 2}))
    part.train()
    ck = torch.load(tmp_path / "old" / "checkpoint.pt", weights_only=True)
    ck["optimizer"]["param_groups"][1]["name"] = "ray_decoder"
    torch.save(ck, tmp_path / "old" / "checkpoint.pt")
    resumed = Trainer(tiny(data, tmp_path / "old", **over), resume=True)
    assert [g["name"] for g in resumed.optimizer.param_groups] == ["networks", "camera"]
    resumed.train()
    whole = Trainer(tiny(data, tmp_path / "whole", **over))
    whole.train()
    lrs = [{g["name"]: g["lr"] for g in t.optimizer.param_groups} for t in (resumed, whole)]
    assert lrs[0] == lrs[1] and lrs[0]["camera"] == pytest.approx(10 * 2e-4 * 0.1)


def test_radial_camera_learns_at_the_ray_learning_rate(data, tmp_path):
    trainer = Trainer(tiny(data, tmp_path / "radial", **{"train.ray_lr_scale": 50.0, "model.ray_residual": "radial"}))
    groups = {g["name"]: g for g in trainer.optimizer.param_groups}
    assert groups["camera"]["lr"] == pytest.approx(50.0 * groups["networks"]["lr"])
    assert {id(p) for p in groups["camera"]["params"]} == {id(p) for p in trainer.model.ray_radial.parameters()}
    assert sum(len(g["params"]) for g in trainer.optimizer.param_groups) == len(list(trainer.model.parameters()))


def test_global_intrinsics_are_one_learned_pinhole_at_the_camera_learning_rate(data, tmp_path):
    over = {"model.camera_mode": "pinhole_learned", "model.intrinsics": "global", "train.ray_lr_scale": 50.0}
    trainer = Trainer(tiny(data, tmp_path / "global", **over))
    model = trainer.model
    assert model.depth_net.intrinsics_head is None and tuple(model.intrinsics_logits.shape) == (4,)
    groups = {g["name"]: g for g in trainer.optimizer.param_groups}
    assert groups["camera"]["lr"] == pytest.approx(50.0 * groups["networks"]["lr"])
    assert [id(p) for p in groups["camera"]["params"]] == [id(model.intrinsics_logits)]
    # it starts at the dummy calibration (fx, fy) = (W/2, H/2), c at the image centre, for every image;
    # a flipped image sees the same camera mirrored: cx -> W-1-cx
    pred = model.predict(torch.rand(3, 3, 32, 64), flipped=torch.tensor([False, True, False]))
    k = pred["intrinsics"]
    assert torch.allclose(k[:, :2], torch.tensor([32.0, 16.0]).expand(3, 2), atol=1e-4)
    assert torch.allclose(k[:, 3], torch.full((3,), 15.5)) and torch.allclose(k[:, 2], torch.full((3,), 31.5))
    with torch.no_grad():
        model.intrinsics_logits[2] += 1.0  # cx = sigmoid(1) * 63 = 46.06
    k = model.predict(torch.rand(2, 3, 32, 64), flipped=torch.tensor([False, True]))["intrinsics"]
    assert k[0, 2].item() == pytest.approx(63 / (1 + math.exp(-1))) and k[1, 2].item() == pytest.approx(63 - k[0, 2].item())
    before = model.intrinsics_logits.detach().clone()
    trainer.train()
    assert not torch.equal(model.intrinsics_logits.detach(), before)  # the camera trains
    for bad, what in (({"model.intrinsics": "per_image"}, "per_frame"),
                      ({"model.intrinsics": "global", "model.camera_mode": "pinhole_dummy"}, "pinhole_learned")):
        with pytest.raises(ConfigError) as info:
            Trainer(tiny(data, tmp_path / "bad", **dict(over, **bad)))
        assert "model.intrinsics" in _one_line(info.value) and what in _one_line(info.value)


def test_grid_residual_is_one_surface_for_the_camera_and_follows_flips():
    cfg = {"camera_mode": "nrs_dummy", "height": 32, "width": 64, "ray_residual": "grid", "ray_grid_cell": 8}
    model = NRSModel(cfg)
    assert model.depth_net.ray_decoder is None and tuple(model.ray_grid.shape) == (1, 3, 4, 8)
    images = torch.rand(2, 3, 32, 64)
    start = model.predict(images)["rays"]
    torch.testing.assert_close(start, model.template.reshape(1, 3, 32, 64).expand(2, 3, 32, 64))  # zero grid = Q0
    with torch.no_grad():
        model.ray_grid.normal_(0.0, 0.3)
    out = model.predict(images, flipped=torch.tensor([False, True]))
    q = out["rays"]
    assert (q[0] - start[0]).abs().max() > 0.05  # the grid moved the rays
    torch.testing.assert_close(q[1:], flip_rays(q[:1]))  # the flipped image sees the mirrored surface
    torch.testing.assert_close(model.predict(images.flip(0))["rays"][:1], q[:1])  # the same for every frame
    q.sum().backward()
    assert model.ray_grid.grad is not None and model.ray_grid.grad.abs().sum() > 0
    with pytest.raises(ConfigError) as info:
        NRSModel(dict(cfg, ray_grid_cell=5))
    assert "ray_grid_cell" in _one_line(info.value)
    with pytest.raises(ConfigError) as info:
        NRSModel(dict(cfg, ray_residual="mlp"))
    assert "mlp" in _one_line(info.value)


def _cv2_fisheye_rays(H, W):
    """Unit rays (1,3,H,W) of a cv2.fisheye (Kannala-Brandt) camera with its own centre and pixel
    aspect, every pixel within 90 deg of the axis; returns (rays, K, D)."""
    K = np.array([[34.0, 0, 30.7], [0, 37.0, 16.2], [0, 0, 1]])
    D = np.array([0.05, -0.01, 0.002, 0.0])
    v, u = np.mgrid[0:H, 0:W]
    uv = np.stack([u.ravel(), v.ravel()], 1).astype(np.float64)
    xy = cv2.fisheye.undistortPoints(uv[None], K, D, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15))[0]
    truth = torch.nn.functional.normalize(torch.from_numpy(np.concatenate([xy, np.ones((len(uv), 1))], 1)), dim=1)
    return truth.T.reshape(1, 3, H, W).float(), K, D


def _perturbed_radial_float64():
    """A float64 radial camera (5 knots) and its parameters moved off zero, as gradcheck inputs."""
    radial = NRSModel({"camera_mode": "nrs_dummy", "height": 32, "width": 32, "ray_residual": "radial",
                       "ray_radial_knots": 5}).ray_radial.double()
    torch.manual_seed(0)
    names = ("center", "log_aspect", "log_stretch")
    args = tuple((getattr(radial, n).detach() + 0.1 * torch.randn_like(getattr(radial, n))).requires_grad_(True)
                 for n in names)
    return radial, names, args


def test_radial_rays_start_at_the_template_and_can_be_a_cv2_fisheye():
    # the learned radial camera starts at the dummy template and can represent an independent
    # camera: rays of a cv2.fisheye (Kannala-Brandt) model with its own centre and pixel aspect
    H, W = 32, 64
    model = NRSModel({"camera_mode": "nrs_dummy", "height": H, "width": W, "ray_residual": "radial",
                      "ray_radial_knots": 12})
    assert model.depth_net.ray_decoder is None and model.ray_grid is None and model.learns_rays
    images = torch.rand(2, 3, H, W)
    torch.testing.assert_close(model.predict(images)["rays"], model.template.expand(2, 3, H, W))
    truth, _, _ = _cv2_fisheye_rays(H, W)

    def angle(q):
        return torch.rad2deg(torch.atan2(torch.linalg.cross(q, truth, dim=1).norm(dim=1), (q * truth).sum(1)))

    assert angle(model.template).median() > 10  # the template is far from this camera
    radial = model.ray_radial.fit(truth)
    err = angle(model.predict(images)["rays"][:1].detach())
    assert err.median() < 0.05 and err.max() < 0.2, (err.median(), err.max())
    torch.testing.assert_close(radial.center.detach(), torch.tensor([30.7 - W / 2, 16.2 - H / 2]), atol=0.02, rtol=0)
    q = model.predict(images, flipped=torch.tensor([False, True]))["rays"]
    torch.testing.assert_close(q[1:], flip_rays(q[:1]))  # the flipped image sees the mirrored camera
    with pytest.raises(ConfigError) as info:
        NRSModel({"camera_mode": "nrs_dummy", "height": H, "width": W, "ray_residual": "radial", "ray_radial_knots": 1})
    assert "ray_radial_knots" in _one_line(info.value)
    held = NRSModel({"camera_mode": "nrs_dummy", "height": H, "width": W, "ray_residual": "radial",
                     "ray_radial_center": "template"}).ray_radial
    assert "center" not in dict(held.named_parameters()) and len(list(held.parameters())) == 2
    with pytest.raises(ConfigError) as info:
        NRSModel({"camera_mode": "nrs_dummy", "height": H, "width": W, "ray_residual": "radial", "ray_radial_center": "x"})
    assert "ray_radial_center" in _one_line(info.value)


def test_radial_rays_gradients_match_finite_differences_in_float64():
    radial, names, args = _perturbed_radial_float64()

    def rays(*params):
        return torch.func.functional_call(radial, dict(zip(names, params)), (torch.float64,))

    assert torch.autograd.gradcheck(rays, args)


def test_template_center_image_puts_the_dummy_principal_point_at_the_image_centre():
    # the paper's dummy c = (W/2, H/2) is half a pixel right of and below the image's centre when
    # pixel centres are at integers; model.template_center: image uses ((W-1)/2, (H-1)/2)
    H, W = 32, 64
    base = {"camera_mode": "nrs_dummy", "height": H, "width": W, "ray_residual": "radial"}
    paper, centred = NRSModel(base), NRSModel(dict(base, template_center="image"))
    on_axis = torch.tensor([0.0, 0.0, 1.0]).view(1, 3, 1, 1)
    for model, (cx, cy) in ((paper, (W / 2, H / 2)), (centred, ((W - 1) / 2, (H - 1) / 2))):
        uv, ok = model.predict(torch.rand(1, 3, H, W))["template"].project(on_axis)
        torch.testing.assert_close(uv[0, 0, 0], torch.tensor([cx, cy]))
        assert (model.ray_radial.cx, model.ray_radial.cy) == (cx, cy)
    q = centred.template
    torch.testing.assert_close(q, flip_rays(q))  # a centred template is its own mirror image
    assert not torch.allclose(paper.template, flip_rays(paper.template))
    pinhole = NRSModel({"camera_mode": "pinhole_dummy", "height": H, "width": W, "template_center": "image"})
    uv, _ = pinhole.predict(torch.rand(1, 3, H, W))["camera"].project(on_axis)
    torch.testing.assert_close(uv[0, 0, 0], torch.tensor([(W - 1) / 2, (H - 1) / 2]))
    with pytest.raises(ConfigError) as info:
        NRSModel(dict(base, template_center="centre"))
    assert "template_center" in _one_line(info.value)


def test_analytic_radial_camera_projects_like_cv2_fisheye_and_starts_as_the_template():
    # model.ray_radial_projection: analytic -- the learned radial camera's closed-form projection, against
    # an independent one: cv2.fisheye.projectPoints of the Kannala-Brandt camera it was fitted to
    from nrs_lite import cameras
    from nrs_lite.model import RadialCamera

    H, W = 32, 64
    model = NRSModel({"camera_mode": "nrs_dummy", "height": H, "width": W, "ray_residual": "radial",
                      "ray_radial_knots": 12, "ray_radial_projection": "analytic"})
    truth, K, D = _cv2_fisheye_rays(H, W)
    model.ray_radial.fit(truth)
    gen = torch.Generator().manual_seed(0)
    theta = torch.rand(4000, generator=gen, dtype=torch.float64) * math.radians(80)
    phi = torch.rand(4000, generator=gen, dtype=torch.float64) * 2 * math.pi
    rng = 1 + 20 * torch.rand(4000, generator=gen, dtype=torch.float64)
    P = torch.stack([theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()]) * rng  # (3, N)
    ref = cv2.fisheye.projectPoints(P.T.numpy()[None], np.zeros(3), np.zeros(3), K, D)[0][0]
    inside = (ref[:, 0] > 0) & (ref[:, 0] < W - 1) & (ref[:, 1] > 0) & (ref[:, 1] < H - 1)
    assert inside.sum() > 500
    points = P.float().reshape(1, 3, 1, -1).repeat(2, 1, 1, 1)
    points[1, 0] *= -1  # the flipped item sees the mirrored world
    cam = model.predict(torch.rand(2, 3, H, W), flipped=torch.tensor([False, True]))["camera"]
    assert isinstance(cam, RadialCamera)
    uv, valid = cam.project(points)
    err = (uv[0, 0] - torch.from_numpy(ref).float()).norm(dim=-1)[torch.from_numpy(inside)]
    assert bool(valid[0, 0][torch.from_numpy(inside)].all())
    assert err.median() < 0.05 and err.max() < 0.3, (err.median(), err.max())  # the fit is 0.05 deg median off
    torch.testing.assert_close(uv[1, 0, :, 0], (W - 1) - uv[0, 0, :, 0])
    torch.testing.assert_close(uv[1, 0, :, 1], uv[0, 0, :, 1])
    # its own rays project back to their pixels, at any blend; blended out (lambda_r = 0) it is the template
    grid = cameras.pixel_grid(H, W, torch.float32)[0]
    for lam in (0.0, 0.5, 1.0):
        cam = RadialCamera(model.ray_radial, torch.tensor(lam), torch.tensor([False, True]))
        uv, valid = cam.project(5.0 * cam.rays())
        assert bool(valid.all()) and float((uv.detach() - grid).abs().max()) < 1e-3, lam
    template = cameras.Pinhole(W / 2, H / 2, W / 2, H / 2, H, W)
    blended_out = RadialCamera(model.ray_radial, torch.tensor(0.0), torch.tensor([False]))
    Pf = P[:, :200].float().reshape(1, 3, 10, 20)
    torch.testing.assert_close(blended_out.project(Pf)[0], template.project(Pf)[0], atol=1e-3, rtol=1e-5)
    torch.testing.assert_close(blended_out.rays(), template.rays())
    assert blended_out.to(dtype=torch.float64).rays().dtype == torch.float64
    with pytest.raises(ValueError, match="move the model"):
        blended_out.to("meta")


def test_analytic_radial_projection_gradients_match_finite_differences_in_float64():
    from nrs_lite.model import RadialCamera

    radial, names, args = _perturbed_radial_float64()
    points = torch.randn(1, 3, 3, 4, dtype=torch.float64)
    points[:, :2] *= 0.4
    points[:, 2] = points[:, 2].abs() + 0.5  # within ~60 deg of the axis, which this profile reaches
    points.requires_grad_(True)

    class Projected(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.radial = radial

        def forward(self, P):
            uv, valid = RadialCamera(self.radial, 0.7, torch.tensor([False]), torch.float64).project(P)
            assert bool(valid.all())
            return uv

    wrapper = Projected()

    def project(P, *params):
        return torch.func.functional_call(wrapper, {f"radial.{n}": p for n, p in zip(names, params)}, (P,))

    assert torch.autograd.gradcheck(project, (points,) + args)
    # a polar angle the profile does not reach (the template's ends at 90 deg) projects nowhere
    template = RadialCamera(radial, 0.0, torch.tensor([False]), torch.float64)
    far = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.5, 0.5, 1.0]], dtype=torch.float64)
    assert template.project(far.T.reshape(1, 3, 1, 4))[1].tolist() == [[[False, False, False, True]]]


def test_analytic_radial_projection_trains_the_camera_without_the_softmax(monkeypatch):
    H, W = 32, 64
    cfg = {"camera_mode": "nrs_dummy", "height": H, "width": W, "ray_residual": "radial",
           "ray_radial_projection": "analytic"}
    model = NRSModel(cfg)

    def no_softmax(*args, **kwargs):
        raise AssertionError("the analytic radial camera must not use the softmax projection")

    monkeypatch.setattr(projection, "softmax_project", no_softmax)
    target, contexts = torch.rand(2, 3, H, W), torch.rand(2, 2, 3, H, W)
    sched = {"lambda_r": 1.0, "temperature": 1e-4, "window": 9, "ray_temperature": 1e-3}
    out = model(target, contexts, sched, flipped=torch.tensor([False, True]))
    out["loss"].backward()
    grads = [p.grad for p in model.ray_radial.parameters()]
    assert torch.isfinite(out["loss"]) and all(g is not None and float(g.abs().sum()) > 0 for g in grads)
    # with a mask (an image circle, a mirror) a match counts only where its bilinear footprint is on it
    cam = model.predict(target[:1])["camera"]
    left = torch.zeros(1, 1, H, W, dtype=torch.bool)
    left[..., : W // 2] = True
    points = 4.0 * cam.rays().detach()
    uv, ok = model.project(cam, points, sched, ray_mask=left)
    uv_all, ok_all = model.project(cam, points, sched)
    assert torch.equal(uv, uv_all) and bool(ok_all.all())
    inner = (slice(1, H - 1), slice(1, W - 1))  # the image's border pixels may round off it (warp's inside)
    assert torch.equal(ok[0][inner], (uv[0, ..., 0] < W // 2 - 1 + 1e-3)[inner])
    for mode, residual in (("pinhole_dummy", "radial"), ("nrs_dummy", "decoder")):
        with pytest.raises(ConfigError) as info:
            NRSModel(dict(cfg, camera_mode=mode, ray_residual=residual))
        assert "ray_radial_projection" in _one_line(info.value)
    with pytest.raises(ConfigError) as info:
        NRSModel(dict(cfg, ray_radial_projection="exact"))
    assert "exact" in _one_line(info.value)
    # schedules.radial_analytic_from: the softmax row's radial camera projects in closed form from that fraction on
    from nrs_lite.model import RadialCamera
    from nrs_lite.schedules import TrainingSchedules

    s = TrainingSchedules(10, pitch=0.02, radial_analytic_from=0.5)
    assert [s.at(k)["radial_analytic"] for k in (0, 4, 5, 9)] == [False, False, True, True]
    softmax_row = NRSModel(dict(cfg, ray_radial_projection=None))
    assert not isinstance(softmax_row.predict(target)["camera"], RadialCamera)
    assert isinstance(softmax_row.predict(target, radial_analytic=True)["camera"], RadialCamera)
    out = softmax_row(target, contexts, dict(sched, radial_analytic=True))  # the softmax would raise
    assert torch.isfinite(out["loss"])
    with pytest.raises(ConfigError) as info:
        load_config(None, {"schedules.radial_analytic_from": 1.5})
    assert "radial_analytic_from" in _one_line(info.value)


def test_template_analytic_projects_the_template_in_closed_form_until_the_blend():
    # model.ray_radial_projection: template_analytic -- while lambda_r is 0 the camera is the template
    # itself, projected in closed form (the pinhole's flow); from the blend on, eq. 10 onto its rays
    from nrs_lite.model import RadialCamera

    H, W = 32, 64
    cfg = {"camera_mode": "nrs_dummy", "height": H, "width": W, "ray_residual": "radial",
           "ray_radial_projection": "template_analytic"}
    model = NRSModel(cfg)
    target, contexts = torch.rand(2, 3, H, W), torch.rand(2, 2, 3, H, W)
    sched = {"lambda_r": 0.0, "temperature": 1e-4, "window": 9}
    calls = []
    real = projection.softmax_project

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(projection, "softmax_project", counted)
        out = model(target, contexts, sched)
        assert isinstance(out["pred"]["camera"], RadialCamera) and not calls and torch.isfinite(out["loss"])
        # the template's closed form is its pinhole: the same pixels for the same points
        points = 5.0 * model.template[:, :, ::4, ::4] + torch.tensor([0.2, -0.1, 0.3]).view(1, 3, 1, 1)
        uv, ok = out["pred"]["camera"].project(points.expand(2, 3, H // 4, W // 4).contiguous())
        uv0, ok0 = out["pred"]["template"].project(points.expand(2, 3, H // 4, W // 4).contiguous())
        assert bool((ok == ok0).all()) and torch.allclose(uv[ok], uv0[ok], atol=1e-3)
        out = model(target, contexts, dict(sched, lambda_r=0.5))
        assert isinstance(out["pred"]["camera"], cameras.RaySurface) and calls
    with pytest.raises(ConfigError) as info:
        NRSModel(dict(cfg, ray_residual="decoder"))
    assert "template_analytic" in _one_line(info.value)


def test_vertically_symmetric_grid_mirrors_rows_about_the_centre_line():
    # a known pinhole with cy = (H-1)/2 is itself mirror-symmetric: with the tied residual the rays
    # of row v are those of row H-1-v with y negated, whatever the grid holds
    cam = {"model": "pinhole", "fx": 30.0, "fy": 30.0, "cx": 31.5, "cy": 15.5}
    cfg = {"camera_mode": "nrs_known", "height": 32, "width": 64, "camera": cam, "ray_residual": "grid",
           "ray_grid_cell": 8, "ray_grid_symmetry": "vertical"}
    model = NRSModel(cfg)
    with torch.no_grad():
        model.ray_grid.normal_(0.0, 0.3)
    q = model.predict(torch.rand(1, 3, 32, 64))["rays"]
    mirrored = q.flip(-2) * torch.tensor([1.0, -1.0, 1.0]).view(1, 3, 1, 1)
    torch.testing.assert_close(q, mirrored)
    free = NRSModel(dict(cfg, ray_grid_symmetry=None))
    free.load_state_dict(model.state_dict())
    p = free.predict(torch.rand(1, 3, 32, 64))["rays"]
    assert (p - p.flip(-2) * torch.tensor([1.0, -1.0, 1.0]).view(1, 3, 1, 1)).abs().max() > 0.05  # untied: not
    with pytest.raises(ConfigError) as info:
        NRSModel(dict(cfg, ray_grid_symmetry="radial"))
    assert "ray_grid_symmetry" in _one_line(info.value)
    with pytest.raises(ConfigError) as info:  # the per-frame decoder has no grid to tie
        NRSModel(dict(cfg, ray_residual="decoder"))
    assert "ray_residual: grid" in _one_line(info.value)


def test_known_mode_needs_intrinsics():
    with pytest.raises(ConfigError) as info:
        NRSModel({"camera_mode": "nrs_known", "height": 32, "width": 64, "camera": {"model": "ray_field"}})
    assert "ray_field" in _one_line(info.value)


def test_cli_prints_one_line_and_exits_2(tmp_path, capsys):
    from nrs_lite.__main__ import main

    rc = main(["train", "model.camera_mode=bogus", f"out={tmp_path}"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and "bogus" in err
    rc = main(["train", f"data.root={tmp_path / 'missing'}", f"out={tmp_path}"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and "missing" in err


def test_held_out_drive_looks_around_like_the_training_drive(tmp_path):
    # the camera motion (pan / nod) of data.synthetic applies to both drives: a held-out drive that
    # only looks straight ahead would evaluate the pose network on motion it never trained on
    import json

    spec = dict(SPEC, train_frames=2, val_frames=2, pan_deg=8.0, nod_deg=3.0)
    generate_synthetic(tmp_path / "d", spec)
    for seq in ("train", "val"):
        meta = json.loads((tmp_path / "d" / seq / "meta.json").read_text())
        assert (meta["pan_deg"], meta["nod_deg"]) == (8.0, 3.0), seq


def test_train_drives_drive_the_training_street_again_with_another_look_around(tmp_path):
    import json

    from nrs_lite.reproduce import data_folder

    spec = dict(SPEC, train_frames=3, val_frames=0, pan_deg=8.0, nod_deg=3.0, train_drives=2)
    assert data_folder(spec).name.endswith("_pan8_nod3_d2")
    assert data_folder(dict(spec, train_drives=1)).name.endswith("_pan8_nod3")  # finished rows keep their data
    generate_synthetic(tmp_path / "d", spec)
    assert sorted(p.name for p in (tmp_path / "d").iterdir() if not p.name.startswith(".")) == ["train", "train_1"]
    metas = [json.loads((tmp_path / "d" / s / "meta.json").read_text()) for s in ("train", "train_1")]
    assert "look_phase_deg" not in metas[0] and metas[1]["look_phase_deg"] == 180.0
    poses = [np.loadtxt(tmp_path / "d" / s / "poses.txt").reshape(-1, 3, 4) for s in ("train", "train_1")]
    np.testing.assert_allclose(poses[1][:, :, 3], poses[0][:, :, 3])  # the same places
    assert np.abs(poses[1][:, :, :3] - poses[0][:, :, :3]).max() > 0.05  # looking elsewhere
    with pytest.raises(ConfigError) as info:
        generate_synthetic(tmp_path / "e", dict(spec, train_drives=True))
    assert "train_drives" in _one_line(info.value)
    with pytest.raises(ConfigError) as info:  # fewer drives into the same folder: train_1 would still be trained on
        generate_synthetic(tmp_path / "d", dict(spec, train_drives=1))
    assert "train_1" in _one_line(info.value)


@pytest.mark.parametrize("residual", ["grid", "decoder"])
def test_decoupled_ray_gradient_routes_each_term_to_its_own_parameters(residual):
    # schedules.ray_temperature_pitches: depth and pose get the gradient of the ordinary (joint) loss
    # at the schedule's temperature, the ray surface the gradient of the joint loss at the ray
    # temperature -- each block's partial derivative, evaluated with its own kernel
    torch.manual_seed(0)
    cfg = {"camera_mode": "nrs_dummy", "height": 32, "width": 64, "ray_residual": residual, "ray_grid_cell": 8}
    model = NRSModel(cfg)
    with torch.no_grad():
        if model.ray_grid is not None:
            model.ray_grid.normal_(0.0, 0.05)
        else:  # move the decoder's residual off its start so the ray path carries a gradient
            for p in model.depth_net.ray_decoder.parameters():
                p.add_(0.01 * torch.randn_like(p))
    ray_params = list(model.ray_grid is not None and [model.ray_grid] or model.depth_net.ray_decoder.parameters())
    # with the decoder, the shared encoder also learns from the ray term: compare the blocks that do not
    shared = {id(p) for p in model.depth_net.encoder.parameters()} if residual == "decoder" else set()
    ray_ids = {id(p) for p in ray_params}
    net_params = [p for p in model.parameters() if id(p) not in ray_ids | shared]
    target, contexts = torch.rand(2, 3, 32, 64), torch.rand(2, 2, 3, 32, 64)
    pitch = float(projection.angular_pitch(model.template).nanmedian())
    narrow, wide = pitch ** 2, (3 * pitch) ** 2
    base = {"lambda_r": 1.0, "window": 5, "coarse": False}

    def grads(sched, params):
        model.zero_grad()
        model(target, contexts, sched)["loss"].backward()
        return [p.grad.clone() if p.grad is not None else torch.zeros_like(p) for p in params]

    split_net = grads(dict(base, temperature=narrow, ray_temperature=wide), net_params)
    split_ray = grads(dict(base, temperature=narrow, ray_temperature=wide), ray_params)
    joint_net = grads(dict(base, temperature=narrow, ray_temperature=None), net_params)
    wide_ray = grads(dict(base, temperature=wide, ray_temperature=None), ray_params)
    narrow_ray = grads(dict(base, temperature=narrow, ray_temperature=None), ray_params)
    for a, b in zip(split_net, joint_net):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-7)
    for a, b in zip(split_ray, wide_ray):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-7)
    assert sum(float(g.abs().sum()) for g in split_ray) > 0
    assert max(float((a - b).abs().max()) for a, b in zip(wide_ray, narrow_ray)) > 1e-6  # the kernels differ


def test_ray_temperature_schedule():
    from nrs_lite.schedules import TrainingSchedules

    s = TrainingSchedules(10, pitch=0.02, ray_temperature_pitches=3.0)
    assert s.at()["ray_temperature"] == pytest.approx((3 * 0.02) ** 2)
    assert TrainingSchedules(10, pitch=0.02).at()["ray_temperature"] is None
    with pytest.raises(ValueError, match="ray_temperature_pitches"):
        TrainingSchedules(10, pitch=0.02, ray_temperature_pitches=0.0)
    with pytest.raises(ConfigError) as info:
        load_config(None, {"schedules.ray_temperature_pitches": "wide"}, fast=False)
    assert "ray_temperature_pitches" in _one_line(info.value) and "'wide'" in str(info.value)


def test_ray_kernel_ramp_ends_in_the_joint_projection():
    # a dict ramps the ray kernel's width linearly; where it equals the schedule's width the forward
    # pass is the joint projection (one projection; test above: equal kernels give equal gradients)
    from nrs_lite.schedules import TrainingSchedules

    ramp = {"start": 2.0, "end": 1.0, "begin_fraction": 0.2, "end_fraction": 0.6}
    s = TrainingSchedules(10, temperature={"start_pitches": 1.0, "end_pitches": 1.0}, pitch=0.02,
                          ray_temperature_pitches=ramp)
    widths = [s.at(k)["ray_temperature"] ** 0.5 / 0.02 for k in range(11)]
    assert widths[:3] == pytest.approx([2.0, 2.0, 2.0]) and widths[4] == pytest.approx(1.5)
    assert widths[6:] == pytest.approx([1.0] * 5)
    assert s.at(8)["ray_temperature"] == pytest.approx(s.at(8)["temperature"])
    for bad in ({"start": 2.0, "end": 0.0}, {"start": 2.0, "stop": 1.0}, {"end": 1.0}):
        with pytest.raises(ValueError, match="ray_temperature_pitches"):
            TrainingSchedules(10, pitch=0.02, ray_temperature_pitches=bad)
    with pytest.raises(ConfigError) as info:
        load_config(None, {"schedules.ray_temperature_pitches": {"start": 2, "end": -1}}, fast=False)
    assert "ray_temperature_pitches" in _one_line(info.value) and "-1" in str(info.value)

    torch.manual_seed(0)
    model = NRSModel({"camera_mode": "nrs_dummy", "height": 32, "width": 64, "ray_residual": "grid", "ray_grid_cell": 8})
    calls = []
    real = model.project
    model.project = lambda *a, **k: calls.append(1) or real(*a, **k)
    target, contexts = torch.rand(2, 3, 32, 64), torch.rand(2, 2, 3, 32, 64)
    base = {"lambda_r": 1.0, "window": 5, "coarse": False, "temperature": 1e-3}
    n_scales = len(model.predict(target)["depth_scales"])
    for rt, per_scale in ((1e-3 * (1 + 1e-9), 2), (4e-3, 4)):
        calls.clear()
        model(target, contexts, dict(base, ray_temperature=rt))
        assert len(calls) == per_scale * n_scales


@pytest.mark.parametrize("mode", ["pinhole_dummy", "oracle"])
def test_log_tracks_the_rays_against_the_true_camera(data, tmp_path, mode):
    """losses.csv's rays_median_deg: the dummy pinhole's fixed rays vs the fisheye (computed here
    from the data's rays.npy with numpy), and ~0 for the oracle (the true rays themselves)."""
    import numpy as np

    from nrs_lite import cameras

    Trainer(tiny(data, tmp_path, **{"model.camera_mode": mode, "train.steps": 3})).train()
    logged = [float(r["rays_median_deg"]) for r in read_log(tmp_path)]
    assert len(logged) == 3
    true = np.load(data / "train" / "rays.npy").astype(np.float64)
    valid = np.load(data / "train" / "valid.npy").reshape(true.shape[1:]) > 0
    H, W = true.shape[1:]
    if mode == "oracle":
        assert max(logged) < 1e-2
        return
    q = cameras.Pinhole(W / 2, H / 2, W / 2, H / 2, H, W).rays()[0].double().numpy()
    q, t = q[:, valid], true[:, valid] / np.linalg.norm(true[:, valid], axis=0)
    expected = np.median(np.degrees(np.arccos(np.clip((q * t).sum(0), -1, 1))))
    assert expected > 10  # a fisheye is far from the dummy pinhole: the check can fail
    for got in logged:  # flips do not matter: the dummy pinhole is left-right symmetric up to 0.5 px
        assert abs(got - expected) < 0.5, (got, expected)


def test_surface_window_centres_train_and_a_bad_centre_is_one_line(data, tmp_path, monkeypatch):
    """model.window_center: surface trains on projection.surface_center's centres (finite losses);
    a typo is one line."""
    calls = []
    real = projection.surface_center
    monkeypatch.setattr(projection, "surface_center", lambda *a, **k: calls.append(1) or real(*a, **k))
    rows = Trainer(tiny(data, tmp_path, **{"model.window_center": "surface", "schedules.window.start": 3,
                                           "schedules.window.end": 3, "train.steps": 3})).train()
    assert all(torch.isfinite(torch.tensor(r["loss"])) for r in rows)
    assert len(calls) == 3 * 2  # one per step and context
    with pytest.raises(ConfigError) as info:
        NRSModel({"camera_mode": "nrs_dummy", "height": 32, "width": 64, "window_center": "pixel"})
    assert "window_center" in _one_line(info.value) and "pixel" in str(info.value)


def test_resumed_log_of_an_older_version_keeps_its_columns(data, tmp_path):
    """A losses.csv written without rays_median_deg gets rows with its own columns on resume."""
    Trainer(tiny(data, tmp_path, **{"train.steps": 4, "train.stop_after": 2})).train()
    old = [c for c in read_log(tmp_path)[0] if c != "rays_median_deg"]
    with open(tmp_path / "losses.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=old, extrasaction="ignore")
        w.writeheader()
        w.writerows([{"step": 1, "epoch": 0}, {"step": 2, "epoch": 0}])
    Trainer(tiny(data, tmp_path, **{"train.steps": 4}), resume=True).train()
    with open(tmp_path / "losses.csv", newline="") as f:
        lines = list(csv.reader(f))
    assert lines[0] == old
    assert [int(r[0]) for r in lines[1:]] == [1, 2, 3, 4] and all(len(r) == len(old) for r in lines[1:])


def test_temperature_in_pitches_of_the_searched_surface(data, tmp_path, monkeypatch):
    """schedules.temperature.pitch_of: surface -- the kernel keeps its width in pitches of the ray
    surface being searched, not of the template it started from (numpy pitch of the true fisheye
    rays vs the dummy template's); the default (template) keeps the template's temperature."""
    import numpy as np

    seen = []
    real = projection.softmax_project
    monkeypatch.setattr(projection, "softmax_project",
                        lambda p, r, t, *a, **k: seen.append(torch.as_tensor(t).flatten()) or real(p, r, t, *a, **k))
    over = {"train.steps": 1, "train.batch_size": 2}
    true = np.load(data / "train" / "rays.npy").astype(np.float64)
    H, W = true.shape[1:]
    # a ray surface equal to the fisheye: nrs_dummy whose residual grid holds (true - template)
    for pitch_of in ("template", "surface"):
        seen.clear()
        tr = Trainer(tiny(data, tmp_path / pitch_of, **{**over, "model.ray_residual": "grid", "model.ray_grid_cell": 1,
                                                       "schedules.lambda_r.start": 1.0,
                                                       "schedules.temperature.pitch_of": pitch_of}))
        with torch.no_grad():
            tr.model.ray_grid.copy_(torch.from_numpy(true).float()[None] - tr.model.template.reshape(1, 3, H, W))
        tr.train()
        base = tr.schedules.at(0)["temperature"]
        got = torch.cat(seen)
        if pitch_of == "template":
            assert torch.allclose(got, torch.full_like(got, base))
            continue
        t = true / np.linalg.norm(true, axis=0)
        ang = lambda a, b: np.arctan2(np.linalg.norm(np.cross(a, b, axis=0), axis=0), (a * b).sum(0))  # noqa: E731
        valid = np.load(data / "train" / "valid.npy").reshape(H, W) > 0
        pairs = np.concatenate([ang(t[:, :, 1:], t[:, :, :-1])[valid[:, 1:] & valid[:, :-1]],
                                ang(t[:, 1:], t[:, :-1])[valid[1:] & valid[:-1]]])
        q0 = tr.model.template.reshape(3, H, W).double().numpy()  # the dummy pinhole's rays
        pitch0 = np.median(np.concatenate([ang(q0[:, :, 1:], q0[:, :, :-1]).ravel(), ang(q0[:, 1:], q0[:, :-1]).ravel()]))
        expected = base * (np.median(pairs) / pitch0) ** 2
        assert abs(np.median(pairs) / pitch0 - 1) > 0.2  # the fisheye's pitch differs: the check can fail
        assert torch.allclose(got, torch.full_like(got, expected), rtol=0.03), (got, expected)
    with pytest.raises(ConfigError) as info:
        load_config(None, {"schedules.temperature.pitch_of": "pixels"}, fast=False)
    assert "pitch_of" in _one_line(info.value)


def test_context_pixels_outside_the_data_mask_are_no_candidates(data, tmp_path, monkeypatch):
    """model.mask_candidates (default true): eq. 10 searches only context pixels that see the world
    (the data's valid.npy, here the fisheye's image circle); off, every pixel of the ray surface is a
    candidate. With the mask, the projected points land inside the circle."""
    import numpy as np

    valid = torch.from_numpy(np.load(data / "train" / "valid.npy") > 0).reshape(1, 1, *SPEC["size"])
    assert 0.05 < (~valid).float().mean() < 0.95  # the fisheye's circle leaves pixels out: the check can fail
    real = projection.softmax_project
    for on in (True, False):
        masks, outside = [], []

        def spy(p, r, t, *a, **k):
            uv, ok = real(p, r, t, *a, **k)
            B, H, W = r.shape[0], r.shape[-2], r.shape[-1]
            m = k["ray_mask"].expand(B, 1, H, W)
            masks.append(m)
            u = uv[..., 0].round().long().clamp(0, W - 1)
            v = uv[..., 1].round().long().clamp(0, H - 1)
            hit = valid.expand(B, 1, H, W).reshape(B, -1).gather(1, (v * W + u).reshape(B, -1))
            outside.append(float((~hit & ok.reshape(B, -1)).sum() / ok.sum().clamp_min(1)))
            return uv, ok
        monkeypatch.setattr(projection, "softmax_project", spy)
        tr = Trainer(tiny(data, tmp_path / str(on), **{"train.steps": 1, "augment.flip": 0.0,
                                                       "model.mask_candidates": on}))
        tr.train()
        assert masks
        for m in masks:
            assert torch.equal(m, valid.expand_as(m)) if on else bool(m.all())
        if on:  # (rounding a mean of in-circle pixels can step just outside the digital circle)
            assert max(outside) < 0.01, outside
    with pytest.raises(ConfigError) as info:
        Trainer(tiny(data, tmp_path / "bad", **{"model.mask_candidates": "yes"}))
    assert "mask_candidates" in _one_line(info.value) and "'match'" in _one_line(info.value)


def test_match_mode_masks_the_matches_not_the_candidates():
    """model.mask_candidates: match. Against the catadioptric camera's own analytic projection (zoo,
    unified model): with the mirror mask cutting eq. 10's kernel the soft match of a point next to
    the ring's edges is pulled off the exact one, and points whose exact match lies on a masked pixel
    still get a 'valid' match at the edge; with the matches masked instead, the edge error shrinks
    and no such point is kept."""
    import torch.nn.functional as F

    from nrs_lite import cameras, zoo

    H, W = 64, 96
    cam = zoo.make_camera("catadioptric", H, W)
    q, valid = cam.rays().float(), cam.valid_mask()
    T = poses.pose_vec_to_mat(torch.tensor([[0.0, -0.3, 0.0, 0.0, 0.02, 0.0]]), rotation="euler")
    P = poses.transform_points(T, 4.0 * q)
    exact, seen = cam.project(P.double())
    exact = exact.float()[0]
    u, v = exact[..., 0].round().long().clamp(0, W - 1), exact[..., 1].round().long().clamp(0, H - 1)
    on_ring = valid[0, 0][v, u] & seen[0] & valid[0, 0]
    near_edge = (F.max_pool2d((~valid).float(), 5, 1, 2)[0, 0] > 0)[v, u]  # a masked pixel within 2 px
    sched = {"temperature": projection.temperature_for_width(float(projection.angular_pitch(q, valid))), "window": 11}
    surface = cameras.RaySurface(q, torch.ones_like(valid))
    out = {}
    for mode in (True, "match"):
        model = NRSModel({"camera_mode": "nrs_dummy", "height": H, "width": W, "mask_candidates": mode,
                          "ray_residual": "radial"})
        uv, ok = model.project(surface, P, sched, center=exact[None], ray_mask=valid)
        err = (uv[0] - exact).norm(dim=-1)
        edge = ok[0] & on_ring & near_edge
        out[mode] = (float(err[edge].mean()), float(err[ok[0] & on_ring & ~near_edge].mean()),
                     int((ok[0] & valid[0, 0] & ~valid[0, 0][v, u]).sum()), int(edge.sum()))
    (edge_cut, inside_cut, off_cut, n_cut), (edge_match, inside_match, off_match, n_match) = out[True], out["match"]
    assert n_cut > 100 and n_match > 100, out
    assert edge_match < 0.7 * edge_cut, out  # measured 0.17 vs 0.32 px
    assert inside_match < 0.2 and inside_cut < 0.2, out  # the interior is the same either way
    assert off_cut >= 50 and off_match == 0, out  # points off the ring: matched at its edge (100) vs dropped

    # schedules.mask_match_from: the candidate mask acts as 'match' once sched["mask_match"] is on
    model = NRSModel({"camera_mode": "nrs_dummy", "height": H, "width": W, "mask_candidates": True, "ray_residual": "radial"})
    reference = NRSModel({"camera_mode": "nrs_dummy", "height": H, "width": W, "mask_candidates": "match",
                          "ray_residual": "radial"})
    for switched, same_as in ((False, None), (True, reference)):
        uv, ok = model.project(surface, P, dict(sched, mask_match=switched), center=exact[None], ray_mask=valid)
        uv_ref, ok_ref = (same_as or model).project(surface, P, sched, center=exact[None], ray_mask=valid)
        assert torch.equal(ok, ok_ref) and torch.allclose(uv[ok], uv_ref[ok]), switched


def test_mask_match_from_switches_at_its_fraction():
    from nrs_lite.schedules import TrainingSchedules

    s = TrainingSchedules(10, pitch=0.02, mask_match_from=0.3)
    assert [s.at(k)["mask_match"] for k in (0, 2, 3, 9)] == [False, False, True, True]
    assert TrainingSchedules(10, pitch=0.02).at(9)["mask_match"] is False
    with pytest.raises(ValueError, match="mask_match_from"):
        TrainingSchedules(10, pitch=0.02, mask_match_from=-0.1)
    with pytest.raises(ConfigError) as info:
        load_config(None, {"schedules.mask_match_from": True}, fast=False)
    assert "schedules.mask_match_from" in _one_line(info.value) and "True" in str(info.value)


def test_surface_centers_from_switches_the_window_centres(monkeypatch):
    # schedules.surface_centers_from: template-flow windows before that fraction, the learned
    # surface's own projection (projection.surface_center) from it on
    from nrs_lite.schedules import TrainingSchedules

    s = TrainingSchedules(10, pitch=0.02, surface_centers_from=0.5)
    assert [s.at(k)["surface_centers"] for k in (0, 4, 5, 9)] == [False, False, True, True]
    assert TrainingSchedules(10, pitch=0.02).at(9)["surface_centers"] is False
    with pytest.raises(ValueError, match="surface_centers_from"):
        TrainingSchedules(10, pitch=0.02, surface_centers_from=1.5)
    with pytest.raises(ConfigError) as info:
        load_config(None, {"schedules.surface_centers_from": "late"}, fast=False)
    assert "surface_centers_from" in _one_line(info.value) and "'late'" in str(info.value)

    torch.manual_seed(0)
    model = NRSModel({"camera_mode": "nrs_dummy", "height": 32, "width": 64, "ray_residual": "grid", "ray_grid_cell": 8})
    calls = {"surface": 0, "template": 0}
    real_surface, real_template = projection.surface_center, model.window_center
    monkeypatch.setattr(projection, "surface_center",
                        lambda *a, **k: calls.__setitem__("surface", calls["surface"] + 1) or real_surface(*a, **k))
    model.window_center = lambda *a, **k: calls.__setitem__("template", calls["template"] + 1) or real_template(*a, **k)
    target, contexts = torch.rand(2, 3, 32, 64), torch.rand(2, 2, 3, 32, 64)
    base = {"lambda_r": 1.0, "window": 5, "coarse": False, "temperature": 1e-3}
    model(target, contexts, dict(base, surface_centers=False))
    assert calls["surface"] == 0 and calls["template"] > 0
    calls.update(surface=0, template=0)
    model(target, contexts, dict(base, surface_centers=True))
    assert calls["surface"] > 0 and calls["template"] == 0


def test_a_saturated_depth_network_is_reported_once(data, tmp_path, capsys):
    # the depth head's bias far negative: sigmoid 0, inverse depth 1/max_depth at every pixel
    cfg = tiny(data, tmp_path / "run", **{"model.camera_mode": "pinhole_dummy", "train.steps": 3})
    trainer = Trainer(cfg)
    with torch.no_grad():
        trainer.model.depth_net.depth_decoder.heads[0].bias.fill_(-100.0)
    trainer.train()
    err = capsys.readouterr().err
    assert err.count("the depth network predicts 100 m (model.max_depth) at every pixel") == 1, err
    assert "train.automask: True" in err

    healthy = Trainer(tiny(data, tmp_path / "ok", **{"model.camera_mode": "pinhole_dummy", "train.steps": 2}))
    healthy.train()
    assert "depth network predicts" not in capsys.readouterr().err


def test_temporal_pose_order_asks_posenet_for_one_forward_motion():
    # pose_order temporal (monodepth2): the pose of a past context is the inverse of PoseNet run forward
    # in time, so T_a_from_b = pose(b, a, -1) is exactly the inverse of T_b_from_a = pose(a, b, +1);
    # pair order (PoseNet(target, context) for both) gives two unrelated motions
    torch.manual_seed(0)
    a, b = torch.rand(2, 3, 32, 64), torch.rand(2, 3, 32, 64)
    cfg = {"camera_mode": "pinhole_dummy", "height": 32, "width": 64}
    temporal = NRSModel({**cfg, "pose_order": "temporal"}).eval()
    with torch.no_grad():
        temporal.pose_net.pred.weight.mul_(100.0)  # motions well away from the identity
        T_ba, T_ab = temporal.pose(a, b, 1), temporal.pose(b, a, -1)
    assert torch.allclose(T_ab, poses.invert(T_ba), atol=1e-5)
    pair = NRSModel({**cfg, "pose_order": None}).eval()
    pair.load_state_dict(temporal.state_dict())
    with torch.no_grad():
        assert pair.pose_order == "pair"
        assert not torch.allclose(pair.pose(b, a, -1), poses.invert(pair.pose(a, b, 1)), atol=1e-3)
        assert torch.allclose(pair.pose(a, b, 1), T_ba)  # later contexts: the same in both orders
    with pytest.raises(ValueError, match="model.pose_order: expected null or one of pair, temporal, got 'reverse'"):
        NRSModel({**cfg, "pose_order": "reverse"})
    assert load_config(None, fast=False)["model"]["pose_order"] == "temporal"


def test_depth_normalization_fixes_the_depth_translation_scale():
    # model.depth_normalization mean_inverse (Wang et al. 2018): the loss sees each depth map scaled to
    # a mean inverse depth of 1, so scaling the depth network's whole output changes nothing; without it
    # the same scaling changes the parallax of the warp and with it the loss
    torch.manual_seed(0)
    target, contexts = torch.rand(2, 3, 32, 64), torch.rand(2, 2, 3, 32, 64)
    sched = {"lambda_r": 1.0, "temperature": None, "window": None}

    def losses_at(normalization, factors=(1.0, 4.0)):
        model = NRSModel({"camera_mode": "pinhole_dummy", "height": 32, "width": 64, "pose_order": "temporal",
                          "depth_normalization": normalization}).eval()
        with torch.no_grad():
            model.pose_net.pred.weight.mul_(100.0)  # a translation large enough for parallax
        forward = model.depth_net.forward
        out = []
        for k in factors:
            model.depth_net.forward = lambda image, k=k: {**(o := forward(image)), "inv_depth": [k * i for i in o["inv_depth"]]}
            with torch.no_grad():
                out.append(model(target, contexts, sched, context_offsets=(-1, 1))["photometric"])
        return out

    plain, normalized = losses_at(None), losses_at("mean_inverse")
    assert normalized[0] == pytest.approx(normalized[1], rel=1e-5)
    assert abs(plain[0] - plain[1]) > 1e-3 * plain[0], plain
    with pytest.raises(ValueError, match="model.depth_normalization: expected null or 'mean_inverse', got 'median'"):
        NRSModel({"camera_mode": "pinhole_dummy", "height": 32, "width": 64, "depth_normalization": "median"})
    assert load_config(None, fast=False)["model"]["depth_normalization"] is None


def test_init_depth_and_zero_pose_init_set_what_the_untrained_networks_predict():
    # model.init_depth: the depth heads' bias puts the untrained network's depth near the given value
    # (default: the sigmoid's midpoint 2 / (1/min + 1/max)); model.pose_init zero: no initial motion,
    # while the output conv still gets a gradient from the first step
    from nrs_lite.networks import DepthRayNet, PoseNet
    torch.manual_seed(0)
    image = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        plain = DepthRayNet(ray_surface=False)(image)["depth"][0].median()
        mid = DepthRayNet(ray_surface=False, init_depth=3.0)(image)["depth"][0].median()
    assert 0.75 * 0.1998 < float(plain) < 1.33 * 0.1998
    assert 0.75 * 3.0 < float(mid) < 1.33 * 3.0
    with pytest.raises(ValueError, match="init_depth: expected a depth between min_depth 0.1 and max_depth 100.0, got 200"):
        DepthRayNet(ray_surface=False, init_depth=200)
    net = PoseNet(zero_init=True)
    out = net(image, image.flip(-1))
    assert torch.equal(out, torch.zeros(2, 6))
    (out * torch.arange(6.0)).sum().backward()
    assert net.pred.weight.grad.abs().sum() > 0
    assert PoseNet()(image, image.flip(-1)).abs().sum() > 0  # the default stays random (Zhou et al.)
    cfg = {"camera_mode": "pinhole_dummy", "height": 32, "width": 64}
    with pytest.raises(ValueError, match="model.pose_init: expected null or 'zero', got 'identity'"):
        NRSModel({**cfg, "pose_init": "identity"})
    for bad, shown in (("far", "'far'"), (True, "True")):
        with pytest.raises(ValueError, match=f"model.init_depth: expected null or a depth in metres, got {shown}"):
            NRSModel({**cfg, "init_depth": bad})
    defaults = load_config(None, fast=False)["model"]
    assert defaults["init_depth"] is None and defaults["pose_init"] is None


def test_normalized_depth_and_the_depth_level_anchor():
    # model.normalized_depth r: under depth normalisation the loss warps with a mean inverse depth of
    # 1/r, so a depth map that already has it warps as without normalisation; model.depth_level_weight
    # w adds w * mean_b (log mean inverse depth_b - log 1/ref)^2, ref = init_depth or sqrt(min * max)
    torch.manual_seed(0)
    target, contexts = torch.rand(2, 3, 32, 64), torch.rand(2, 2, 3, 32, 64)
    sched = {"lambda_r": 1.0, "temperature": None, "window": None}
    cfg = {"camera_mode": "pinhole_dummy", "height": 32, "width": 64, "pose_order": "temporal"}
    plain = NRSModel(cfg).eval()
    with torch.no_grad():
        plain.pose_net.pred.weight.mul_(100.0)  # a translation large enough for parallax
        inv = 1.0 / plain.predict(target)["depth_scales"][0]  # inverse range, what the normalisation averages
    forward = plain.depth_net.forward
    r = 0.7
    scale = 1.0 / (r * inv.mean(dim=(2, 3), keepdim=True))  # each image's mean inverse depth -> 1/r

    def run(model):
        model.depth_net.forward = lambda image: {**(o := forward(image)), "inv_depth": [scale * i for i in o["inv_depth"]]}
        with torch.no_grad():
            return model(target, contexts, sched, context_offsets=(-1, 1), smooth_weight=1e-3)

    base = run(plain)
    normalized = NRSModel({**cfg, "depth_normalization": "mean_inverse", "normalized_depth": r}).eval()
    normalized.load_state_dict(plain.state_dict())
    assert run(normalized)["photometric"] == pytest.approx(base["photometric"], rel=1e-5)
    to_one = NRSModel({**cfg, "depth_normalization": "mean_inverse"}).eval()
    to_one.load_state_dict(plain.state_dict())
    assert abs(run(to_one)["photometric"] - base["photometric"]) > 1e-3 * base["photometric"]
    for ref, init in ((math.sqrt(0.1 * 100.0), None), (2.5, 2.5)):
        anchored = NRSModel({**cfg, "depth_level_weight": 0.5, "init_depth": init}).eval()
        with torch.no_grad():
            for a, b in zip(anchored.parameters(), plain.parameters()):
                a.copy_(b)
        out = run(anchored)
        level = ((1.0 / r) * torch.ones(2)).log().sub(math.log(1.0 / ref)).pow(2).mean()
        expected = base["photometric"] + 1e-3 * base["smoothness"] + 0.5 * float(level)
        assert float(out["loss"]) == pytest.approx(expected, rel=1e-5)
    with pytest.raises(ValueError, match="model.depth_level_weight: expected null or a weight >= 0, got -1"):
        NRSModel({**cfg, "depth_level_weight": -1})
    with pytest.raises(ValueError, match="model.normalized_depth: expected null or a depth > 0 in metres, got 0"):
        NRSModel({**cfg, "normalized_depth": 0})


def test_a_run_whose_loss_uses_no_pixel_is_stopped_in_one_line(data, tmp_path, monkeypatch, capsys):
    # the frames' masks say no pixel sees the world: the photometric loss uses none and is exactly 0,
    # the way a collapsed run trains (every synthesized pixel invalid or lost to the auto-mask)
    from nrs_lite import train

    make_datasets = train.make_datasets

    def masked_out(cfg, root):
        ds, meta, rays, valid = make_datasets(cfg, root)
        for seq in ds.sequences.values():
            seq.valid = torch.zeros_like(seq.valid)
        return ds, meta, rays, valid

    monkeypatch.setattr(train, "make_datasets", masked_out)
    monkeypatch.setattr(train, "NO_PIXEL_STEPS", 3)
    trainer = Trainer(tiny(data, tmp_path / "dead", **{"model.camera_mode": "pinhole_dummy", "train.steps": 6}))
    with pytest.raises(train.TrainingCollapsed, match="training collapsed at step 3: the photometric loss used no "
                                                      "pixel in the last 3 steps"):
        trainer.train()
    assert [r["used_pixels"] for r in trainer.history] == [0, 0, 0]
    assert all(r["photometric"] == 0.0 for r in trainer.history)
    # the command line says it in one line and exits 2
    capsys.readouterr()
    rc = train.main([f"data.root={data}", f"out={tmp_path / 'cli'}", "model.camera_mode=pinhole_dummy",
                     "train.steps=6", "train.batch_size=2", "train.progress=false"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and err.startswith("error: training collapsed at step 3"), err
    # a healthy run on the same frames with their masks is not stopped, and logs each step's pixels
    monkeypatch.setattr(train, "make_datasets", make_datasets)
    healthy = Trainer(tiny(data, tmp_path / "ok", **{"model.camera_mode": "pinhole_dummy", "train.steps": 6}))
    healthy.train()
    assert healthy.step == 6 and all(int(r["used_pixels"]) > 0 for r in read_log(tmp_path / "ok"))


def test_automask_from_starts_auto_masking_at_its_step(data, tmp_path, monkeypatch):
    # train.automask_from 2: steps 1-2 with every pixel (as train.automask false), 3-5 auto-masked;
    # the first two steps' losses are those of a run without auto-masking
    seen = []
    forward = NRSModel.forward

    def spy(self, *args, **kwargs):
        seen.append(kwargs["automask"])
        return forward(self, *args, **kwargs)

    monkeypatch.setattr(NRSModel, "forward", spy)
    Trainer(tiny(data, tmp_path / "warm", **{"train.automask_from": 2})).train()
    assert seen == [False, False, True, True, True]
    Trainer(tiny(data, tmp_path / "off", **{"train.automask": False})).train()
    Trainer(tiny(data, tmp_path / "on")).train()
    loss = {name: [float(r["loss"]) for r in read_log(tmp_path / name)] for name in ("warm", "off", "on")}
    assert loss["warm"][:2] == pytest.approx(loss["off"][:2], rel=1e-6)
    assert loss["warm"][0] != pytest.approx(loss["on"][0], rel=1e-6)
    for bad in (0.5, -1, True):
        with pytest.raises(ConfigError, match=f"train.automask_from: expected null or a step >= 0, got {bad}"):
            Trainer(tiny(data, tmp_path / "bad", **{"train.automask_from": bad}))
    assert load_config(None, fast=False)["train"]["automask_from"] is None


def test_oracle_projection_softmax_puts_the_true_rays_through_the_soft_projection():
    # model.oracle_projection softmax: the oracle keeps the data's true camera but projects with its rays
    # (eq. 10) instead of the analytic model, so the two oracles differ only in the projection
    from nrs_lite import cameras, zoo

    zc = zoo.make_camera("fisheye", 64, 96)
    meta, rays, valid = zc.to_meta(), zc.rays().float(), zc.valid_mask()
    cfg = {"camera_mode": "oracle", "height": 64, "width": 96, "camera": meta}
    image = torch.rand(1, 3, 64, 96)
    analytic = NRSModel(cfg, true_rays=rays, true_valid=valid).predict(image)
    soft = NRSModel({**cfg, "oracle_projection": "softmax"}, true_rays=rays, true_valid=valid).predict(image)
    assert analytic["analytic"] and isinstance(analytic["camera"], cameras.KannalaBrandt)
    assert not soft["analytic"] and isinstance(soft["camera"], cameras.RaySurface)
    seen = valid.reshape(64, 96)
    # the same camera: the zoo's rays agree with the Kannala-Brandt model of its meta.json
    cos = (soft["rays"][0] * analytic["rays"][0]).sum(0)[seen]
    assert float(cos.clamp(max=1).acos().max().rad2deg()) < 0.05
    assert torch.equal(soft["camera"].valid_mask()[0, 0], seen)
    with pytest.raises(ValueError, match="model.oracle_projection: expected null or 'softmax', got 'soft'"):
        NRSModel({**cfg, "oracle_projection": "soft"}, true_rays=rays)
    with pytest.raises(ValueError, match="model.oracle_projection: only for camera_mode oracle, got camera_mode 'nrs_dummy'"):
        NRSModel({**cfg, "camera_mode": "nrs_dummy", "oracle_projection": "softmax"})
    with pytest.raises(ValueError, match=r"model.oracle_projection softmax: expected the data's true rays \(rays.npy\), got none"):
        NRSModel({**cfg, "oracle_projection": "softmax"})
    assert load_config(None, fast=False)["model"]["oracle_projection"] is None


def test_true_rotation_replaces_posenets_rotation_and_keeps_its_translation(data, tmp_path):
    # train.true_rotation (a diagnostic): the loss warps with each context's true rotation and
    # PoseNet's translation, which still learns
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    torch.manual_seed(0)
    target, contexts = torch.rand(2, 3, 32, 64), torch.rand(2, 2, 3, 32, 64)
    sched = {"lambda_r": 1.0, "temperature": None, "window": None}
    model = NRSModel({"camera_mode": "pinhole_dummy", "height": 32, "width": 64, "pose_order": "temporal"}).eval()
    R = axis_angle_to_rotation_matrix(0.05 * torch.randn(4, 3)).view(2, 2, 3, 3)
    out = model(target, contexts, sched, context_offsets=(-1, 1), true_rotation=R)
    for c, offset in enumerate((-1, 1)):
        T, own = out["T_ctx_from_tgt"][c], model.pose(target, contexts[:, c], offset)
        assert torch.allclose(T[:, :3, :3], R[:, c]) and not torch.allclose(own[:, :3, :3], R[:, c])
        assert torch.equal(T[:, :3, 3], own[:, :3, 3])
        assert torch.equal(T[:, 3], torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(2, 4))
    out["loss"].backward()
    assert model.pose_net.pred.weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match=r"true_rotation: expected \(B, C, 3, 3\) = \(2, 2, 3, 3\), got \(2, 3, 3\)"):
        model(target, contexts, sched, true_rotation=R[:, 0])
    # through the trainer: the batch's true rotations (no flip, so the batch is the loader's)
    tr = Trainer(tiny(data, tmp_path / "rot", **{"train.true_rotation": True, "augment.flip": 0.0}))
    batch = next(iter(tr._loader()))
    truth = batch["T_ctx_from_tgt"].clone()
    _, out = tr.train_step(batch)
    for c in range(truth.shape[1]):
        assert torch.allclose(out["T_ctx_from_tgt"][c][:, :3, :3], truth[:, c, :3, :3])
    del batch["T_ctx_from_tgt"]
    with pytest.raises(ValueError, match=r"train.true_rotation: expected true poses in the training data \(poses.txt\), got none"):
        tr.train_step(batch)


def test_true_translation_replaces_posenets_translation_and_with_the_rotation_gives_the_true_pose(data, tmp_path):
    # train.true_translation (a diagnostic): PoseNet's rotation with the true translation; both
    # switches together warp with the true poses
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix

    torch.manual_seed(0)
    target, contexts = torch.rand(2, 3, 32, 64), torch.rand(2, 2, 3, 32, 64)
    sched = {"lambda_r": 1.0, "temperature": None, "window": None}
    model = NRSModel({"camera_mode": "pinhole_dummy", "height": 32, "width": 64, "pose_order": "temporal"}).eval()
    t = 0.3 * torch.randn(2, 2, 3)
    out = model(target, contexts, sched, context_offsets=(-1, 1), true_translation=t)
    for c, offset in enumerate((-1, 1)):
        T, own = out["T_ctx_from_tgt"][c], model.pose(target, contexts[:, c], offset)
        assert torch.allclose(T[:, :3, 3], t[:, c]) and not torch.allclose(own[:, :3, 3], t[:, c])
        assert torch.equal(T[:, :3, :3], own[:, :3, :3])
    out["loss"].backward()
    assert model.pose_net.pred.weight.grad.abs().sum() > 0  # the rotation still learns
    with pytest.raises(ValueError, match=r"true_translation: expected \(B, C, 3\) = \(2, 2, 3\), got \(2, 3\)"):
        model(target, contexts, sched, true_translation=t[:, 0])
    R = axis_angle_to_rotation_matrix(0.05 * torch.randn(4, 3)).view(2, 2, 3, 3)
    out = model(target, contexts, sched, context_offsets=(-1, 1), true_rotation=R, true_translation=t)
    for c in range(2):
        assert torch.allclose(out["T_ctx_from_tgt"][c][:, :3, :3], R[:, c])
        assert torch.allclose(out["T_ctx_from_tgt"][c][:, :3, 3], t[:, c])
    # through the trainer, both switches (flips on: the flipped items' poses are mirrored with them)
    tr = Trainer(tiny(data, tmp_path / "pose", **{"train.true_rotation": True, "train.true_translation": True,
                                                  "augment.flip": 0.5}))
    torch.manual_seed(1)
    batch = next(iter(tr._loader()))
    truth, flipped = batch["T_ctx_from_tgt"].clone(), None
    aug = tr._augment

    def keep(b):
        nonlocal flipped
        b = aug(b)
        flipped = b["flipped"].clone()
        return b

    tr._augment = keep
    _, out = tr.train_step(batch)
    assert flipped.any() and not flipped.all(), "the seed should flip some items and not others"
    truth = torch.where(flipped.view(-1, 1, 1, 1), flip_pose(truth), truth)
    for c in range(truth.shape[1]):
        assert torch.allclose(out["T_ctx_from_tgt"][c], truth[:, c], atol=1e-6)
    del batch["T_ctx_from_tgt"]
    with pytest.raises(ValueError, match=r"train.true_rotation: expected true poses"):
        tr.train_step(batch)


def test_split_pose_net_takes_the_rotation_from_its_own_network_and_both_learn():
    # model.pose_net: split (experimental): translation from pose_net, rotation from rot_net, for both
    # pose orders; both networks get the loss's gradient; the default has no second network
    from nrs_lite.model import ConfigError as ModelConfigError

    torch.manual_seed(0)
    target, contexts = torch.rand(2, 3, 32, 64), torch.rand(2, 2, 3, 32, 64)
    model = NRSModel({"camera_mode": "pinhole_dummy", "height": 32, "width": 64, "pose_order": "temporal",
                      "pose_net": "split"}).eval()
    for offset, (a, b) in ((1, (target, contexts[:, 1])), (-1, (contexts[:, 0], target))):
        T = model.pose(target, contexts[:, 0 if offset < 0 else 1], offset)
        want = poses.pose_vec_to_mat(torch.cat([model.pose_net(a, b)[:, :3], model.rot_net(a, b)[:, 3:]], 1))
        assert torch.allclose(T, poses.invert(want) if offset < 0 else want, atol=1e-6)
        own = poses.pose_vec_to_mat(model.pose_net(a, b))
        assert not torch.allclose(want[:, :3, :3], own[:, :3, :3])  # not the first network's rotation
    out = model(target, contexts, {"lambda_r": 1.0, "temperature": None, "window": None}, context_offsets=(-1, 1))
    out["loss"].backward()
    assert model.pose_net.pred.weight.grad[:3].abs().sum() > 0 and model.rot_net.pred.weight.grad[3:].abs().sum() > 0
    assert model.pose_net.pred.weight.grad[3:].abs().sum() == 0  # the first network's rotation is unused
    assert NRSModel({"camera_mode": "pinhole_dummy", "height": 32, "width": 64}).rot_net is None
    with pytest.raises(ModelConfigError, match="model.pose_net: expected null or 'split', got 'two'"):
        NRSModel({"camera_mode": "pinhole_dummy", "height": 32, "width": 64, "pose_net": "two"})


def test_pose_rotation_scale_scales_only_posenets_angles_and_rejects_bad_values():
    # model.pose_rotation_scale (experimental): the angles get their own output scale, the translation keeps
    # 0.01 (Zhou et al.); same weights, so the angles are exactly x10 at 0.1 and the translation unchanged
    torch.manual_seed(0)
    a, b = torch.rand(2, 3, 32, 64), torch.rand(2, 3, 32, 64)
    cfg = {"camera_mode": "pinhole_dummy", "height": 32, "width": 64}
    plain, scaled = NRSModel(cfg).eval(), NRSModel({**cfg, "pose_rotation_scale": 0.1}).eval()
    scaled.load_state_dict(plain.state_dict())
    with torch.no_grad():
        v, w = plain.pose_net(a, b), scaled.pose_net(a, b)
    assert torch.equal(w[:, :3], v[:, :3])
    assert torch.allclose(w[:, 3:], 10 * v[:, 3:], rtol=1e-5, atol=1e-9) and v[:, 3:].abs().min() > 0
    torch.manual_seed(1)
    fresh = NRSModel({**cfg, "pose_rotation_scale": 0.1}).eval()
    torch.manual_seed(1)
    default = NRSModel(cfg).eval()
    with torch.no_grad():  # untrained, it predicts the default's motion: the random turn is not x10
        assert torch.allclose(fresh.pose_net(a, b), default.pose_net(a, b), rtol=1e-5, atol=1e-9)
    split = NRSModel({**cfg, "pose_rotation_scale": 0.1, "pose_net": "split"})
    assert split.rot_net.rotation_scale == 0.1 and split.pose_net.rotation_scale == 0.1
    for bad, shown in ((0, "0"), (-0.1, "-0.1"), (True, "True"), ("big", "'big'")):
        with pytest.raises(ValueError, match=f"model.pose_rotation_scale: expected null or a scale > 0, got {shown}"):
            NRSModel({**cfg, "pose_rotation_scale": bad})
    assert load_config(None, fast=False)["model"]["pose_rotation_scale"] is None
