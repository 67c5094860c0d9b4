"""reproduce.py: table configs are valid; a tiny table run writes the schema; reruns skip/resume."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from nrs_lite import reproduce, train

ROOT = Path(__file__).resolve().parents[1]

TINY = [
    "train.steps=2",
    "train.batch_size=2",
    "data.synthetic.size=[32,64]",
    "data.synthetic.train_frames=5",
    "data.synthetic.val_frames=6",
    "schedules.window.start=5",
    "schedules.window.end=5",
    "train.progress=false",
]


@pytest.mark.parametrize("table", reproduce.TABLES)
def test_every_table_config_loads(table, tmp_path):
    spec = reproduce.load_table(table)
    assert spec["title"] and spec["columns"]
    for row in spec["rows"]:
        for fast in (False, True):
            cfg = reproduce.row_config(spec, row, fast, "synthetic", [], tmp_path / "results", tmp_path / "data")
            assert cfg["model"]["camera_mode"] in train.CAMERA_MODES
            assert cfg["data"]["synthetic"]["camera"] == table
            assert cfg["out"].endswith(f"{row['id']}-fast/run" if fast else f"{row['id']}/run")
        # the paper numbers name metrics the evaluation produces
        for key in row["paper"] or {}:
            assert key in reproduce.METRIC_NAMES, key
    # rows of a table share their data (rendered once)
    roots = {
        reproduce.row_config(spec, r, False, "synthetic", [], tmp_path, tmp_path)["data"]["root"] for r in spec["rows"]
    }
    assert len(roots) == 1
    # the cameras look around (rotation makes the ray surface observable) and the folder says so
    for r in spec["rows"]:
        syn = reproduce.row_config(spec, r, False, "synthetic", [], tmp_path, tmp_path)["data"]["synthetic"]
        assert syn["pan_deg"] > 0 and syn["nod_deg"] > 0
    assert roots.pop().endswith(f"_pan{syn['pan_deg']:g}_nod{syn['nod_deg']:g}")


# The paper (sec. 5): "all experiments used the same training hyper-parameters: Adam optimizer, with
# beta1=0.9 and beta2=0.999; batch size of 4 with learning rate of 2e-4 for 20 epochs; the previous t-1
# and subsequent t+1 images are used as temporal context; color jittering and horizontal flipping as
# data augmentation; SSIM weight of alpha=0.85; and depth smoothness weight of lambda_d=0.001".
SHARED = ("seed", "data.context", "data.stride", "data.synthetic", "augment", "train.steps", "train.batch_size",
          "train.lr", "train.betas", "train.lr_decay_at", "train.lr_decay_factor", "train.ssim_alpha",
          "train.smooth_weight")


@pytest.mark.parametrize("table", reproduce.TABLES)
def test_the_rows_of_a_table_share_the_papers_training_hyper_parameters(table, tmp_path):
    # a row-to-row ratio compares cameras, not schedules: only the camera's own settings (its mode, its
    # rays' learning rate and schedules) may differ within a table, in both profiles
    spec = reproduce.load_table(table)

    def get(cfg, dotted):
        for part in dotted.split("."):
            cfg = cfg[part]
        return cfg

    for fast in (False, True):
        cfgs = {r["id"]: reproduce.row_config(spec, r, fast, "synthetic", [], tmp_path, tmp_path) for r in spec["rows"]}
        for key in SHARED:
            values = {row: json.dumps(get(cfg, key), sort_keys=True) for row, cfg in cfgs.items()}
            assert len(set(values.values())) == 1, f"{table} (fast={fast}): {key} differs between rows: {values}"
        cfg = next(iter(cfgs.values()))  # the paper's values, in each profile
        assert (cfg["train"]["lr"], cfg["train"]["betas"], cfg["train"]["lr_decay_at"]) == (2e-4, [0.9, 0.999], None)
        assert (cfg["train"]["ssim_alpha"], cfg["train"]["smooth_weight"], cfg["data"]["context"]) == (0.85, 0.001, [-1, 1])


def test_tiny_table_writes_schema_then_skips_and_resumes(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("NRS_FAST", raising=False)  # the full profile (row folders without -fast)
    results, data = tmp_path / "results", tmp_path / "data"
    common = [
        "--table",
        "fisheye",
        "--rows",
        "pinhole_dummy",
        "nrs_dummy",
        "--results",
        str(results),
        "--data-dir",
        str(data),
        "--no-figures",
    ]
    # an interrupted row: stops after 1 of 2 steps, says so in one line, keeps its checkpoint
    assert reproduce.main(common + TINY + ["train.stop_after=1"]) == 2
    assert "rerun to resume" in capsys.readouterr().err
    assert (results / "fisheye" / "pinhole_dummy" / "run" / "checkpoint.pt").is_file()
    assert not (results / "fisheye" / "pinhole_dummy" / "metrics.json").exists()

    assert reproduce.main(common + TINY) == 0
    err = capsys.readouterr().err
    assert "pinhole_dummy: resuming" in err and "nrs_dummy: training" in err
    table = json.loads((results / "fisheye.json").read_text())
    assert set(table) >= {"rows", "config", "wall_s"}
    assert [r["row"] for r in table["rows"]] == ["Pinhole (dummy K)", "NRS RS-L (dummy template + residual)"]
    for r in table["rows"]:
        assert {
            "row",
            "camera_mode",
            "abs_rel",
            "sq_rel",
            "rmse",
            "a1",
            "snippet_ate_mean",
            "rays_mean_deg",
            "ray_cv",
            "paper",
            "steps",
            "wall_s",
        } <= set(r)
        assert r["steps"] == 2 and r["paper"]["abs_rel"] > 0
        assert "abs_rel_z" not in r  # a 190-degree fisheye has no z-depth evaluation
    assert table["rows"][0]["camera_mode"] == "pinhole_dummy"
    assert table["config"]["data"]["synthetic"]["size"] == [32, 64]
    row = json.loads((results / "fisheye" / "pinhole_dummy" / "metrics.json").read_text())
    assert row["steps"] == 2 and row["depth"]["kind"] == "range"
    assert row["software"]["torch"] == torch.__version__ and table["rows"][0]["torch"] == [torch.__version__]
    md = (results / "fisheye.md").read_text()
    assert reproduce.LABEL in md and "paper: Table 2, Pinhole" in md and "32x64" in md
    # the rows share the held-out frames, so the mean-odometry baseline is one number in the header
    mean_odom = {r["snippet_ate_mean_odometry"] for r in table["rows"]}
    assert len(mean_odom) == 1 and f'"Mean Odom." baseline) scores {reproduce._fmt(mean_odom.pop())}\n' in md
    assert f"software: torch {torch.__version__} " in md
    # the CPU kernels the row trained with (ATen's capability; oneDNN's cap when ONEDNN_MAX_CPU_ISA is set)
    assert row["software"]["cpu"] == reproduce.cpu_kernels() == table["rows"][0]["cpu"][0]
    assert f"CPU kernels: {reproduce.cpu_kernels()}; " in md
    assert "held-out `val` drive (the same street from 300 m on; one stretch of it: `bench/diagnostics/heldout_drive.py`" in md
    # the table's targets, on the rows it has: the oracle and the radial camera are not in this one
    ratio = [t for t in table["targets"] if t["metric"] == "abs_rel"]
    assert [(t["row"], t["over"]) for t in ratio] == [("nrs_dummy", "pinhole_dummy")]
    assert ratio[0]["ratio"] == pytest.approx(table["rows"][1]["abs_rel"] / table["rows"][0]["abs_rel"])
    assert ratio[0]["met"] == (ratio[0]["ratio"] <= 0.5) and ratio[0]["label"] in md and "Targets (" in md
    assert "a fast table: the targets" not in md
    assert "a fast table: the targets" in reproduce.render_markdown(dict(table, profile="fast"), figures=False)

    # second call: nothing to do
    assert reproduce.main(common + TINY) == 0
    err = capsys.readouterr().err
    assert err.count("done before, skipped") == 2 and "training" not in err
    # a changed config reruns only what changed (overrides right after --rows are overrides, not rows)
    assert reproduce.main(common[:3] + ["nrs_dummy"] + TINY[1:] + ["train.steps=3"] + common[5:]) == 0
    assert "nrs_dummy: config changed" in capsys.readouterr().err
    assert json.loads((results / "fisheye.json").read_text())["rows"][0]["steps"] == 3

    # a fast table never replaces the full one beside it: it goes to results/fast/, and says where
    full_md = (results / "fisheye.md").read_text()
    assert reproduce.main(common[:3] + ["pinhole_dummy"] + common[5:] + ["--fast"] + TINY) == 0
    captured = capsys.readouterr()
    assert "holds a full table" in captured.err and captured.out.split() == [str(results / "fast" / "fisheye.md")]
    assert json.loads((results / "fast" / "fisheye.json").read_text())["profile"] == "fast"
    assert (results / "fisheye.md").read_text() == full_md
    assert json.loads((results / "fisheye.json").read_text())["profile"] == "full"
    assert (results / "fisheye" / "pinhole_dummy-fast" / "metrics.json").is_file()


def test_bad_table_and_real_data_errors(tmp_path, capsys):
    assert reproduce.main(["--table", "fisheye", "--rows", "nope", "--results", str(tmp_path)]) == 2
    assert "--rows" in capsys.readouterr().err
    assert reproduce.main(["--table", "underwater", "--data", "real", "--results", str(tmp_path)]) == 2
    assert "real" in capsys.readouterr().err


def test_real_data_rows_use_their_own_configs(tmp_path, monkeypatch):
    """--data real: the row trains on the prepared sequences its real config names (here rendered ones)."""
    from nrs_lite import synth

    monkeypatch.delenv("NRS_FAST", raising=False)
    data = tmp_path / "prepared"
    synth.write_sequence(data / "seq_train", camera="pinhole", frames=4, size=(32, 64), progress=False)
    synth.write_sequence(data / "seq_val", camera="pinhole", frames=6, size=(32, 64), start=300.0, progress=False)
    real_cfg = tmp_path / "real_rsl.yaml"
    real_cfg.write_text(
        f"data:\n  root: {data}\n  val_sequence: seq_val\nmodel:\n  camera_mode: nrs_dummy\n"
        "train:\n  steps: 1\n  batch_size: 2\n  progress: false\n"
        "schedules:\n  window:\n    start: 5\n    end: 5\n"
    )
    configs = tmp_path / "configs"
    (configs / "mini").mkdir(parents=True)
    (configs / "mini.yaml").write_text(
        "title: mini\ncolumns: [abs_rel]\nrows:\n  - id: nrs_dummy\n    label: NRS\n    paper: null\n"
        "  - id: oracle\n    label: Oracle\n    paper: null\n"
        f"real:\n  nrs_dummy: {real_cfg}\n"
    )
    summary = reproduce.run_table(
        "mini", data="real", results=tmp_path / "results", config_dir=configs, figures=False, progress=False
    )
    assert [r["id"] for r in summary["rows"]] == ["nrs_dummy"]  # the oracle has no real data
    assert summary["label"] != reproduce.LABEL and summary["rows"][0]["steps"] == 1
    assert (tmp_path / "results" / "mini_real.md").is_file()
    assert (tmp_path / "results" / "mini" / "nrs_dummy-real" / "metrics.json").is_file()


def test_config_hash_ignores_cosmetic_and_unset_keys_only():
    cfg = train.load_config(None, {}, fast=False)
    key = reproduce._hash_config(cfg)
    unset = json.loads(json.dumps(cfg))
    unset["schedules"]["a_new_option"] = None  # a new option that defaults to null
    unset["train"]["progress"] = not cfg["train"]["progress"]
    assert reproduce._hash_config(unset) == key
    changed = json.loads(json.dumps(cfg))
    changed["train"]["lr"] = 2 * cfg["train"]["lr"]
    assert reproduce._hash_config(changed) != key
    changed = json.loads(json.dumps(cfg))
    changed["data"]["val_sequence"] = "val2"  # null -> set is a change
    assert reproduce._hash_config(changed) != key


def test_experimental_options_default_to_null_so_finished_rows_keep_their_hash():
    # options added after the tables were trained must not enter the hash of a row that leaves them
    # unset (a non-null default would retrain every finished row on the next `reproduce`)
    cfg = train.load_config(None, {}, fast=False)
    later = {"model": ("ray_grid_symmetry", "window_center", "ray_radial_knots", "ray_radial_center", "ray_radial_projection",
                       "template_center", "pose_net", "pose_rotation_scale"),
             "train": ("lr_decay_at", "lr_decay_factor", "ray_lr_decay_at", "true_rotation",
                       "true_translation"),
             "schedules": ("ray_temperature_pitches", "surface_centers_from", "mask_match_from", "radial_analytic_from")}
    for section, keys in later.items():
        for key in keys:
            assert key in cfg[section] and cfg[section][key] is None, f"{section}.{key} = {cfg[section].get(key)!r}"


def test_finished_rows_survive_a_moved_checkout_and_the_old_hash(tmp_path, capsys, monkeypatch):
    """Moving results + data (a moved checkout) keeps finished rows; a row hashed the old way (with
    the absolute data folder) is skipped too, and its hash rewritten to the new one."""
    import shutil

    monkeypatch.delenv("NRS_FAST", raising=False)

    def call(base):
        args = ["--table", "fisheye", "--rows", "pinhole_dummy", "--results", str(base / "results"),
                "--data-dir", str(base / "data"), "--no-figures"]
        assert reproduce.main(args + TINY) == 0
        return capsys.readouterr().err

    assert "pinhole_dummy: training" in call(tmp_path / "a")
    shutil.move(tmp_path / "a", tmp_path / "b")
    err = call(tmp_path / "b")
    assert "done before, skipped" in err and "training" not in err

    metrics = tmp_path / "b" / "results" / "fisheye" / "pinhole_dummy" / "metrics.json"
    row = json.loads(metrics.read_text())
    here = json.loads(json.dumps(row["config"]))  # the config as the current checkout derives it
    here["data"]["root"] = str(tmp_path / "b" / "data" / Path(here["data"]["root"]).name)
    new_key, legacy = row["config_hash"], reproduce._hash_config(here, legacy=True)
    assert legacy != new_key and reproduce._hash_config(here) == new_key
    row["config_hash"] = legacy
    metrics.write_text(json.dumps(row))
    err = call(tmp_path / "b")
    assert "done before, skipped" in err and "training" not in err
    assert json.loads(metrics.read_text())["config_hash"] == new_key
    # a hash from another version of the hash function: the row's stored config decides
    row = json.loads(metrics.read_text())
    row["config_hash"] = "0123456789abcdef"
    metrics.write_text(json.dumps(row))
    err = call(tmp_path / "b")
    assert "done before, skipped" in err and "training" not in err
    assert json.loads(metrics.read_text())["config_hash"] == new_key
    # a real change still retrains
    args = ["--table", "fisheye", "--rows", "pinhole_dummy", "--results", str(tmp_path / "b" / "results"),
            "--data-dir", str(tmp_path / "b" / "data"), "--no-figures"]
    assert reproduce.main(args + TINY + ["train.lr=1e-3"]) == 0
    assert "config changed" in capsys.readouterr().err


def test_an_override_only_the_selected_row_can_take_leaves_the_other_rows_out(tmp_path):
    # the radial row's ray kernel is a schedule dict; the other rows have none (null), so a dotted
    # override of its sub-key is theirs to refuse: they leave the table, the radial row trains
    over = ["schedules.ray_temperature_pitches.begin_fraction=0.15"]
    plan = reproduce.plan_table("fisheye", overrides=over, results=tmp_path / "r", data_dir=tmp_path / "d",
                                rows=["nrs_radial"])
    assert plan.configs["nrs_radial"]["schedules"]["ray_temperature_pitches"]["begin_fraction"] == 0.15
    assert plan.others == {}
    # the selected rows still refuse a key they do not have, with its name
    with pytest.raises(train.ConfigError, match="ray_temperature_pitches"):
        reproduce.plan_table("fisheye", overrides=over, results=tmp_path / "r", data_dir=tmp_path / "d",
                             rows=["nrs_radial", "oracle"])
    # without the override every other row is there
    plan = reproduce.plan_table("fisheye", results=tmp_path / "r", data_dir=tmp_path / "d", rows=["nrs_radial"])
    assert sorted(plan.others) == ["nrs_dummy", "oracle", "pinhole_dummy"]


def test_a_rows_own_fast_overrides_apply_to_it_alone_and_only_under_fast(tmp_path):
    # the fisheye radial row keeps its schedules at fixed steps in the full profile (fractions of
    # 2000 steps) and at the 1000-step recipe's fractions in the 400 fast steps
    spec = reproduce.load_table("fisheye")
    rows = {r["id"]: r for r in spec["rows"]}

    def lam(row, fast, over=()):
        cfg = reproduce.row_config(spec, rows[row], fast, "synthetic", list(over), tmp_path / "r", tmp_path / "d")
        return cfg["schedules"]["lambda_r"]["begin_fraction"], cfg["train"]["steps"]

    full, fast = lam("nrs_radial", False), lam("nrs_radial", True)
    assert full[0] * full[1] == fast[0] * 1000 == 250  # step 250 of 2000; 100 of 400 (the 1000-step fraction)
    assert fast[1] == spec["fast"]["train.steps"]
    assert lam("nrs_dummy", True)[0] == lam("nrs_dummy", False)[0] == 0.0  # the other rows keep theirs
    assert lam("nrs_radial", True, ["schedules.lambda_r.begin_fraction=0.2"])[0] == 0.2  # the command line wins
    bad = tmp_path / "tables"
    (bad / "fisheye").mkdir(parents=True)
    (bad / "fisheye.yaml").write_text("title: t\ncolumns: [abs_rel]\nrows:\n  - id: oracle\n    fast: 3\n")
    with pytest.raises(reproduce.ReproduceError, match="oracle's 'fast'"):
        reproduce.load_table("fisheye", config_dir=bad)


def test_pinhole_rows_ignore_the_ray_surface_settings():
    cfg = train.load_config(None, {"model.camera_mode": "pinhole_dummy"}, fast=False)
    key = reproduce._hash_config(cfg)
    other = json.loads(json.dumps(cfg))
    flip_pitch = {"surface": "template", "template": "surface"}[cfg["schedules"]["temperature"]["pitch_of"]]
    other["schedules"]["temperature"]["pitch_of"] = flip_pitch
    other["schedules"]["window"]["start"] = 21
    other["model"]["ray_residual"] = "grid"
    other["model"]["mask_candidates"] = not cfg["model"]["mask_candidates"]
    assert reproduce._hash_config(other) == key
    other["model"]["max_depth"] = 50.0  # depth range: used by every mode
    assert reproduce._hash_config(other) != key
    ray = json.loads(json.dumps(cfg))
    ray["model"]["camera_mode"] = "nrs_dummy"
    changed = json.loads(json.dumps(ray))
    changed["schedules"]["temperature"]["pitch_of"] = flip_pitch
    assert reproduce._hash_config(changed) != reproduce._hash_config(ray)
    changed = json.loads(json.dumps(ray))
    changed["model"]["mask_candidates"] = not ray["model"]["mask_candidates"]
    assert reproduce._hash_config(changed) != reproduce._hash_config(ray)


def test_jobs_train_rows_of_two_tables_in_worker_processes(tmp_path, capsys, monkeypatch):
    """--jobs 2: the rows of two tables run in two worker processes; a failed row leaves the other
    table written and its own checkpoint for a rerun; what the workers wrote is what a sequential
    call expects (the same hash: nothing is retrained)."""
    monkeypatch.delenv("NRS_FAST", raising=False)
    results, data = tmp_path / "results", tmp_path / "data"
    argv = ["--table", "all", "--rows", "pinhole_dummy", "--jobs", "2", "--results", str(results),
            "--data-dir", str(data), "--no-figures"]
    # every table has a pinhole_dummy row except the pinhole table: --rows must name rows of each table
    assert reproduce.main(argv) == 2
    assert "--rows: expected ids among" in capsys.readouterr().err
    assert not results.exists()  # the bad row list is caught before anything is trained
    assert reproduce.main(["--jobs", "0"]) == 2
    assert "--jobs: expected a number of processes >= 1, got 0" in capsys.readouterr().err

    def plan(table, extra=()):
        return reproduce.plan_table(table, overrides=TINY + list(extra), results=results, data_dir=data,
                                    rows=["pinhole_dummy"])

    failed = reproduce.run_parallel([plan("fisheye"), plan("dashcam", ["train.stop_after=1"])], 2, figures=False)
    assert len(failed) == 1 and failed[0].startswith("[dashcam] pinhole_dummy:") and "rerun to resume" in failed[0]
    assert "2 rows in 2 processes" in capsys.readouterr().err
    summary = json.loads((results / "fisheye.json").read_text())
    assert [r["id"] for r in summary["rows"]] == ["pinhole_dummy"] and summary["rows"][0]["steps"] == 2
    assert (results / "fisheye.md").is_file() and not (results / "dashcam.json").exists()
    assert (results / "dashcam" / "pinhole_dummy" / "run" / "checkpoint.pt").is_file()

    for table in ("fisheye", "dashcam"):
        reproduce.run_sequential(plan(table), figures=False, progress=False)
    err = capsys.readouterr().err
    assert "fisheye] pinhole_dummy: done before, skipped" in err and "dashcam] pinhole_dummy: resuming" in err
    assert json.loads((results / "dashcam.json").read_text())["rows"][0]["steps"] == 2


def test_aggregate_reports_mean_std_median_and_every_seed():
    def result(abs_rel, ate):
        return {"depth": {"kind": "range", "abs_rel": abs_rel}, "depth_constant": {"abs_rel": 1.0},
                "abs_rel_vs_constant": abs_rel, "pose": {"ate": ate}}

    row = reproduce.aggregate([result(0.3, 0.05), result(3.6, 0.25), result(0.6, 0.06)])
    assert row["abs_rel_seeds"] == [0.3, 3.6, 0.6]
    assert row["abs_rel"] == pytest.approx(1.5) and row["abs_rel_median"] == pytest.approx(0.6)  # one failed seed
    assert row["abs_rel_std"] == pytest.approx(float(np.std([0.3, 3.6, 0.6], ddof=1)))
    assert row["ate_median"] == pytest.approx(0.06) and row["depth_kind"] == "range"
    assert "abs_rel_median" not in reproduce.aggregate([result(0.3, 0.05)])  # one seed: the plain numbers
    # the z-depth evaluation of a forward camera becomes the `<metric>_z` columns
    z = result(0.3, 0.05)
    z["depth_z"] = {"kind": "z_depth", "abs_rel": 0.2, "a1": 0.7}
    flat = reproduce.flatten(z)
    assert flat["abs_rel_z"] == 0.2 and flat["a1_z"] == 0.7 and flat["abs_rel"] == 0.3 and "kind_z" not in flat


def test_runs_no_better_than_constant_depth_are_named():
    """A seed whose Abs Rel is at or above the constant-depth prediction's learned no depth: the table
    names it (a demo's pinhole row once trained that way and made every ratio against it look good)."""
    def result(seed, abs_rel, const):
        return {"config": {"seed": seed}, "depth": {"abs_rel": abs_rel}, "depth_constant": {"abs_rel": const},
                "abs_rel_vs_constant": abs_rel / const}

    runs = [result(0, 1.296, 1.227), result(1, 0.402, 1.227), result(2, 1.227, 1.227)]
    assert reproduce.no_depth_seeds(runs) == [[0, 1.296, 1.227], [2, 1.227, 1.227]]
    assert reproduce.no_depth_seeds(runs[1:2]) == []
    # a depth map collapsed to a constant scores the constant's Abs Rel up to rounding (the catadioptric
    # radial camera's seed 3: 0.54993 against 0.54998); the catadioptric pinhole learned some depth (0.81x)
    assert reproduce.no_depth_seeds([result(3, 0.54993, 0.54998)]) == [[3, 0.54993, 0.54998]]
    assert reproduce.no_depth_seeds([result(4, 0.446, 0.550)]) == []
    assert reproduce.no_depth_seeds([{"config": {}, "pose": {"ate": 0.1}}]) == []  # no depth evaluated


def test_seed_folder_names_round_trip():
    """The one naming of a row's later seeds (reproduce writes it, diagnostics read it back)."""
    for row, seed in (("nrs_dummy", 1), ("pinhole_dummy", 12), ("a-seed-row", 3)):
        name = reproduce.seed_folder_name(row, seed)
        assert name == f"{row}-seed{seed}"
        assert reproduce.parse_seed_folder(name) == (row, seed)
    for own in ("nrs_dummy", "oracle-fast", "nrs_dummy-seedx", "-seed2", "nrs_dummy-seed"):
        assert reproduce.parse_seed_folder(own) == (own, None)
    cfg = {"seed": 4, "out": "results/fisheye/oracle/run"}
    later = reproduce.seed_configs(cfg, 3)[1:]
    assert [reproduce.parse_seed_folder(Path(c["out"]).parent.name) for c in later] == [("oracle", 5), ("oracle", 6)]


def test_seeds_train_each_row_several_times_and_report_mean_and_spread(tmp_path, capsys, monkeypatch):
    """--seeds 2: every row twice (training seed 0 in the row's folder, seed 1 beside it), the table
    shows the mean ± sample std of the two metrics.json; --seeds 1 is the plain table again, from the
    same first-seed folder (nothing retrained)."""

    monkeypatch.delenv("NRS_FAST", raising=False)
    results, data = tmp_path / "results", tmp_path / "data"
    argv = ["--table", "fisheye", "--rows", "pinhole_dummy", "--results", str(results), "--data-dir", str(data),
            "--no-figures"] + TINY
    assert reproduce.main(argv + ["--seeds", "0"]) == 2
    assert "--seeds: expected a number of training seeds >= 1, got 0" in capsys.readouterr().err

    assert reproduce.main(argv + ["--seeds", "2", "--jobs", "2"]) == 0
    err = capsys.readouterr().err
    assert "2 rows in 2 processes" in err and "[fisheye] pinhole_dummy seed 1:" in err
    per_seed = [json.loads((results / "fisheye" / name / "metrics.json").read_text())
                for name in ("pinhole_dummy", "pinhole_dummy-seed1")]
    assert [m["config"]["seed"] for m in per_seed] == [0, 1]
    values = [m["depth"]["abs_rel"] for m in per_seed]
    assert values[0] != values[1]  # the seeds train different models
    row = json.loads((results / "fisheye.json").read_text())["rows"][0]
    assert row["seeds"] == [0, 1] and row["abs_rel_seeds"] == values
    assert row["abs_rel"] == pytest.approx(np.mean(values))
    assert row["abs_rel_std"] == pytest.approx(abs(values[0] - values[1]) / np.sqrt(2))  # ddof=1
    assert row["wall_s"] == pytest.approx(sum(m["wall_s"] for m in per_seed))
    md = (results / "fisheye.md").read_text()
    cell = f"{reproduce._fmt(row['abs_rel'])} ± {reproduce._fmt(row['abs_rel_std'])}"  # (a std < 1e-3 shows as 7.10e-04)
    assert cell in md and "2 training seeds" in md
    assert f"| 0, 1 | {values[0]:.3f} / {values[1]:.3f} |" in md  # the per-seed table
    median = md.split("Median over seeds:")[1]
    assert f"| 0, 1 | {np.median(values):.3f} |" in median
    for table_lines in (md.split("Per seed")[0], md.split("Per seed")[1].split("Median")[0], median):  # headers and separators agree
        bars = [line.count("|") for line in table_lines.splitlines() if line.startswith("|")]
        assert bars and len(set(bars)) == 1, bars
    failed = [m["config"]["seed"] for m in per_seed if m["abs_rel_vs_constant"] >= reproduce.NO_DEPTH_RATIO]  # 2 steps: may learn nothing
    assert [f[0] for f in row["no_depth_seeds"]] == failed
    assert ("Runs that learned no depth" in md) == bool(failed)
    assert all(f"(`pinhole_dummy`), seed {k}: Abs Rel" in md for k in failed)

    assert reproduce.main(argv) == 0  # one seed: the first seed's folder, skipped
    assert capsys.readouterr().err.count("done before, skipped") == 1
    row = json.loads((results / "fisheye.json").read_text())["rows"][0]
    assert row["seeds"] == [0] and row["abs_rel"] == values[0] and "abs_rel_std" not in row
    assert "±" not in (results / "fisheye.md").read_text()


def test_rows_left_out_by_rows_stay_in_the_table_when_finished(tmp_path, capsys, monkeypatch):
    """--rows trains only the rows named, but the table it writes keeps the table's other rows that are
    finished for the same seeds and config (in table order); a row not finished for them is left out,
    with a line saying so."""
    monkeypatch.delenv("NRS_FAST", raising=False)
    results, data = tmp_path / "results", tmp_path / "data"
    common = ["--table", "fisheye", "--results", str(results), "--data-dir", str(data), "--no-figures"] + TINY
    assert reproduce.main(common + ["--rows", "nrs_dummy"]) == 0
    assert reproduce.main(common + ["--rows", "pinhole_dummy"]) == 0
    err = capsys.readouterr().err
    assert "nrs_dummy: training" not in err.split("pinhole_dummy: training")[1]  # the second call trains one row
    table = json.loads((results / "fisheye.json").read_text())
    assert [r["id"] for r in table["rows"]] == ["pinhole_dummy", "nrs_dummy"]  # table order, both shown
    first = json.loads((results / "fisheye" / "nrs_dummy" / "metrics.json").read_text())
    assert table["rows"][1]["abs_rel"] == first["depth"]["abs_rel"]
    assert "oracle: left out of the table (not finished for 1 seed(s) with this config; run it with --rows oracle)" in err
    assert "NRS RS-L (dummy template + residual)" in (results / "fisheye.md").read_text()
    # two seeds for pinhole_dummy alone: nrs_dummy has only its first seed, so it is left out now
    assert reproduce.main(common + ["--rows", "pinhole_dummy", "--seeds", "2"]) == 0
    assert "nrs_dummy: left out of the table (not finished for 2 seed(s)" in capsys.readouterr().err
    assert [r["id"] for r in json.loads((results / "fisheye.json").read_text())["rows"]] == ["pinhole_dummy"]
    # another config (an override applies to every row): the finished rows do not count for it
    assert reproduce.main(common + ["--rows", "pinhole_dummy", "train.lr=0.0003"]) == 0
    assert "nrs_dummy: left out of the table" in capsys.readouterr().err
    assert [r["id"] for r in json.loads((results / "fisheye.json").read_text())["rows"]] == ["pinhole_dummy"]


def _children(pid: int) -> list[int]:
    """Worker processes of ``pid`` (multiprocessing's spawned interpreters; Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (stat.parent / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid and b"spawn_main" in cmdline:
            out.append(int(stat.parent.name))
    return out


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_sigterm_stops_the_jobs_workers_too(tmp_path):
    """`kill` of a --jobs run ends it like Ctrl-C (exit 130), and its workers with it: none trains on
    as an orphan beside the rerun."""
    import os
    import signal
    import subprocess
    import sys
    import time

    log = tmp_path / "log.txt"
    argv = [sys.executable, "-m", "nrs_lite", "reproduce", "--table", "fisheye", "--rows", "pinhole_dummy",
            "--seeds", "2", "--jobs", "2", "--results", str(tmp_path / "results"), "--data-dir",
            str(tmp_path / "data"), "--no-figures"] + TINY + ["train.steps=100000", "train.checkpoint_every=100000"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("NRS_FAST", None)
    workers = []
    with log.open("w") as out:
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    try:
        deadline = time.time() + 240
        while log.read_text().count("training pinhole_dummy") < 2:  # both workers are training
            assert proc.poll() is None and time.time() < deadline, log.read_text()[-2000:]
            time.sleep(0.5)
        workers = _children(proc.pid)
        assert len(workers) == 2, workers
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 130, log.read_text()[-2000:]
        deadline = time.time() + 30
        while any(_running(w) for w in workers) and time.time() < deadline:
            time.sleep(0.2)
        assert not [w for w in workers if _running(w)], "workers still training after the parent's exit"
        assert "interrupted (a rerun skips" in log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
        for w in workers:  # without the fix they would train on for good
            if _running(w):
                os.kill(w, signal.SIGKILL)


def test_targets_are_checked_on_the_medians_over_seeds():
    targets = [
        {"label": "ratio", "metric": "snippet_ate_mean", "rows": ["nrs", "radial", "absent"], "over": "pinhole", "at_most": 0.25},
        {"label": "cv", "metric": "ray_cv", "rows": ["nrs", "radial"], "below": 2.5},
        {"label": "no base", "metric": "abs_rel", "rows": ["nrs"], "over": "absent", "at_most": 1.0},
    ]
    rows = [  # pinhole: one failed seed (0.9) that the mean would carry and the median does not
        {"id": "pinhole", "seeds": [0, 1, 2], "snippet_ate_mean": 0.4, "snippet_ate_mean_median": 0.16,
         "snippet_ate_mean_seeds": [0.16, 0.14, 0.9]},
        {"id": "nrs", "seeds": [0, 1, 2], "snippet_ate_mean": 0.05, "snippet_ate_mean_median": 0.04,
         "ray_cv": 2.5, "ray_cv_median": 2.5, "abs_rel": 0.3},
        {"id": "radial", "seeds": [0], "snippet_ate_mean": 0.041, "ray_cv": 0.0},  # one seed: its value
    ]
    out = reproduce.check_targets(targets, rows)
    got = {(t["label"], t["row"]): t for t in out}
    assert set(got) == {("ratio", "nrs"), ("ratio", "radial"), ("cv", "nrs"), ("cv", "radial")}
    assert got["ratio", "nrs"]["ratio"] == pytest.approx(0.04 / 0.16) and got["ratio", "nrs"]["met"]
    assert got["ratio", "nrs"]["base"] == 0.16 and got["ratio", "nrs"]["base_seeds"] == 3
    assert got["ratio", "radial"]["ratio"] == pytest.approx(0.041 / 0.16) and not got["ratio", "radial"]["met"]
    assert got["ratio", "radial"]["seeds"] == 1
    # below is strict, at_most is not: a CV of exactly 2.5 % is not under 2.5 %
    assert not got["cv", "nrs"]["met"] and got["cv", "nrs"]["ratio"] is None and got["cv", "radial"]["met"]
    at_bound = reproduce.check_targets([{"label": "le", "metric": "ray_cv", "rows": ["nrs"], "at_most": 2.5}], rows)
    assert [t["met"] for t in at_bound] == [True]


def test_the_tables_targets_name_their_rows_and_bad_targets_fail_in_one_line(tmp_path):
    asked = {t: reproduce.load_table(t)["targets"] for t in reproduce.TABLES}
    assert {t["metric"] for t in asked["fisheye"]} == {"abs_rel", "rays_median_deg", "ray_cv"}
    assert [t["at_most"] for t in asked["catadioptric"] if t["metric"] == "snippet_ate_mean"] == [0.25]
    spec = (ROOT / "configs" / "tables" / "dashcam.yaml").read_text()
    (tmp_path / "dashcam").mkdir()
    for bad in ('{label: x, metric: nope, rows: [nrs_dummy], at_most: 1}',
                '{label: x, metric: ray_cv, rows: [nrs_dummy], at_most: 1, below: 2}',
                '{label: x, metric: ray_cv, rows: [oracle], at_most: 1}',
                '{label: x, metric: ray_cv, rows: [nrs_dummy], over: oracle, at_most: 1}',
                '{label: x, metric: ray_cv, rows: [nrs_dummy], at_most: "1"}'):
        text = spec.replace(spec[spec.index("targets:"):spec.index("\nfast:")], f"targets:\n  - {bad}")
        (tmp_path / "dashcam.yaml").write_text(text)
        with pytest.raises(reproduce.ReproduceError, match="expected") as err:
            reproduce.load_table("dashcam", tmp_path)
        assert "\n" not in str(err.value)


def test_cpu_kernels_name_atens_capability_and_onednns_cap(monkeypatch):
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)
    assert reproduce.cpu_kernels() == torch.backends.cpu.get_cpu_capability()
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    assert reproduce.cpu_kernels() == f"{torch.backends.cpu.get_cpu_capability()}, ONEDNN_MAX_CPU_ISA=AVX2"
