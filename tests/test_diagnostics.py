"""bench/diagnostics: the depth-basin probe on a rendered drive (true camera, depth and poses)."""

import importlib.util
from pathlib import Path

import pytest

from nrs_lite import synth
from nrs_lite.data import SequenceDataset

ROOT = Path(__file__).resolve().parents[1]


def _module(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / "diagnostics" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("basin")
    synth.write_sequence(root / "train", "fisheye", frames=5, size=(64, 96), progress=False)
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
    for offset in (-1, 1):  # identity rotation: the error is the true rotation itself
        assert table[offset][2] == pytest.approx(table[offset][3], abs=1e-6)
