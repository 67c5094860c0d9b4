"""bench/diagnostics: the depth-basin probe on a rendered drive (true camera, depth and poses)."""

import argparse
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from nrs_lite import synth
from nrs_lite.data import SequenceDataset

ROOT = Path(__file__).resolve().parents[1]


def _module(name, folder="bench/diagnostics"):
    spec = importlib.util.spec_from_file_location(name, ROOT / folder / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("basin")
    synth.write_sequence(root / "train", "fisheye", frames=5, size=(64, 96), progress=False, pan_deg=8.0, nod_deg=3.0)
    return root / "train"


def test_photometric_loss_is_lowest_at_the_true_depth(drive):
    # camera, poses, warp and loss agree with the renderer: scaling the true range of the whole
    # image away from 1 (closer or farther) makes the warped context look less like the target.
    # (64x96: at 32x48 a fisheye pixel spans ~5.6 degrees and even the true warp loses to identity)
    basin = _module("depth_basin")
    dataset = SequenceDataset(drive.parent, sequences=["train"], context=(-1, 1))
    region = basin.region_mask(64, 96, (0.0, 1.0), (0.0, 1.0))
    table, ident = basin.basin(dataset, region, factors=(0.5, 1.0, 2.0), every=1)
    errors = {k: v[0] for k, v in table.items()}
    assert errors[1.0] < 0.7 * min(errors[0.5], errors[2.0]), errors
    assert errors[1.0] < ident  # the true warp beats not warping
    assert table[1.0][2] > table[0.5][2] and table[1.0][2] > table[2.0][2]  # and wins the auto-mask more often


class _Truth:
    """A stand-in for a trained model that predicts the rendered truth: the data's camera, its range
    times ``scale`` and its poses (looked up by the target image)."""

    def __init__(self, dataset, scale=1.0):
        from nrs_lite import cameras

        seq = dataset.sequences[dataset.items[0][0]]
        self.camera = cameras.from_meta(seq.meta["camera"], *seq.size)
        self.items = {dataset[i]["image"].numpy().tobytes(): dataset[i] for i in range(len(dataset))}
        self.scale = scale

    def _item(self, image):
        return self.items[image[0].numpy().tobytes()]

    def predict(self, image, radial_analytic=False):
        return {"camera": self.camera, "depth": self._item(image)["depth"][None] * self.scale}

    def pose(self, target, context, offset):
        item = self._item(target)
        ctx = [c for c in range(item["context"].shape[0]) if item["context"][c].equal(context[0])]
        return item["T_ctx_from_tgt"][ctx[0]][None]


def test_a_model_that_predicts_the_truth_gives_the_truths_table(drive):
    basin = _module("depth_basin")
    dataset = SequenceDataset(drive.parent, sequences=["train"], context=(-1, 1))
    region = basin.region_mask(64, 96, (0.5, 1.0), (0.0, 1.0))
    factors = (0.5, 1.0, 2.0)
    truth = basin.basin(dataset, region, factors=factors, every=2)
    assert basin.basin(dataset, region, factors=factors, every=2, model=_Truth(dataset)) == truth
    assert basin.basin(dataset, region, factors=factors, every=2, model=_Truth(dataset), own=True) == truth


def test_an_oracle_checkpoint_gives_the_truths_table_and_main_runs_own(drive, tmp_path, capsys):
    # a real NRSModel (oracle mode: the data's own camera) through load_checkpoint: its camera is the
    # true one, so --checkpoint alone changes nothing; --own (an untrained depth and pose) still runs
    import torch

    from nrs_lite.model import NRSModel
    from nrs_lite.train import load_config

    basin = _module("depth_basin")
    dataset = SequenceDataset(drive.parent, sequences=["train"], context=(-1, 1))
    cfg = load_config(ROOT / "configs" / "fisheye_oracle.yaml")
    cfg["model"].update(height=64, width=96, camera=dataset.sequences["train"].meta["camera"])
    torch.save({"config": cfg, "model": NRSModel(cfg["model"]).state_dict()}, tmp_path / "checkpoint.pt")
    model = basin.load_checkpoint(tmp_path / "checkpoint.pt")[0]
    region = basin.region_mask(64, 96, (0.5, 1.0), (0.0, 1.0))
    truth = basin.basin(dataset, region, factors=(0.5, 1.0), every=2)
    assert basin.basin(dataset, region, factors=(0.5, 1.0), every=2, model=model) == truth
    argv = ["--data", str(drive), "--every", "2", "--factors", "1", "4", "--checkpoint", str(tmp_path / "checkpoint.pt")]
    assert basin.main(argv + ["--own"]) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 4


def test_own_depth_twice_too_far_has_its_minimum_at_one_half(drive):
    # --own scales the model's depth: a model whose depth is twice the truth's is best at k = 0.5
    basin = _module("depth_basin")
    dataset = SequenceDataset(drive.parent, sequences=["train"], context=(-1, 1))
    region = basin.region_mask(64, 96, (0.0, 1.0), (0.0, 1.0))
    table, _ = basin.basin(dataset, region, factors=(0.25, 0.5, 1.0), every=2, model=_Truth(dataset, 2.0), own=True)
    errors = {k: v[0] for k, v in table.items()}
    assert errors[0.5] < 0.7 * min(errors[0.25], errors[1.0]), errors


def test_a_per_pixel_ray_surface_is_a_one_line_error(drive):
    from nrs_lite import cameras

    basin = _module("depth_basin")
    dataset = SequenceDataset(drive.parent, sequences=["train"], context=(-1, 1))
    model = _Truth(dataset)
    model.camera = cameras.RaySurface(model.camera.rays())
    with pytest.raises(ValueError, match="closed form"):
        basin.basin(dataset, basin.region_mask(64, 96, (0.0, 1.0), (0.0, 1.0)), factors=(1.0,), model=model)


def test_own_without_a_checkpoint_is_refused(drive):
    with pytest.raises(SystemExit):
        _module("depth_basin").main(["--data", str(drive), "--own"])


def test_region_outside_the_image_is_a_one_line_error():
    basin = _module("depth_basin")
    with pytest.raises(ValueError, match="--region: expected fractions"):
        basin.region_mask(32, 48, (0.5, 0.4), (0.0, 1.0))


def test_main_prints_the_table(drive, capsys):
    assert _module("depth_basin").main(["--data", str(drive), "--every", "2", "--factors", "1", "4"]) == 0
    out = capsys.readouterr().out
    assert "identity" in out and len(out.strip().splitlines()) == 4  # header lines + two factors


def test_pose_direction_tells_a_reversed_translation(drive):
    # a pose network that always answers "the context camera sits 1 m ahead along z" (identity rotation):
    # right for the past frame of a forward drive (its points lie further ahead: +z), reversed for the next
    import torch

    class Ahead:
        def pose(self, target, context, offset):
            T = torch.eye(4).expand(target.shape[0], 4, 4).clone()
            T[:, 2, 3] = 1.0
            return T

    mod = _module("pose_direction")
    dataset = SequenceDataset(drive.parent, sequences=["train"], context=(-1, 1))
    table = mod.pose_agreement(Ahead(), dataset, (-1, 1))
    assert table[-1][0] > 0.9 and table[-1][1] == 0.0
    assert table[1][0] < -0.9 and table[1][1] == 1.0
    for offset in (-1, 1):  # identity rotation: the error is the true rotation itself, the gain 0
        assert table[offset][2] == pytest.approx(table[offset][3], abs=1e-6)
        assert table[offset][3] > 0.1 and table[offset][4] == 0.0


def test_pose_direction_rotation_gain_is_one_for_the_truth_and_minus_one_turned_back(drive):

    dataset = SequenceDataset(drive.parent, sequences=["train"], context=(-1, 1))
    truth = {}  # the true pose of every (target, context) pair, found by the images
    for i in range(len(dataset)):
        item = dataset[i]
        for c, offset in enumerate((-1, 1)):
            truth[(float(item["image"].sum()), offset)] = item["T_ctx_from_tgt"][c]

    class Known:
        def __init__(self, turn_back):
            self.turn_back = turn_back

        def pose(self, target, context, offset):
            T = truth[(float(target[0].sum()), offset)].clone()
            if self.turn_back:
                T[:3, :3] = T[:3, :3].T.clone()
            return T[None]

    mod = _module("pose_direction")
    right = mod.pose_agreement(Known(False), dataset, (-1, 1))
    back = mod.pose_agreement(Known(True), dataset, (-1, 1))
    for offset in (-1, 1):
        assert right[offset][0] == pytest.approx(1.0, abs=1e-5) and right[offset][2] < 0.05
        assert right[offset][4] == pytest.approx(1.0, abs=1e-3)
        assert back[offset][4] == pytest.approx(-1.0, abs=1e-3)
        assert back[offset][2] == pytest.approx(2 * back[offset][3], rel=1e-3)


def _true_pose_model(dataset, batch, reverse_translation: bool):
    """An oracle NRSModel (the data's fisheye) whose pose network answers the true pose of each context
    (its translation negated with ``reverse_translation``)."""
    from nrs_lite.model import NRSModel

    model = NRSModel({"camera_mode": "oracle", "height": 64, "width": 96, "camera": dataset.meta("train")["camera"],
                      "pose_order": "temporal"})

    def pose(target, context, offset):
        T = batch["T_ctx_from_tgt"][:, (-1, 1).index(offset)].float().clone()
        if reverse_translation:
            T[:, :3, 3] = -T[:, :3, 3]
        return T

    model.pose = pose
    return model


def test_depth_use_tells_a_warp_that_needs_its_depth_from_one_that_does_not(drive):
    # with the true camera, range and pose the warp needs its depth: every pixel far is worse; with the
    # translation reversed (the trap of the pinhole RS-L row) the true depth moves every point the wrong
    # way and no parallax at all is better
    from nrs_lite.train import _collate

    mod = _module("depth_use")
    dataset = SequenceDataset(drive.parent, sequences=["train"], context=(-1, 1))
    batch = _collate([dataset[i] for i in range(len(dataset))])
    assert all(k == "range" for k in batch["depth_kind"])
    sched = {"lambda_r": 1.0, "temperature": None, "window": None}
    true_inv = 1.0 / batch["depth"].reshape(-1, 1, 64, 96).float().clamp(0.1, 100.0)
    result = {}
    for reverse in (False, True):  # the depth network answers the true range
        model = _true_pose_model(dataset, batch, reverse)
        with mod.depth_replaced(model, lambda image, inv: [true_inv]):
            result[reverse] = mod.depth_use(model, batch, sched, (-1, 1))
    right, wrong = result[False], result[True]
    assert right["far"] > 1.2 * right["predicted"], right
    assert right["true"] == pytest.approx(right["predicted"], rel=1e-4)  # the prediction is the true range
    assert wrong["far"] < wrong["predicted"], wrong
    assert wrong["far"] == pytest.approx(right["far"], rel=0.05)  # at max_depth the translation hardly matters


def test_pose_race_probes_the_run_at_the_steps_asked_for(drive, tmp_path):
    # bench/diagnostics/pose_race.py: a 3-step run probed at steps 1 and 3; its photometric loss is the
    # trainer's own (losses.csv), the cosines and the depth quantiles are well formed
    import csv

    from nrs_lite.train import load_config

    mod = _module("pose_race")
    cfg = load_config(None, {"data.root": str(drive.parent), "out": str(tmp_path / "run"), "model.camera_mode": "oracle",
                             "train.steps": 3, "train.batch_size": 2, "train.log_every": 1, "train.progress": False},
                      fast=False)
    lines = []
    records = mod.race(cfg, [1, 3], every=1, printer=lines.append)
    assert [r["step"] for r in records] == [1, 3] and len(lines) == 2
    with open(tmp_path / "run" / "losses.csv", newline="") as f:
        logged = {int(r["step"]): float(r["photometric"]) for r in csv.DictReader(f)}
    for r in records:
        assert r["photometric"] == pytest.approx(logged[r["step"]], rel=1e-6)
        assert 0 < r["depth"][0] <= r["depth"][1] <= r["depth"][2]
        assert set(r["offsets"]) == {-1, 1}
        assert all(-1 <= c <= 1 and 0 <= rev <= 1 for c, rev in r["offsets"].values())


def _drive_steps(n, yaw_deg=3.0, lengths=1.0, turn_deg=0.0, extra_yaw_deg=0.0):
    """Frame-to-frame steps (n,4,4) of a gentle curve: each step ``lengths`` m forward (repeated; +z, turned by
    ``turn_deg`` about x, alternating sign) and a yaw about y of ``yaw_deg`` (+ ``extra_yaw_deg``)."""
    import numpy as np

    def rot(axis, deg):
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        R = np.eye(3)
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
        return R

    steps = np.tile(np.eye(4), (n, 1, 1))
    for i, length in enumerate(np.resize(lengths, n)):
        steps[i, :3, :3] = rot(1, yaw_deg + extra_yaw_deg)
        steps[i, :3, 3] = rot(0, turn_deg * (-1) ** i) @ [0.0, 0.0, length]
    return steps


def _chain(steps, start=None):
    import numpy as np

    out = [np.eye(4) if start is None else start]
    for s in steps:
        out.append(out[-1] @ s)
    return np.stack(out)


def test_ate_parts_takes_each_part_from_the_truth():
    import numpy as np

    from nrs_lite.metrics import snippet_ate_stats

    mod = _module("ate_parts")
    n = 11
    start = _chain(_drive_steps(1, yaw_deg=40.0, lengths=5.0))[-1]  # the truth starts off the origin
    gt = _chain(_drive_steps(n), start)
    wrong = {  # a prediction wrong in one part of every step; it starts at the identity
        0: _chain(_drive_steps(n, extra_yaw_deg=2.0)),  # rotation
        1: _chain(_drive_steps(n, turn_deg=10.0)),  # direction
        2: _chain(_drive_steps(n, lengths=[1.0, 2.0])),  # length
    }
    for part, pred in wrong.items():
        # everything from the truth: the true steps, chained from the predicted first pose
        mixed = mod.mixed_trajectory(gt, pred, True, True, True)
        assert np.abs(np.linalg.inv(mixed[0]) @ mixed - np.linalg.inv(gt[0]) @ gt).max() < 1e-9
        np.testing.assert_allclose(mixed[0], pred[0])
        table = mod.parts(gt, pred)
        assert table["predicted"] == pytest.approx(snippet_ate_stats(gt, pred)["snippet_ate_mean"])
        assert table["predicted"] > 1e-3, (part, table)
        for name, flags in mod.MIXES.items():  # ~0 exactly when the mix takes the wrong part from the truth
            assert (table[name] < 1e-9) == flags[part], (part, name, table)

    # hand-made: the direction is 10 deg off in every step, nothing else
    steps = mod.parts(gt, wrong[1], with_steps=True)
    assert steps["predicted"][1:] == pytest.approx((10.0, 0.0), abs=1e-5)
    assert steps["true direction"][1:] == pytest.approx((0.0, 0.0), abs=1e-5)  # acos near 1: ~1e-6 deg
    # every step twice as long: the least-squares scale of each snippet absorbs it
    doubled = _chain(_drive_steps(n, lengths=2.0))
    assert snippet_ate_stats(gt, doubled)["snippet_ate_mean"] < 1e-12
    assert mod.parts(gt, doubled)["predicted"] < 1e-12
    # a straight drive with steps of 1, 2, 1, 2 m (true 1 m): 2 snippets, z = 0 1 3 4 6 and 0 2 3 5 6
    line, alternating = _chain(_drive_steps(5, yaw_deg=0.0)), _chain(_drive_steps(5, yaw_deg=0.0, lengths=[1.0, 2.0]))
    g = np.arange(5.0)
    hand = [np.sqrt(((g - g @ p / (p @ p) * p) ** 2).sum()) / 5 for p in (np.array([0, 1, 3, 4, 6.0]), np.array([0, 2, 3, 5, 6.0]))]
    assert mod.parts(line, alternating)["predicted"] == pytest.approx(np.mean(hand), rel=1e-9)
    assert mod.parts(line, alternating)["true length"] < 1e-12


def test_ate_parts_main_prints_the_six_mixes_and_a_missing_file_is_one_line(tmp_path, capsys):
    import numpy as np

    mod = _module("ate_parts")
    gt, pred = _chain(_drive_steps(7)), _chain(_drive_steps(7, lengths=[1.0, 2.0]))
    # two runs (a jump in index), as evaluation writes them: the step across the jump is not scored
    index = np.concatenate([np.arange(8), 20 + np.arange(8)])
    np.savez(tmp_path / "trajectory.npz", index=index, gt_cam_to_world=np.concatenate([gt, gt[::-1]]),
             pred_cam_to_world=np.concatenate([pred, pred[::-1]]))
    assert mod.main([str(tmp_path)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 + 6 and [line.split("  ")[0].strip() for line in lines[2:]] == list(mod.MIXES)
    assert mod.parts(np.concatenate([gt, gt[::-1]]), np.concatenate([pred, pred[::-1]]), index)["true length"] < 1e-9

    assert mod.main([str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "expected a trajectory.npz" in err[0] and "missing" in err[0]


def test_window_coverage_finds_the_matches_the_template_flow_misses_on_the_catadioptric_ring(tmp_path, capsys):
    # the true match (argmax over the true rays, true range and poses) against three window centres:
    # on the mirror's inner edge (the near road, 50-60 deg from the downward axis) the pinhole template's
    # flow overshoots the catadioptric camera's small image motion, the target pixel does not
    mod = _module("window_coverage")
    seq = tmp_path / "drive" / "train"
    synth.write_sequence(seq, "catadioptric", frames=5, size=(64, 96), progress=False, pan_deg=8.0, nod_deg=3.0)
    rows = mod.coverage(seq, window=11, every=1)
    assert [r[0] for r in rows][:2] == [50, 60]  # the ring starts at 50 deg (zoo: rays 50-110 deg)
    inner = rows[0][3]
    assert inner["template"][0] > 20.0, rows
    assert inner["pixel"][0] < 2.0 and inner["surface"][0] < 2.0, rows
    assert all(r[3]["surface"][0] < 2.0 for r in rows), rows  # the true surface's centre holds its matches
    # a window as wide as the image holds every match wherever it sits
    wide = mod.coverage(seq, window=193, every=2)
    assert all(res[0] == 0.0 for r in wide for res in r[3].values())

    assert mod.main(["--data", str(seq), "--every", "2"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[1].split()[-3:] == list(mod.CENTERS) and len(out) == 2 + len(wide)
    for argv, expected in ((["--data", str(seq), "--window", "10"], "odd window"),
                           (["--data", str(tmp_path / "none")], "rays.npy")):
        assert mod.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0], err


def _ray_learning_drive(tmp_path, camera):
    """bench/ray_learning.py as a module and a 6-frame look-around drive of ``camera`` loaded by it."""
    bench = _module("ray_learning", "bench")
    seq = tmp_path / "drive" / "train"
    synth.write_sequence(seq, camera, frames=6, size=(64, 96), progress=False, pan_deg=8.0, nod_deg=3.0)
    return bench, bench.load(seq)


def test_ray_learning_size_option_parses_hxw_and_refuses_other_sizes_in_one_line(capsys):
    # bench/ray_learning.py --size 128x192 renders its drive at that size; a size the depth network cannot
    # take (not a multiple of 32) or not HxW at all is argparse's one-line error naming what was expected
    bench = _module("ray_learning", "bench")
    parser = bench.drive_arguments(argparse.ArgumentParser())
    assert parser.parse_args([]).size == [64, 96]
    assert parser.parse_args(["--size", "128x192"]).size == [128, 192]
    for bad, expected in (("65x96", "multiples of 32"), ("128", "HxW"), ("0x96", "positive")):
        with pytest.raises(SystemExit):
            parser.parse_args(["--size", bad])
        err = capsys.readouterr().err.strip().splitlines()
        assert expected in err[-1] and bad.split("x")[0] in err[-1], err


def test_ray_learning_moves_the_radial_camera_towards_the_mirror_with_true_depth_and_pose(tmp_path):
    # bench/ray_learning.py --camera catadioptric --residual radial: only the radial camera is learned,
    # depth and poses are the drive's truth; 50 steps take it from the template (64 deg median) towards
    # the mirror camera (the bench's 60-frame drive: 39 deg at step 50, 0.4-1.1 from step 350)
    bench, data = _ray_learning_drive(tmp_path, "catadioptric")
    rows = bench.run(1.0, 50, 0.02, data, residual="radial", mask="cut")
    assert [r[0] for r in rows] == [0, 50]
    assert rows[0][2] > 55.0 and rows[-1][2] < rows[0][2] - 10.0, rows
    with pytest.raises(ValueError, match="radial"):
        bench.run(1.0, 1, 0.02, data, residual="radial", init="true")


def test_ray_learning_decoder_reaches_the_fisheye_when_told_the_rays(tmp_path):
    # bench/ray_learning.py --residual decoder --target rays: the paper's per-frame decoder (and the encoder)
    # at the paper's lr 2e-4, trained on the true rays themselves, leaves the dummy template (39 deg from the
    # fisheye) within 50 steps (the bench's 60-frame drive: 8.4 deg at step 50); the photometric target starts
    # from the same decoder and its gradient moves it; a target that does not exist is an error naming the ones that do
    bench, data = _ray_learning_drive(tmp_path, "fisheye")
    rows = bench.run(1.0, 50, bench.DEFAULT_LR["decoder"], data, residual="decoder", target="rays")
    assert [r[0] for r in rows] == [0, 50]
    assert rows[0][2] > 30.0 and rows[-1][2] < 0.5 * rows[0][2], rows
    photometric = bench.run(1.0, 2, bench.DEFAULT_LR["decoder"], data, residual="decoder", batch=2, every=1)
    assert [r[0] for r in photometric] == [0, 1, 2] and photometric[0][1:] == rows[0][1:]  # the same start
    assert photometric[2][1] != photometric[0][1], photometric  # the loss's gradient reached the decoder
    with pytest.raises(ValueError, match="photometric"):
        bench.run(1.0, 1, 2e-4, data, residual="decoder", target="depth")


def test_depth_use_main_evaluates_the_sequence_asked_for(tmp_path, capsys):
    # bench/diagnostics/depth_use.py --sequence val: a 2-step run's checkpoint evaluated on its training
    # frames and on a held-out drive 300 m further down the street; the two lines name their frames and
    # their losses differ (another stretch of street), and an unknown sequence is a one-line error
    from nrs_lite.train import Trainer, load_config

    mod = _module("depth_use")
    root = tmp_path / "data"
    synth.write_sequence(root / "train", "pinhole", frames=4, size=(64, 96), progress=False, pan_deg=8.0)
    synth.write_sequence(root / "val", "pinhole", frames=4, size=(64, 96), progress=False, pan_deg=8.0, start=300.0)
    cfg = load_config(None, {"data.root": str(root), "data.val_sequence": "val", "out": str(tmp_path / "run"),
                             "model.camera_mode": "template_known", "train.steps": 2, "train.batch_size": 2,
                             "train.progress": False}, fast=False)
    Trainer(cfg, resume=False).train()
    checkpoint = str(tmp_path / "run" / "checkpoint.pt")
    lines = {}
    for sequence in (None, "val"):
        assert mod.main(["--checkpoint", checkpoint, "--frames", "2"] + (["--sequence", sequence] if sequence else [])) == 0
        lines[sequence] = capsys.readouterr().out.strip()
    assert "(training frames)" in lines[None] and "(val)" in lines["val"]
    assert lines[None].split("):")[1] != lines["val"].split("):")[1]
    with pytest.raises(FileNotFoundError, match="nowhere"):
        mod.main(["--checkpoint", checkpoint, "--sequence", "nowhere"])


def test_pose_rotation_learns_the_turn_when_handed_the_true_translation(tmp_path):
    # bench/diagnostics/pose_rotation.py --given translation: PoseNet alone, with the drive's true range,
    # rays and translation, learns the look-around's rotation (the bench's 60-frame drive: gain 0.99,
    # error 0.16 of 0.93 deg at step 100); here a short drive that turns twice as far; bad options are
    # one-line errors
    pose_rotation = _module("pose_rotation")
    bench = _module("ray_learning", "bench")
    seq = tmp_path / "drive" / "train"
    synth.write_sequence(seq, "fisheye", frames=10, size=(64, 96), progress=False, pan_deg=16.0, nod_deg=6.0)
    data = bench.load(seq)
    rows = pose_rotation.run(data, 60, given="translation", every=60, printer=lambda line: None)
    assert [r[0] for r in rows] == [0, 60]
    for offset in pose_rotation.OFFSETS:
        _, err0, true0, _, _ = rows[0][1][offset]
        gain, err, true, _, _ = rows[-1][1][offset]
        assert true == true0 > 0.4, rows
        assert gain > 0.6 and err < 0.5 * min(err0, true), rows
    with pytest.raises(ValueError, match="given: expected one of"):
        pose_rotation.run(data, 1, given="rotation")
    with pytest.raises(ValueError, match="depth_scale: expected a positive factor, got 0"):
        pose_rotation.run(data, 1, depth_scale=0)


def test_heldout_drive_evaluates_every_seed_on_a_longer_drive_that_extends_the_tables(tmp_path, capsys, monkeypatch):
    # bench/diagnostics/heldout_drive.py on a tiny fisheye table (2 steps, 6 held-out frames, two seeds):
    # every seed's checkpoint is evaluated on a 9-frame drive from the same start; its first frames are the
    # table's held-out drive, so the table's own numbers come back from them exactly; the targets are
    # printed on both drives from the metrics on disk; a rerun reuses them; too few frames is an error
    from test_reproduce import TINY

    from nrs_lite import evaluate, reproduce

    monkeypatch.delenv("NRS_FAST", raising=False)
    results, data = tmp_path / "results", tmp_path / "data"
    assert reproduce.main(["--table", "fisheye", "--rows", "pinhole_dummy", "nrs_dummy", "oracle", "--seeds", "2",
                           "--results", str(results), "--data-dir", str(data), "--no-figures"] + TINY) == 0
    mod = _module("heldout_drive")
    args = ["--table", "fisheye", "--results", str(results), "--frames", "9", "--data-dir", str(tmp_path / "long"), "--quiet"]
    capsys.readouterr()
    assert mod.main(args) == 0
    out = capsys.readouterr().out
    longer = {}
    for row in ("pinhole_dummy", "nrs_dummy", "oracle"):
        for name in (row, f"{row}-seed1"):
            own = reproduce._read_json(results / "fisheye" / name / "metrics.json")
            longer[name] = reproduce._read_json(results / "fisheye" / name / "heldout9" / "metrics.json")
            assert longer[name]["n_frames"] > own["n_frames"]
        assert f"{row:16s} seeds 0,1 " in out
    [folder] = (tmp_path / "long").glob("fisheye_32x64_s0_vs300_pan8_nod3_f9")
    own = reproduce._read_json(results / "fisheye" / "oracle-seed1" / "metrics.json")
    again = evaluate.evaluate(results / "fisheye" / "oracle-seed1" / "run" / "checkpoint.pt", folder,
                              frames=f"0:{own['n_frames']}", progress=False)
    assert again["depth"]["abs_rel"] == own["depth"]["abs_rel"]  # the table's frames, the table's number
    ratio = (np.median([longer[n]["depth"]["abs_rel"] for n in ("nrs_dummy", "nrs_dummy-seed1")])
             / np.median([longer[n]["depth"]["abs_rel"] for n in ("oracle", "oracle-seed1")]))
    line = next(x for x in out.splitlines() if "within 1.15x of the oracle [nrs_dummy]" in x)
    assert line.split("->")[1].strip().startswith(f"{ratio:.3f}x"), (line, ratio)

    def no_evaluation(*a, **k):
        raise AssertionError("evaluated again")
    monkeypatch.setattr(evaluate, "evaluate", no_evaluation)
    assert mod.main(args) == 0 and capsys.readouterr().out == out
    with pytest.raises(ValueError, match="expected at least the table's 6 held-out frames, got 3"):
        mod.main(args[:5] + ["3"] + args[6:])
