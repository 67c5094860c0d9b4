"""On-disk sequences: make_synthetic writes them, SequenceDataset reads them, reruns resume."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from nrs_lite import cameras, data, synth, zoo

SIZE = (24, 32)
ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("make_synthetic", ROOT / "data_scripts" / "make_synthetic.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _files(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_dataset_reads_what_make_synthetic_wrote(tmp_path):
    out = tmp_path / "uw"
    assert _script().main(["--camera", "underwater", "--frames", "4", "--size", "24x32", "--seed", "1",
                           "--out", str(out), "--quiet"]) == 0
    ds = data.SequenceDataset(out)
    assert len(ds) == 2 and [it for it in ds.items] == [("uw", 1), ("uw", 2)]
    item = ds[0]
    assert item["image"].shape == (3, *SIZE) and item["context"].shape == (2, 3, *SIZE)
    assert item["index"] == 1 and item["sequence"] == "uw" and item["depth_kind"] == "range"
    # the same frames, rendered again in memory, are what the files hold
    cam = zoo.make_camera("underwater", *SIZE)
    scene = synth.urban_canyon(1)
    rig = synth.drive(scene, 4)
    ref = zoo.capture(scene, cam, rig[[0, 1, 2]], seed=1)
    assert (item["image"] - ref["image"][1]).abs().max() <= 0.5 / 255 + 1e-6
    assert torch.equal(item["context"][0], data.load_image(out / "rgb" / "000000.png"))
    torch.testing.assert_close(item["depth"], ref["range"][1])
    torch.testing.assert_close(item["cam_to_world"], ref["cam_to_world"][1].float())
    expected = torch.linalg.inv(ref["cam_to_world"][[0, 2]]) @ ref["cam_to_world"][1]
    torch.testing.assert_close(item["T_ctx_from_tgt"], expected.float(), atol=1e-5, rtol=1e-5)
    assert torch.equal(item["rays"], cam.rays()[0]) and torch.equal(item["origins"], cam.origins()[0])
    assert torch.equal(item["valid"], cam.valid_mask()[0])
    meta = ds.meta("uw")
    assert meta["camera"]["model"] == "ray_field" and meta["depth"] == "range" and "licence" in meta
    assert isinstance(ds.camera("uw"), cameras.RaySurface)
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["files"]) == {str(p.relative_to(out)) for p in out.rglob("*")
                                      if p.is_file() and p.name != "manifest.json"}
    assert not list(out.rglob(".*tmp*"))


def test_preset_writes_one_drive_through_three_cameras(tmp_path):
    paths = synth.write_preset(tmp_path, "multifov-lite", frames=3, size=SIZE, progress=False)
    assert [p.name for p in paths] == ["pinhole", "fisheye", "catadioptric"]
    ds = data.SequenceDataset(tmp_path)
    assert sorted(ds.sequences) == ["catadioptric", "fisheye", "pinhole"] and len(ds) == 3
    for name, model in (("pinhole", "pinhole"), ("fisheye", "kannala_brandt"), ("catadioptric", "unified")):
        cam = ds.camera(name)
        assert cam.to_meta()["model"] == model
        rays = torch.from_numpy(np.load(tmp_path / name / "rays.npy"))
        torch.testing.assert_close(cam.rays()[0], rays)  # meta.json's model reproduces rays.npy
    # same car poses: the catadioptric camera sits 0.5 m above the pinhole on the same rig
    Tp = data.read_poses(tmp_path / "pinhole" / "poses.txt")
    Tc = data.read_poses(tmp_path / "catadioptric" / "poses.txt")
    torch.testing.assert_close(Tc[:, :3, 3] - Tp[:, :3, 3], (Tp[:, :3, :3] @ torch.tensor(
        [0.0, -0.5, 0.0], dtype=torch.float64))[..., None].squeeze(-1).expand(3, 3), atol=1e-6, rtol=0)


def test_interrupted_generation_resumes_to_identical_files(tmp_path, monkeypatch):
    full, part = tmp_path / "full", tmp_path / "part"
    synth.write_sequence(full, "fisheye", 4, SIZE, seed=2, progress=False)
    # 1) a clean stop after two frames
    synth.write_sequence(part, "fisheye", 4, SIZE, seed=2, progress=False, stop_after=2)
    assert sorted(p.name for p in (part / "rgb").iterdir()) == ["000000.png", "000001.png"]
    # 2) a crash in the middle of writing frame 2's depth file
    real = synth._save_npy

    def exploding(array):
        if array.ndim == 2 and array.dtype == np.float32:  # a depth frame
            def write(tmp):
                tmp.write_bytes(b"half a file")
                raise KeyboardInterrupt
            return write
        return real(array)

    monkeypatch.setattr(synth, "_save_npy", exploding)
    with pytest.raises(KeyboardInterrupt):
        synth.write_sequence(part, "fisheye", 4, SIZE, seed=2, progress=False)
    monkeypatch.setattr(synth, "_save_npy", real)
    assert not list(part.rglob(".*tmp*"))  # no half-written file left behind
    assert not (part / "depth" / "000002.npy").exists()
    manifest = json.loads((part / "manifest.json").read_text())
    assert "rgb/000002.png" not in manifest["files"]  # the broken frame is not marked done
    # 3) a corrupted finished frame is detected by its checksum and redone
    (part / "rgb" / "000000.png").write_bytes(b"garbage")
    synth.write_sequence(part, "fisheye", 4, SIZE, seed=2, progress=False)
    assert _files(part) == _files(full)
    # a different sequence in the same folder is refused
    with pytest.raises(ValueError, match=r"same sequence, got different \['seed', 'source'\]"):
        synth.write_sequence(part, "fisheye", 4, SIZE, seed=3, progress=False)
    # a longer drive extends the sequence: the first frames stay, byte for byte
    before = _files(part)
    synth.write_sequence(part, "fisheye", 5, SIZE, seed=2, progress=False)
    after = _files(part)
    assert all(after[k] == v for k, v in before.items() if k.startswith(("rgb/", "depth/")))
    assert len(data.read_poses(part / "poses.txt")) == 5 and "rgb/000004.png" in after


def test_make_synthetic_start_renders_a_longer_held_out_drive(tmp_path, capsys):
    """--start 300 continues the tables' held-out drive (train.generate_synthetic's "val"): its first
    frames are that drive's files, byte for byte (bench/diagnostics/heldout_drive.py relies on it)."""
    from nrs_lite import train

    spec = {"camera": "pinhole", "size": [24, 32], "train_frames": 1, "val_frames": 2, "pan_deg": 8.0, "nod_deg": 3.0}
    train.generate_synthetic(tmp_path / "table", spec)
    out = tmp_path / "long"
    assert _script().main(["--camera", "pinhole", "--frames", "3", "--size", "24x32", "--start", "300",
                           "--pan-deg", "8", "--nod-deg", "3", "--out", str(out), "--quiet"]) == 0
    val = tmp_path / "table" / "val"
    for name in ("rgb/000000.png", "rgb/000001.png", "depth/000000.npy", "depth/000001.npy"):
        assert (out / name).read_bytes() == (val / name).read_bytes(), name
    assert (out / "poses.txt").read_text().splitlines()[:2] == (val / "poses.txt").read_text().splitlines()
    assert json.loads((out / "meta.json").read_text())["start_m"] == 300.0
    train_poses = data.read_poses(tmp_path / "table" / "train" / "poses.txt")
    assert float(data.read_poses(out / "poses.txt")[0, 2, 3] - train_poses[0, 2, 3]) == pytest.approx(300.0, abs=1.0)
    with pytest.raises(SystemExit):
        _script().main(["--camera", "pinhole", "--start", "-5", "--out", str(tmp_path / "bad")])
    assert "expected start >= 0 m along the street, got -5.0" in capsys.readouterr().err
    with pytest.raises(ValueError, match="expected start >= 0 m"):
        synth.drive(synth.urban_canyon(0), 3, start=float("nan"))


def test_frames_selection_stride_and_split(tmp_path):
    synth.write_sequence(tmp_path / "s", "pinhole", 6, SIZE, progress=False)
    train, val = data.split_indices(6, 1 / 3, seed=0)
    assert sorted(train + val) == list(range(6)) and len(val) == 2
    assert data.split_indices(6, 1 / 3, seed=0) == (train, val)
    ds = data.SequenceDataset(tmp_path, frames=val)
    assert [i for _, i in ds.items] == [i for i in val if 1 <= i <= 4]
    ds2 = data.SequenceDataset(tmp_path, context=(-2, 2), stride=1)
    assert [i for _, i in ds2.items] == [2, 3]
    ds3 = data.SequenceDataset(tmp_path / "s", context=(-1, 1), stride=2)
    assert [i for _, i in ds3.items] == [2, 3]
    item = ds3[0]
    T = data.read_poses(tmp_path / "s" / "poses.txt")
    torch.testing.assert_close(item["T_ctx_from_tgt"][1], (torch.linalg.inv(T[4]) @ T[2]).float())
    assert isinstance(ds3.camera("s"), cameras.Pinhole)


def test_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing path"):
        data.SequenceDataset(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="expected sequence folders"):
        data.SequenceDataset(tmp_path)
    seq = synth.write_sequence(tmp_path / "s", "pinhole", 3, SIZE, progress=False)
    np.save(seq / "rays.npy", np.zeros((3, 5, 5), np.float32))
    with pytest.raises(ValueError, match=r"rays.npy of shape \(3, 24, 32\), got \(3, 5, 5\)"):
        data.SequenceDataset(tmp_path)
    (seq / "rays.npy").unlink()
    (seq / "poses.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="expected 12 floats per line"):
        data.SequenceDataset(tmp_path)
    with pytest.raises(ValueError, match="expected size as 'HxW'"):
        synth.parse_size("24by32")
    with pytest.raises(SystemExit):
        _script().main(["--camera", "lidar", "--out", str(tmp_path)])


def test_shorter_rerun_drops_extra_frames_and_concurrent_writers_agree(tmp_path):
    import threading

    out = tmp_path / "seq"
    synth.write_sequence(out, "pinhole", frames=4, size=SIZE, seed=3, progress=False)
    long_files = _files(out)
    synth.write_sequence(out, "pinhole", frames=2, size=SIZE, seed=3, progress=False)
    data.SequenceDataset(tmp_path, context=(-1, 1))  # raises unless poses and images agree again
    assert sorted(p.name for p in (out / "rgb").iterdir()) == ["000000.png", "000001.png"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["files"]) == set(_files(out)) - {"manifest.json"}
    assert _files(out)["rgb/000001.png"] == long_files["rgb/000001.png"]  # the first frames are kept as they were
    # two writers of the same sequence at once (e.g. two test workers): both finish, files identical
    other = tmp_path / "twice" / "seq"
    errors = []

    def write():
        try:
            synth.write_sequence(other, "pinhole", frames=3, size=SIZE, seed=3, progress=False)
        except Exception as exc:  # pragma: no cover - what the test is looking for
            errors.append(exc)

    threads = [threading.Thread(target=write) for _ in range(2)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    assert not errors
    reference = tmp_path / "once" / "seq"
    synth.write_sequence(reference, "pinhole", frames=3, size=SIZE, seed=3, progress=False)
    assert _files(other) == _files(reference)
