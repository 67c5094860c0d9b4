"""Reproduce the paper's tables at CPU scale on the synthetic street (or on prepared real data).

``python -m nrs_lite reproduce [--fast] [--table pinhole|fisheye|catadioptric|underwater|dashcam|all]
[--data synthetic|real] [--rows id ...] [--jobs N] [--seeds N] [key=value ...]``

Each table is ``configs/tables/<table>.yaml`` (title, the paper's numbers per row, the metrics to
show, the ``--fast`` overrides of every row, and a row's own ones) plus one plain training config per row,
``configs/tables/<table>/<row>.yaml``. For every row: generate the synthetic data on demand
(:func:`nrs_lite.synth.write_sequence`, through the trainer's ``data.synthetic``), train
(:class:`nrs_lite.train.Trainer`), evaluate the held-out drive (:func:`nrs_lite.evaluate.evaluate`).
Then write::

    results/<table>.json   {"rows": [{"row": label, "id", "camera_mode", metric: value, ...,
                                      "paper": {metric: value} | null}], "config": {...}, "wall_s": ...}
    results/<table>.md     the table, ours beside the paper's numbers, with data size, resolution,
                           steps, wall time and torch version, labelled "CPU-scale synthetic reproduction",
                           and the table's targets (``targets:``) met or not (:func:`check_targets`)
    results/<table>_rays.png, _depth.png, _trajectory.png   learned vs true rays, depth maps,
                           trajectories (the catadioptric one is the paper's OmniCam plot)

Resumable: a row whose ``results/<table>/<row>/metrics.json`` was written with the same config
is skipped; an interrupted row resumes from its checkpoint (``results/<table>/<row>/run``).
``--rows id ...`` trains only those rows; the table it writes also shows the table's other rows that
are already finished for the same seeds and config.
``--fast`` rows live in ``<row>-fast`` folders, so a fast demo never overwrites a full run.
``--jobs N`` trains N rows at once (of any of the selected tables), each in its own process with
cores/N threads, longest rows first; a table is written when its last row is done.
``--seeds N`` trains every row with N training seeds (``<row>-seed<k>`` folders beside the first)
and shows the mean ± standard deviation: single runs of these small models differ a lot between seeds.
Under ``NRS_FAST=1`` (tests, notebooks) ``--fast`` is implied.

These are *not* the paper's experiments: the paper trains a ResNet18/PackNet for 20 epochs on
KITTI, Multi-FOV and OmniCam with eight V100s; here a few hundred to a few thousand steps at
64x96 on a procedural street. The numbers show the same *comparisons* (does a learned ray
surface match a known pinhole, does it beat a pinhole model on a fisheye/catadioptric camera),
not the same values.
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import os
import platform
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
import yaml

import nrs_lite
from nrs_lite import evaluate as evaluation
from nrs_lite import metrics, train
from nrs_lite.checks import is_int, is_number

ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = ROOT / "configs" / "tables"
RESULTS_DIR = Path("results")
DATA_DIR = Path("data") / "synthetic" / "tables"
TABLES = ("pinhole", "fisheye", "catadioptric", "underwater", "dashcam")
LABEL = "CPU-scale synthetic reproduction"
# settings that do not change what a row computes (left out of the config hash)
_NOT_HASHED = ("out", "device")
_NOT_HASHED_TRAIN = ("progress", "checkpoint_every", "log_every", "stop_after", "tensorboard")
_PINHOLE_MODES = ("pinhole_known", "pinhole_dummy", "pinhole_learned")
_RAY_ONLY_MODEL_KEYS = ("ray_residual", "ray_grid_cell", "ray_grid_symmetry", "ray_radial_knots", "ray_radial_center",
                        "ray_radial_projection", "window_center", "mask_candidates")

METRIC_NAMES = {
    "abs_rel": "Abs Rel",
    "sq_rel": "Sq Rel",
    "rmse": "RMSE",
    "rmse_log": "RMSE log",
    "a1": "d<1.25",
    "abs_rel_z": "Abs Rel (z-depth)",
    "a1_z": "d<1.25 (z-depth)",
    "a2": "d<1.25^2",
    "a3": "d<1.25^3",
    "snippet_ate_mean": "ATE (5-frame)",
    "snippet_ate_std": "ATE std",
    "snippet_ate_mean_odometry": "mean-odometry ATE",
    "trajectory_ate_rmse": "traj. ATE",
    "rays_mean_deg": "ray err (deg)",
    "rays_median_deg": "ray err median (deg)",
    "rays_aligned_mean_deg": "ray err aligned",
    "ray_cv": "ray CV (%)",
    "abs_rel_constant": "const. Abs Rel",
}


class ReproduceError(ValueError):
    """A table or row that cannot run; the message is one line."""


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------------------------
def load_table(table: str, config_dir=CONFIG_DIR) -> dict:
    """``configs/tables/<table>.yaml`` with its rows resolved to their config files."""
    config_dir = Path(config_dir)
    path = config_dir / f"{table}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in config_dir.glob("*.yaml"))
        raise ReproduceError(f"table: expected one of {known} (configs in {config_dir}), got {table!r}")
    with open(path) as f:
        spec = yaml.safe_load(f) or {}
    rows = spec.get("rows")
    if not isinstance(rows, list) or not rows:
        raise ReproduceError(f"{path}: expected a non-empty list 'rows', got {rows!r}")
    for row in rows:
        if not isinstance(row, dict) or "id" not in row:
            raise ReproduceError(f"{path}: expected rows with an 'id', got {row!r}")
        if not isinstance(row.get("fast") or {}, dict):
            raise ReproduceError(f"{path}: expected row {row['id']}'s 'fast' to map dotted keys to values, got {row['fast']!r}")
        row.setdefault("label", row["id"])
        row.setdefault("paper", None)
        row["config"] = config_dir / table / f"{row['id']}.yaml"
    spec["targets"] = _check_target_specs(spec.get("targets"), [r["id"] for r in rows], path)
    spec["name"] = table
    spec["path"] = path
    return spec


def _check_target_specs(targets, row_ids: list, path) -> list:
    """The table's ``targets:`` (see :func:`check_targets`), each checked: a one-line error for a bad one."""
    if targets is None:
        return []
    if not isinstance(targets, list):
        raise ReproduceError(f"{path}: expected 'targets' to be a list, got {targets!r}")
    for t in targets:
        bounds = [k for k in ("at_most", "below") if k in (t if isinstance(t, dict) else {})]
        if (not isinstance(t, dict) or not isinstance(t.get("label"), str) or t.get("metric") not in METRIC_NAMES
                or len(bounds) != 1 or not is_number(t[bounds[0]])):
            raise ReproduceError(f"{path}: expected each target to have a 'label', a 'metric' among {sorted(METRIC_NAMES)} "
                                 f"and one number 'at_most' or 'below', got {t!r}")
        listed = list(t.get("rows") or []) + ([t["over"]] if t.get("over") is not None else [])
        if not t.get("rows") or any(r not in row_ids for r in listed):
            raise ReproduceError(f"{path}: expected target {t['label']!r} to name 'rows' (and 'over') among {row_ids}, "
                                 f"got rows {t.get('rows')!r}, over {t.get('over')!r}")
    return targets


def data_folder(spec: dict, data_dir=DATA_DIR) -> Path:
    """The data folder of a ``data.synthetic`` spec: shared by every row that renders the same data."""
    h, w = (int(x) for x in spec.get("size", (64, 96)))
    name = (
        f"{spec.get('camera', 'fisheye')}_{h}x{w}_t{int(spec.get('train_frames', 80))}"
        f"_v{int(spec.get('val_frames', 24))}_s{int(spec.get('seed', 0))}"
    )
    if "val_start" in spec:
        name += f"_vs{float(spec['val_start']):g}"
    for key, tag in (("pan_deg", "pan"), ("nod_deg", "nod")):
        if float(spec.get(key, 0.0)):
            name += f"_{tag}{float(spec[key]):g}"
    drives = spec.get("train_drives", 1)
    if is_int(drives) and drives != 1:  # (a bad value is the trainer's one-line error)
        name += f"_d{drives}"
    return Path(data_dir) / name


def _drop_unset(obj):
    """``obj`` without the dict entries whose value is None (unset options), recursively."""
    if isinstance(obj, dict):
        return {k: _drop_unset(v) for k, v in obj.items() if v is not None}
    return obj


def _hash_config(cfg: dict, legacy: bool = False) -> str:
    """Hash of what a row's result depends on. Cosmetic keys (``_NOT_HASHED``...) and unset (null)
    options are left out, so a new option that defaults to null does not invalidate finished rows.
    Synthetic data is named by its folder alone (what is rendered there is ``data.synthetic``, which
    is hashed), so moving the checkout or ``--data-dir`` keeps finished rows; pinhole rows leave out
    the ray surface's settings they never use. ``legacy=True`` is the hash before 2026-12-15 (the
    absolute folder, every key); ``run_row`` also accepts a finished row whose stored config hashes
    to the current key, and rewrites its hash."""
    cfg = _drop_unset(copy.deepcopy(cfg))
    data = cfg.get("data") or {}
    if not legacy and data.get("synthetic") and data.get("root"):
        data["root"] = Path(data["root"]).name
    if not legacy and (cfg.get("model") or {}).get("camera_mode") in _PINHOLE_MODES:
        # an analytic pinhole row never uses the ray surface's settings (softmax, windows, residual)
        cfg.pop("schedules", None)
        for key in _RAY_ONLY_MODEL_KEYS:
            cfg["model"].pop(key, None)
    for key in _NOT_HASHED:
        cfg.pop(key, None)
    for key in _NOT_HASHED_TRAIN:
        cfg.get("train", {}).pop(key, None)
    cfg.pop("fast", None)
    text = json.dumps(cfg, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def row_config(table: dict, row: dict, fast: bool, data: str, overrides, results: Path, data_dir: Path) -> dict:
    """The merged training config of one row, with ``out`` and ``data.root`` set for this run."""
    if data == "real":
        real = table.get("real") or {}
        if row["id"] not in real:
            raise ReproduceError(
                f"--data real: table {table['name']} has no real-data config for row {row['id']} "
                f"(see 'real:' in {table['path']})"
            )
        source = ROOT / real[row["id"]]
        if not source.is_file():
            raise ReproduceError(f"--data real: expected the config {source}, got nothing there")
    else:
        source = row["config"]
        if not source.is_file():
            raise ReproduceError(f"table {table['name']}: expected the row config {source}, got nothing there")
    pairs = []
    if fast:  # the table's, then the row's own (real data has no data.synthetic to shrink)
        for section in (table.get("fast"), row.get("fast")):
            pairs += [(k, v) for k, v in (section or {}).items() if data != "real" or not k.startswith("data.")]
    pairs += train.parse_overrides(overrides) if not isinstance(overrides, dict) else list(overrides.items())
    cfg = train.load_config(source, dict(pairs), fast=False)
    suffix = ("-fast" if fast else "") + ("-real" if data == "real" else "")
    cfg["out"] = str(Path(results) / table["name"] / f"{row['id']}{suffix}" / "run")
    if data == "real":
        root = Path(cfg["data"]["root"])
        if not root.is_dir():
            raise ReproduceError(
                f"--data real: expected prepared sequences in {root} (the data_scripts command is at the top of {source}), "
                "got nothing there"
            )
    else:
        spec = cfg["data"].get("synthetic")
        if not spec:
            raise ReproduceError(f"{source}: expected data.synthetic (the street to render), got {spec!r}")
        cfg["data"]["root"] = str(data_folder(spec, data_dir))
    if not cfg["data"].get("val_sequence"):
        raise ReproduceError(f"{source}: expected data.val_sequence (the held-out sequence to evaluate), got none")
    return cfg


# ----------------------------------------------------------------------------------------------
# running
# ----------------------------------------------------------------------------------------------
def _read_json(path: Path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _accepted_hashes(cfg: dict, done: dict | None) -> set:
    """The config hashes under which a finished run counts as this config's."""
    key = _hash_config(cfg)
    same = {key, _hash_config(cfg, legacy=True)}  # rows finished before the hash named folders alone
    if done is not None and isinstance(done.get("config"), dict) and _hash_config(done["config"]) == key:
        same.add(done.get("config_hash"))  # the finished row's own config, hashed the current way, agrees
    return same


def finished_run(cfg: dict) -> dict | None:
    """The metrics.json of a run of exactly this config when it is finished, else None (nothing runs)."""
    row_dir = Path(cfg["out"]).parent
    done = _read_json(row_dir / "metrics.json")
    if done is None or done.get("config_hash") not in _accepted_hashes(cfg, done):
        return None
    key = _hash_config(cfg)
    if done["config_hash"] != key:  # migrate: from now on the row survives a moved checkout
        done["config_hash"] = key
        evaluation.write_json(row_dir / "metrics.json", done)
    return done


def run_row(table: dict, row: dict, cfg: dict, progress: bool = True) -> dict:
    """Train (or resume) and evaluate one row; skip it when its metrics are already there."""
    run_dir = Path(cfg["out"])
    tag = row.get("tag", row["id"])  # "nrs_dummy", or "nrs_dummy seed 1" for a row's later seeds
    row_dir = run_dir.parent
    key = _hash_config(cfg)
    done = finished_run(cfg)
    if done is not None:
        _log(f"[{table['name']}] {tag}: done before, skipped ({row_dir / 'metrics.json'})")
        done["skipped"] = True
        return done
    same = _accepted_hashes(cfg, None)  # a metrics.json whose own config agrees was finished_run's
    if (
        run_dir.exists()
        and (run_dir / "config_hash").is_file()
        and (run_dir / "config_hash").read_text().strip() not in same
    ):
        _log(f"[{table['name']}] {tag}: config changed, training from scratch")
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config_hash").write_text(key + "\n")
    checkpoint = run_dir / train.CHECKPOINT
    resume = checkpoint.is_file()
    cfg = copy.deepcopy(cfg)
    cfg["train"]["progress"] = bool(progress) and cfg["train"].get("progress", True)
    wall_file = run_dir / "train_wall_s"
    wall_before = float(wall_file.read_text()) if wall_file.is_file() else 0.0

    _log(
        f"[{table['name']}] {tag}: {'resuming' if resume else 'training'} {cfg['model']['camera_mode']} "
        f"for {cfg['train']['steps']} steps -> {run_dir}"
    )
    t0 = time.perf_counter()
    trainer = train.Trainer(cfg, resume=resume)  # renders (or completes) synthetic data first
    t_data = time.perf_counter() - t0  # rendering the data the first time, model set-up
    try:
        trainer.train()
    except train.TrainingCollapsed as exc:
        raise ReproduceError(f"[{table['name']}] {tag}: {exc}") from None
    train_wall = wall_before + time.perf_counter() - t0
    wall_file.write_text(f"{train_wall:.3f}\n")
    if trainer.step < int(cfg["train"]["steps"]):
        raise ReproduceError(
            f"[{table['name']}] {tag}: training stopped at step {trainer.step} "
            f"of {cfg['train']['steps']} (train.stop_after?); rerun to resume"
        )
    losses = [r["loss"] for r in trainer.history]
    del trainer

    t1 = time.perf_counter()
    val = Path(cfg["data"]["root"]) / cfg["data"]["val_sequence"]
    # evaluate.json is evaluate's own output; rays.npy, samples.npz, trajectory.npz go beside it
    result = evaluation.evaluate(checkpoint, val, out=row_dir / "evaluate.json", progress=progress)
    eval_wall = time.perf_counter() - t1
    result.update(
        {
            "row": row["label"],
            "id": row["id"],
            "camera_mode": cfg["model"]["camera_mode"],
            "steps": int(cfg["train"]["steps"]),
            "batch_size": int(cfg["train"]["batch_size"]),
            "train_wall_s": train_wall,
            "eval_wall_s": eval_wall,
            "wall_s": train_wall + eval_wall,
            "setup_wall_s": t_data,
            "final_loss": float(np.mean(losses[-10:])) if losses else None,
            "config_hash": key,
            "config": cfg,
            "software": software_versions(),
        }
    )
    evaluation.write_json(row_dir / "metrics.json", result)
    return result


def software_versions() -> dict:
    """The versions a row's numbers depend on: one seed trains bit for bit the same only with the same
    torch and CPU kernels (:func:`cpu_kernels`); on another the run goes another way, by as much as another seed."""
    return {"torch": torch.__version__, "python": platform.python_version(), "nrs_lite": nrs_lite.__version__,
            "cpu": cpu_kernels()}


def cpu_kernels() -> str:
    """The CPU instruction set torch's kernels use: ATen's capability (``AVX512``, ``AVX2``, ...), and the cap
    ``ONEDNN_MAX_CPU_ISA`` puts on oneDNN's convolutions when set. On an AVX-512 CPU oneDNN's AVX-512
    convolutions train other numbers than its AVX2 ones; ``ONEDNN_MAX_CPU_ISA=AVX2`` there trains what an AVX2
    machine trains (README, "Two numerical paths")."""
    isa = os.environ.get("ONEDNN_MAX_CPU_ISA")
    cap = torch.backends.cpu.get_cpu_capability()
    return f"{cap}, ONEDNN_MAX_CPU_ISA={isa}" if isa else cap


def flatten(result: dict) -> dict:
    """A row's metrics.json -> one flat dict of numbers for the table."""
    out = {}
    for k, v in (result.get("depth") or {}).items():
        if k != "kind":
            out[k] = v
    if result.get("depth"):
        out["depth_kind"] = result["depth"].get("kind")
        out["abs_rel_constant"] = result["depth_constant"]["abs_rel"]
        out["abs_rel_vs_constant"] = result["abs_rel_vs_constant"]
    for k, v in (result.get("depth_z") or {}).items():  # the same frames in z-depth (forward cameras)
        if k != "kind":
            out[f"{k}_z"] = v
    for k, v in (result.get("pose") or {}).items():
        out[k] = v
    for group in ("rays", "rays_aligned"):
        for k, v in (result.get(group) or {}).items():
            out[f"{group}_{k}"] = v
    if "ray_cv" in result:
        out["ray_cv"] = result["ray_cv"]
    return out


class Plan(NamedTuple):
    """One table ready to run: its spec, the selected rows, each row's full config (its first
    seed's), how it runs, and how many training seeds each row gets."""

    table: dict
    rows: list
    configs: dict
    fast: bool
    data: str
    results: Path
    seeds: int = 1
    others: dict | None = None  # configs of the table's rows that --rows left out (shown when finished)

    def runs(self):
        """(row, config) of every training run: each row once per seed (see :func:`seed_configs`);
        a row's later seeds carry a ``tag`` ("nrs_dummy seed 1") for the log."""
        for r in self.rows:
            for k, cfg in enumerate(seed_configs(self.configs[r["id"]], self.seeds)):
                yield (r if k == 0 else {**r, "tag": f"{r['id']} seed {cfg['seed']}"}), cfg


SEED_SEP = "-seed"  # a row's later training seeds train in <row>-seed<k>, beside its own folder


def seed_folder_name(row: str, seed: int) -> str:
    """The folder name of training seed ``seed`` of row folder ``row`` (``<row>-seed<k>``)."""
    return f"{row}{SEED_SEP}{int(seed)}"


def parse_seed_folder(name: str) -> tuple[str, int | None]:
    """(row, seed) of a row folder's name: ``nrs_dummy-seed2`` -> ("nrs_dummy", 2), the row's own
    folder ``nrs_dummy`` -> ("nrs_dummy", None) (its seed is its config's); the inverse of
    :func:`seed_folder_name`."""
    row, sep, seed = name.rpartition(SEED_SEP)
    return (row, int(seed)) if sep and row and seed.isdigit() else (name, None)


def seed_configs(cfg: dict, n: int) -> list[dict]:
    """``n`` training seeds of one row: its own config (``seed`` s, usually 0), then s+1, ... in the
    folders ``<row>-seed<s+k>`` beside it. Only the training seed changes (initialisation, batch
    order, augmentation), not the rendered data (``data.synthetic.seed``); the first seed is the
    plain row, so finished single-seed results count as its first seed."""
    base, run = int(cfg.get("seed", 0)), Path(cfg["out"])
    out = [cfg]
    for s in range(base + 1, base + int(n)):
        c = copy.deepcopy(cfg)
        c["seed"] = s
        c["out"] = str(run.parent.with_name(seed_folder_name(run.parent.name, s)) / run.name)
        out.append(c)
    return out


def aggregate(results: list[dict]) -> dict:
    """The table entry's numbers of one row from its seeds' metrics.json: with one seed its flat
    metrics (:func:`flatten`); with several, each number's mean over the seeds, plus ``<name>_std``
    (the sample standard deviation, ddof=1), ``<name>_median`` (robust to one failed seed) and
    ``<name>_seeds`` (the values, in seed order)."""
    flats = [flatten(r) for r in results]
    if len(flats) == 1:
        return flats[0]
    out = {}
    for key in flats[0]:
        values = [f.get(key) for f in flats]
        if all(is_number(v) for v in values):
            out[key] = float(np.mean(values))
            out[f"{key}_std"] = float(np.std(values, ddof=1))
            out[f"{key}_median"] = float(np.median(values))
            out[f"{key}_seeds"] = [float(v) for v in values]
        else:
            out[key] = values[0]
    return out


# a run whose Abs Rel is within 1 % of the median-scaled constant depth's learned no depth: a depth map
# that collapsed to a constant scores the constant's Abs Rel up to rounding (0.9999x in a failed
# catadioptric seed), while a poor depth that was learned, the catadioptric pinhole's, is at 0.81x
NO_DEPTH_RATIO = 0.99


def no_depth_seeds(results: list[dict]) -> list[list]:
    """[seed, Abs Rel, constant depth's Abs Rel] of each seed whose depth is no better than a
    median-scaled constant (``abs_rel_vs_constant >= NO_DEPTH_RATIO``): a run that learned no depth
    (e.g. depth run to max_depth, or a constant map, docs/learning_the_ray_surface.md), which a table
    must not pass off as a baseline."""
    return [[int(r["config"].get("seed", 0)), r["depth"]["abs_rel"], r["depth_constant"]["abs_rel"]]
            for r in results
            if r.get("abs_rel_vs_constant") is not None and r["abs_rel_vs_constant"] >= NO_DEPTH_RATIO]


def check_targets(targets: list, rows: list[dict]) -> list[dict]:
    """Where a table's targets stand (README, "Reproduced tables: where the targets stand").

    A target (``targets:`` of ``configs/tables/<table>.yaml``) names a ``metric``, the ``rows`` it is
    about, optionally a row it is a ratio ``over``, and a bound: ``at_most`` (value <= bound) or
    ``below`` (value < bound). It is checked on the medians over seeds (``<metric>_median``, or the
    value of a single seed): the summary a failed seed does not move. One entry per target and row
    present in ``rows`` (the table entries of :func:`write_table`) with the metric: ``label``, ``row``,
    ``metric``, ``value`` (the row's median), ``over`` and ``base`` (that row's median; None without
    one), ``ratio`` (value / base, or None), ``bound``, ``kind`` (``at_most`` / ``below``), ``met``
    and ``seeds`` (of the row; of the base row, ``base_seeds``). A target whose row or base row is
    not in the table, or lacks the metric (or whose base is 0), gives no entry: it is never "met" by default.
    """
    by_id = {r["id"]: r for r in rows}

    def median(row, metric):
        v = row.get(f"{metric}_median", row.get(metric))
        return float(v) if is_number(v) else None

    out = []
    for t in targets:
        kind = "at_most" if "at_most" in t else "below"
        bound, over = float(t[kind]), t.get("over")
        base_row = by_id.get(over) if over is not None else None
        base = median(base_row, t["metric"]) if base_row is not None else None
        if over is not None and (base is None or base == 0):
            continue
        for rid in t["rows"]:
            if rid not in by_id or (value := median(by_id[rid], t["metric"])) is None:
                continue
            ratio = value / base if over is not None else None
            x = value if ratio is None else ratio
            out.append({"label": t["label"], "row": rid, "metric": t["metric"], "value": value, "over": over,
                        "base": base, "ratio": ratio, "bound": bound, "kind": kind,
                        "met": bool(x <= bound if kind == "at_most" else x < bound),
                        "seeds": len(by_id[rid].get("seeds") or [0]),
                        "base_seeds": len(base_row.get("seeds") or [0]) if base_row is not None else None})
    return out


def plan_table(
    table_name: str,
    fast: bool = False,
    data: str = "synthetic",
    overrides=None,
    results=RESULTS_DIR,
    config_dir=CONFIG_DIR,
    data_dir=DATA_DIR,
    rows=None,
    seeds: int = 1,
) -> Plan:
    """The table spec, its selected rows and each row's full training config (nothing is run);
    ``seeds``: training seeds per row (the table shows their mean and standard deviation)."""
    if int(seeds) < 1:
        raise ReproduceError(f"--seeds: expected a number of training seeds >= 1, got {seeds}")
    results, data_dir = Path(results).resolve(), Path(data_dir).resolve()  # absolute paths in the json
    table = load_table(table_name, config_dir)
    selected = [r for r in table["rows"] if rows is None or r["id"] in rows]
    if data == "real":  # rows without real data (e.g. the synthetic oracle) are left out
        real = table.get("real") or {}
        left_out = [r["id"] for r in selected if r["id"] not in real]
        if left_out:
            _log(f"[{table_name}] --data real: rows without a real-data config left out: {', '.join(left_out)}")
        selected = [r for r in selected if r["id"] in real]
        if not selected:
            raise ReproduceError(
                f"--data real: table {table_name} has no real-data rows (see 'real:' in {table['path']})"
            )
    if rows is not None and len([r for r in table["rows"] if r["id"] in rows]) != len(set(rows)):
        known = [r["id"] for r in table["rows"]]
        raise ReproduceError(f"--rows: expected ids among {known}, got {list(rows)}")
    configs = {r["id"]: row_config(table, r, fast, data, overrides or [], results, data_dir) for r in selected}
    # the other rows (of the same data): not trained, but written into the table when already finished
    others = {}
    for r in table["rows"]:
        if r["id"] in configs or (data == "real" and r["id"] not in (table.get("real") or {})):
            continue
        try:
            others[r["id"]] = row_config(table, r, fast, data, overrides or [], results, data_dir)
        except train.ConfigError:  # an override of a key only the selected rows have (a schedule dict of
            continue               # theirs): no run of this row can have that config, so none is shown
    return Plan(table, selected, configs, fast, data, results, int(seeds), others)


def write_table(plan: Plan, row_results: dict, figures: bool = True, wall_s_this_call: float | None = None) -> dict:
    """Write results/<table>.{json,md} (and the figures) from the finished rows' metrics
    (``row_results``: row id -> the list of its seeds' metrics, in seed order). Rows that ``--rows``
    left out are written too, in table order, when every one of their seeds is finished with the
    same config (a row given more seeds alone keeps the rest of its table)."""
    table, fast, data, results = plan.table, plan.fast, plan.data, plan.results
    table_name = table["name"]
    configs, selected, results_of = dict(plan.configs), [], dict(row_results)
    for r in table["rows"]:
        if r["id"] in plan.configs:
            selected.append(r)
        elif r["id"] in (plan.others or {}):
            runs = [finished_run(c) for c in seed_configs(plan.others[r["id"]], plan.seeds)]
            if any(x is None for x in runs):
                _log(f"[{table_name}] {r['id']}: left out of the table (not finished for {plan.seeds} seed(s) "
                     f"with this config; run it with --rows {r['id']})")
                continue
            selected.append(r)
            configs[r["id"]], results_of[r["id"]] = plan.others[r["id"]], runs
    out_rows = []
    for r in selected:
        runs = results_of[r["id"]]  # one metrics dict per seed, in seed order
        res = runs[0]
        entry = {"row": r["label"], "id": r["id"], "camera_mode": res["camera_mode"]}
        entry.update(aggregate(runs))
        entry.update(
            {
                "seeds": [int(x["config"].get("seed", 0)) for x in runs],
                "steps": res["steps"],
                "batch_size": res["batch_size"],
                "wall_s": float(sum(x["wall_s"] for x in runs)),
                "paper": r.get("paper"),
                "paper_row": r.get("paper_row"),
                # the process that evaluated each seed (and trained it, unless it found the training finished)
                **{k: sorted({(x.get("software") or {}).get(k, "unrecorded") for x in runs}) for k in ("torch", "cpu")},
            }
        )
        entry["no_depth_seeds"] = no_depth_seeds(runs)
        for seed, a, c in entry["no_depth_seeds"]:
            _log(f"[{table_name}] {r['id']} seed {seed}: Abs Rel {a:.3f} is no better than constant depth's "
                 f"{c:.3f}: that run did not learn depth")
        out_rows.append(entry)

    first = configs[selected[0]["id"]]
    meta = _data_meta(first)
    stem = table_stem(table_name, data)
    where = table_dir(results, stem, fast)  # results/, or results/fast/ beside a full table
    summary = {
        "table": table_name,
        "title": table.get("title"),
        "label": LABEL if data == "synthetic" else "CPU-scale reproduction on prepared real data",
        "profile": "fast" if fast else "full",
        "data": data,
        "paper_source": table.get("paper_source"),
        "columns": table.get("columns"),
        "rows": out_rows,
        "targets": check_targets(table.get("targets") or [], out_rows),
        "config": {"data": first["data"], "data_meta": meta, "rows": {k: v for k, v in configs.items()}},
        "wall_s": float(sum(r["wall_s"] for r in out_rows)),
        "wall_s_this_call": wall_s_this_call,
        "results_dir": str(where),  # where this json and its figures are
    }
    if where != results:
        _log(f"[{table_name}] {results / (stem + '.json')} holds a full table: this fast one goes to {where}/")
    where.mkdir(parents=True, exist_ok=True)
    if figures:
        summary["figures"] = make_figures(stem, selected, configs, where)
    evaluation.write_json(where / f"{stem}.json", summary)
    md = render_markdown(summary)
    tmp = where / f"{stem}.md.tmp"
    tmp.write_text(md)
    os.replace(tmp, where / f"{stem}.md")
    _log(f"[{table_name}] wrote {where / (stem + '.md')} and .json")
    return summary


def table_stem(table_name: str, data: str = "synthetic") -> str:
    """The file name of a table without its suffix: ``fisheye``, or ``fisheye_real`` for --data real."""
    return table_name + ("_real" if data == "real" else "")


def table_dir(results: Path, stem: str, fast: bool) -> Path:
    """Where a table's md/json/figures go: ``results/``, except that a fast table never replaces a
    full one -- where ``results/<stem>.json`` holds a full-profile table, a fast one goes to
    ``results/fast/`` (same names). Decided from what is on disk, so it names the file before and
    after the table is written."""
    results = Path(results)
    if fast and (_read_json(results / f"{stem}.json") or {}).get("profile") == "full":
        return results / "fast"
    return results


def run_table(table_name: str, figures: bool = True, progress: bool = True, **plan_args) -> dict:
    """Run (or resume) every row of one table, one after the other; write results/<table>.{json,md}
    and figures. ``plan_args``: those of :func:`plan_table` (fast, data, overrides, results, ...)."""
    return run_sequential(plan_table(table_name, **plan_args), figures, progress)


def run_sequential(plan: Plan, figures: bool = True, progress: bool = True) -> dict:
    """The rows of one planned table one after the other (progress bars on), then the table."""
    t0 = time.perf_counter()
    row_results = {r["id"]: [] for r in plan.rows}
    for r, cfg in plan.runs():
        row_results[r["id"]].append(run_row(plan.table, r, cfg, progress=progress))
    return write_table(plan, row_results, figures, time.perf_counter() - t0)


def _row_cost(cfg: dict) -> float:
    """A rough relative cost of training a row, to start the longest rows first under --jobs:
    the steps, counted twice for a ray-surface row (softmax projection), once for an analytic camera."""
    mode = cfg["model"]["camera_mode"]
    return float(cfg["train"]["steps"]) * (1.0 if mode in _PINHOLE_MODES or mode == "oracle" else 2.0)


def _worker_init(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)


def _row_job(job):
    """One ``--jobs`` task in a worker process: (table name, row, seed, metrics or None, error or None)."""
    table, row, cfg = job
    try:
        return table["name"], row, cfg["seed"], run_row(table, row, cfg, progress=False), None
    except Exception as exc:  # one failed row does not stop the others; its message goes back
        return table["name"], row, cfg["seed"], None, (str(exc).splitlines() or [type(exc).__name__])[0]


def run_parallel(plans: list[Plan], jobs: int, figures: bool = True) -> list[str]:
    """``--jobs N``: the rows of all planned tables in N worker processes (longest first), each with
    cores // N torch threads and a fresh process per row; a table is written as soon as its last
    row is done. On a small CPU two one-thread rows at a time finish sooner than one two-thread row
    after the other (small images, batch 4: one training step does not keep two threads busy).
    Ctrl-C stops every worker at once (checkpoints are written atomically, so a rerun resumes).
    Returns the failed rows' one-line messages."""
    import multiprocessing

    threads = max(1, (os.cpu_count() or 1) // jobs)
    by_name = {plan.table["name"]: plan for plan in plans}
    work = [(plan.table, r, cfg) for plan in plans for r, cfg in plan.runs()]
    work.sort(key=lambda w: -_row_cost(w[2]))  # stable: table order among equal costs
    pending = {name: {(r["id"], cfg["seed"]) for r, cfg in plan.runs()} for name, plan in by_name.items()}
    done = {name: {} for name in by_name}
    failed, t0 = [], time.perf_counter()
    workers = max(1, min(jobs, len(work)))  # as many at once as there are rows, at most --jobs
    rows, procs = f"{len(work)} row" + "s" * (len(work) != 1), f"{workers} process" + "es" * (workers != 1)
    _log(f"reproduce: {rows} in {procs} of {threads} thread{'s' * (threads != 1)} each")
    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter per worker: no forked torch state
    pool = ctx.Pool(workers, initializer=_worker_init, initargs=(threads,), maxtasksperchild=1)
    try:
        for n, (name, row, seed, res, error) in enumerate(pool.imap_unordered(_row_job, work), 1):
            tag = row.get("tag", row["id"])
            if error is not None:
                prefix = f"[{name}] {tag}"  # run_row's own errors name the row already
                failed.append(error if error.startswith(prefix) else f"{prefix}: {error}")
                _log(f"({n}/{len(work)}) {failed[-1]}")
                continue
            done[name][(row["id"], seed)] = res
            pending[name].discard((row["id"], seed))
            how = "done before" if res.get("skipped") else f"{res['wall_s'] / 60:.1f} min"
            _log(f"({n}/{len(work)}) [{name}] {tag}: {how}; {(time.perf_counter() - t0) / 60:.1f} min so far")
            if not pending[name]:
                row_results = {r["id"]: [] for r in by_name[name].rows}
                for r, cfg in by_name[name].runs():  # in seed order
                    row_results[r["id"]].append(done[name][(r["id"], cfg["seed"])])
                write_table(by_name[name], row_results, figures, time.perf_counter() - t0)
        pool.close()
    finally:
        pool.terminate()  # after close(): the idle workers; after Ctrl-C: every worker, mid-row
        pool.join()
    return failed


def _data_meta(cfg: dict) -> dict:
    root = Path(cfg["data"]["root"])
    out = {"root": str(root)}
    for seq in sorted(root.glob("*/meta.json")):
        m = _read_json(seq) or {}
        n = len(list((seq.parent / "rgb").glob("*.png")))
        out[seq.parent.name] = {
            "frames": n,
            "height": m.get("height"),
            "width": m.get("width"),
            "camera": (m.get("camera") or {}).get("model"),
            "source": m.get("source"),
        }
    return out


# ----------------------------------------------------------------------------------------------
# reporting
# ----------------------------------------------------------------------------------------------
def _fmt(v) -> str:
    if v is None:
        return "-"
    if is_int(v):
        return str(v)
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"
    return str(v)


def _md_row(cells) -> str:
    """One markdown table line."""
    return "| " + " | ".join(cells) + " |"


def _md_table(head: list, body: list) -> list[str]:
    """A markdown table's lines: the header, its separator and one line per list of cells."""
    return [_md_row(head), "|" + "---|" * len(head)] + [_md_row(cells) for cells in body]


def _cell(row: dict, key: str) -> str:
    """A table cell: the value, or "mean ± std" for a row trained with several seeds."""
    std = row.get(f"{key}_std")
    return _fmt(row.get(key)) + (f" ± {_fmt(std)}" if std is not None else "")


def render_markdown(summary: dict, figures: bool = True) -> str:
    """results/<table>.md: ours beside the paper's numbers, with the experiment's scale."""
    cols = summary.get("columns") or ["abs_rel", "sq_rel", "rmse", "a1"]
    rows = summary["rows"]
    dm = summary["config"].get("data_meta", {})
    syn = summary["config"]["data"].get("synthetic") or {}

    def recorded(key: str) -> list:  # the rows' software versions (torch, cpu), each once
        return sorted({v for r in rows for v in r.get(key) or ["unrecorded"]})

    lines = [
        f"# {summary.get('title') or summary['table']}",
        "",
        f"**{summary['label']}** ({summary['profile']} profile). These are not the paper's experiments: "
        "a small ResNet18 NRS trained for minutes on a CPU, at low resolution, on a procedural street "
        "rendered through the same kind of camera. Compare the *ordering* of the rows with the paper's, "
        "not the values.",
        "",
    ]
    seqs = {k: v for k, v in dm.items() if isinstance(v, dict)}
    data_line = ", ".join(f"{name}: {v['frames']} frames" for name, v in seqs.items())
    size = next(iter(seqs.values()), {})
    steps = sorted({r["steps"] for r in rows})
    kind = rows[0].get("depth_kind") if rows else ""
    lines += [
        f"- data: {summary['data']} {syn.get('camera', '')} ({data_line}); training on the other sequences, "
        f"evaluation on the held-out `{summary['config']['data'].get('val_sequence')}` drive"
        + (f" (the same street from {float(syn.get('val_start', 300.0)):g} m on; one stretch of it: "
           "`bench/diagnostics/heldout_drive.py` evaluates the same checkpoints on a drive ten times as long)"
           if syn else ""),
        f"- resolution: {size.get('height')}x{size.get('width')}; steps: {', '.join(map(str, steps))} "
        f"(batch {rows[0].get('batch_size', '') if rows else ''}); wall time: {summary['wall_s'] / 60:.1f} min "
        "(training + evaluation, all rows)",
        f"- paper: {summary.get('paper_source')}",
        f"- software: torch {', '.join(recorded('torch'))} (CPU kernels: {'; '.join(recorded('cpu'))}; "
        "one seed repeats bit for bit only on the same torch and kernels)",
        f"- depth: per-image median scaling, up to 80 m, evaluated as `{kind}`"
        + (" (range along the ray)" if kind == "range" else "")
        + "; `const. Abs Rel` is a median-scaled constant-depth prediction on the same pixels",
    ]
    mean_odom = [r["snippet_ate_mean_odometry"] for r in rows if r.get("snippet_ate_mean_odometry") is not None]
    if mean_odom and "snippet_ate_mean" in cols:  # the same held-out frames in every row: one number
        lo, hi = _fmt(min(mean_odom)), _fmt(max(mean_odom))
        lines.append(
            "- odometry: `ATE (5-frame)` is SfMLearner's snippet ATE (each 5-frame snippet from its first frame, "
            "least-squares scale); the held-out drive driven at its mean true step every frame (SfMLearner's "
            f"\"Mean Odom.\" baseline) scores {lo if lo == hi else f'{lo}-{hi}'}"
        )
    if any(c.endswith("_z") for c in cols):
        lines.append(
            "- `(z-depth)` columns: the same pixels in z-depth, the kind of KITTI's ground truth (the paper's Table 1): "
            "the true range times the true ray's z against the prediction's 3D points' z (its range times its own "
            "ray's z); a learned camera's pixel aspect, which forward motion hardly shows, changes range, not z"
        )
    seeds = sorted({len(r.get("seeds") or [0]) for r in rows})
    if seeds != [1]:
        lines.append(
            f"- seeds: each row trained with {' or '.join(map(str, seeds))} training seeds (same data); a cell is "
            "the mean ± the sample standard deviation over them; every seed's value and the median over "
            "seeds are in the tables below and the json (`<metric>_seeds`, `<metric>_median`); the wall "
            "time counts every seed"
        )
    lines.append("")
    head = ["row", "camera_mode"] + [METRIC_NAMES.get(c, c) for c in cols] + ["const. Abs Rel", "steps", "wall (min)"]
    body = []
    for r in rows:
        cells = [r["row"], f"`{r['camera_mode']}`"] + [_cell(r, c) for c in cols]
        body.append(cells + [_cell(r, "abs_rel_constant"), str(r["steps"]), f"{r['wall_s'] / 60:.1f}"])
        if r.get("paper"):
            cells = [f"*paper: {r.get('paper_row') or r['row']}*", ""] + [_fmt(r["paper"].get(c)) for c in cols]
            body.append(cells + ["", "", ""])
    lines += _md_table(head, body)
    if seeds != [1]:  # every seed's value: a mean of three can hide one failed run
        per_head = ["row", "seeds"] + head[2:-3]
        seed_ids = {r["id"]: ", ".join(map(str, r.get("seeds") or [0])) for r in rows}
        per = [[r["row"], seed_ids[r["id"]]]
               + [" / ".join(_fmt(v) for v in r[f"{c}_seeds"]) if f"{c}_seeds" in r else _fmt(r.get(c)) for c in cols]
               for r in rows]
        lines += ["", "Per seed (seed order as in the json's `seeds`):", ""] + _md_table(per_head, per)
        # one seed in three of any camera mode can fail in depth (docs/learning_the_ray_surface.md):
        # the median is the summary such a failure does not move
        med = [[r["row"], seed_ids[r["id"]]] + [_fmt(r.get(f"{c}_median", r.get(c))) for c in cols] for r in rows]
        lines += ["", "Median over seeds:", ""] + _md_table(per_head, med)
    failed = [(r, f) for r in rows for f in r.get("no_depth_seeds") or []]
    if failed:  # a ratio against such a row compares with a run that failed, not with the method
        lines += ["", "**Runs that learned no depth** (Abs Rel no better than the constant-depth prediction; "
                  "ratios against these rows compare with a failed run, not with the method):", ""]
        lines += [f"- {r['row']} (`{r['id']}`), seed {seed}: Abs Rel {_fmt(a)}, constant depth {_fmt(c)}"
                  for r, (seed, a, c) in failed]
    if summary.get("targets"):
        fast_note = " (a fast table: the targets are about the full run's steps and data)" if summary.get("profile") == "fast" else ""
        lines += ["", f"Targets (`targets:` of the table's config), checked on the medians over seeds{fast_note}:", ""]
        labels = {r["id"]: r["row"] for r in rows}
        body = []
        for t in summary["targets"]:
            bound = f"{'at most' if t['kind'] == 'at_most' else 'under'} {t['bound']:g}{'x' if t['over'] else ''}"
            ours = (f"{_fmt(t['ratio'])}x ({_fmt(t['value'])} / {_fmt(t['base'])})" if t["over"] else _fmt(t["value"]))
            seeds = f"{t['seeds']} / {t['base_seeds']}" if t["over"] else str(t["seeds"])
            body.append([t["label"], labels.get(t["row"], t["row"]), bound, ours, seeds,
                         "**met**" if t["met"] else "not met"])
        lines += _md_table(["target", "row", "asked", "ours (medians)", "seeds", ""], body)
    if not any(r.get("paper") for r in rows):
        lines += ["", "The paper reports this setting qualitatively only (no numbers to compare)."]
    figs = summary.get("figures") or []
    if figs and figures:
        lines += ["", "## Figures", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in figs]
    lines += ["", f"Machine-readable: `{summary['table']}.json`; per row: `{summary['table']}/<row>/metrics.json`.", ""]
    return "\n".join(lines)


def ray_rgb(rays: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """(3,H,W) unit rays -> (H,W,3) colours: the direction mapped to RGB as (Q + 1) / 2 (grey outside)."""
    rgb = np.clip((np.moveaxis(rays, 0, -1) + 1.0) / 2.0, 0, 1)
    if valid is not None:
        rgb = np.where(valid[..., None], rgb, 0.5)
    return rgb


def _row_arrays(rows, row_dirs, name):
    """{row id: the arrays of ``name`` (an .npz the evaluation saved)} for the rows that have it."""
    return {r["id"]: np.load(row_dirs[r["id"]] / name) for r in rows if (row_dirs[r["id"]] / name).is_file()}


def make_figures(table_name: str, rows: list[dict], configs: dict, results: Path) -> list[str]:
    """Learned vs true ray surfaces, depth maps and trajectories of the rows of a table."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    figs = []
    val = Path(configs[rows[0]["id"]]["data"]["root"]) / configs[rows[0]["id"]]["data"]["val_sequence"]
    true_rays = np.load(val / "rays.npy") if (val / "rays.npy").is_file() else None
    valid = np.load(val / "valid.npy") > 0 if (val / "valid.npy").is_file() else None
    row_dirs = {r["id"]: Path(configs[r["id"]]["out"]).parent for r in rows}

    # ray surfaces: colour by direction, plus the angle to the true ray
    learned = {
        r["id"]: np.load(row_dirs[r["id"]] / "rays.npy") for r in rows if (row_dirs[r["id"]] / "rays.npy").is_file()
    }
    if learned:
        n = len(learned) + (true_rays is not None)
        ncol = 2 if true_rays is not None else 1
        fig, axes = plt.subplots(n, ncol, figsize=(3.2 * ncol + 0.6, 2.3 * n), squeeze=False)
        k = 0
        if true_rays is not None:
            axes[0, 0].imshow(ray_rgb(true_rays, valid))
            axes[0, 0].set_title("true rays (direction as RGB)", fontsize=8)
            axes[0, 1].axis("off")
            k = 1
        for r in rows:
            if r["id"] not in learned:
                continue
            q = learned[r["id"]]
            axes[k, 0].imshow(ray_rgb(q, valid))
            axes[k, 0].set_title(f"{r['label']}", fontsize=8)
            if true_rays is not None:
                cos = np.clip(
                    (q * true_rays).sum(0) / np.linalg.norm(q, axis=0) / np.linalg.norm(true_rays, axis=0), -1, 1
                )
                err = np.degrees(np.arccos(cos))
                if valid is not None:
                    err = np.where(valid, err, np.nan)
                im = axes[k, 1].imshow(err, cmap="magma", vmin=0, vmax=max(1.0, float(np.nanpercentile(err, 95))))
                axes[k, 1].set_title("angle to the true ray (deg)", fontsize=8)
                fig.colorbar(im, ax=axes[k, 1], fraction=0.046)
            k += 1
        figs.append(_save(fig, results / f"{table_name}_rays.png", bare=axes))

    # depth maps of the first held-out frame
    samples = _row_arrays(rows, row_dirs, "samples.npz")
    if samples:
        first = next(iter(samples.values()))
        gt = first["gt_depth"][0]
        ok = (gt > 0) & first["valid"][0]
        vmax = float(np.percentile(gt[ok], 95)) if ok.any() else 1.0
        n = 2 + len(samples)
        fig, axes = plt.subplots(1, n, figsize=(2.6 * n, 2.4), squeeze=False)
        axes[0, 0].imshow(np.moveaxis(first["image"][0], 0, -1).clip(0, 1))
        axes[0, 0].set_title("held-out frame", fontsize=8)
        axes[0, 1].imshow(np.where(ok, gt, np.nan), cmap="turbo_r", vmin=0, vmax=vmax)
        axes[0, 1].set_title("true depth", fontsize=8)
        for k, r in enumerate([r for r in rows if r["id"] in samples]):
            pred = samples[r["id"]]["pred_depth"][0]
            scale = np.median(gt[ok]) / np.median(pred[ok]) if ok.any() else 1.0  # the evaluation's median scaling
            v = first["valid"][0]
            axes[0, 2 + k].imshow(np.where(v, pred * scale, np.nan), cmap="turbo_r", vmin=0, vmax=vmax)
            axes[0, 2 + k].set_title(r["label"], fontsize=7)
        figs.append(_save(fig, results / f"{table_name}_depth.png", bare=axes))

    # trajectories (top view), each prediction Sim(3)-aligned to the truth
    trajs = _row_arrays(rows, row_dirs, "trajectory.npz")
    if trajs:
        fig, ax = plt.subplots(figsize=(4.5, 4.5))
        gt = next(iter(trajs.values()))["gt_cam_to_world"]
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], "k-", lw=2, label="ground truth")
        for r in rows:
            if r["id"] not in trajs:
                continue
            t = trajs[r["id"]]
            try:
                aligned = metrics.align_trajectory(t["gt_cam_to_world"], t["pred_cam_to_world"])
            except ValueError:
                aligned = t["pred_cam_to_world"]
            ax.plot(aligned[:, 0, 3], aligned[:, 2, 3], ".-", lw=1, label=r["label"])
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=7)
        ax.set_title("held-out drive, top view (Sim(3)-aligned)", fontsize=9)
        figs.append(_save(fig, results / f"{table_name}_trajectory.png"))
    return figs


def _save(fig, path: Path, bare=None) -> str:
    """Lay out, write atomically (temporary name, then rename) and close a figure; ``bare``: axes
    (an array) whose ticks are removed first (image panels)."""
    import matplotlib.pyplot as plt

    for ax in [] if bare is None else bare.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)
    plt.close(fig)
    return str(path)


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m nrs_lite reproduce",
        description="Reproduce the paper's tables at CPU scale (results/<table>.md/.json).",
    )
    p.add_argument(
        "--fast",
        action="store_true",
        help="small steps and data (the fisheye table end to end in <= 20 min on 2 CPU cores); implied by NRS_FAST=1",
    )
    p.add_argument("--table", default="fisheye", choices=TABLES + ("all",), help="table to reproduce (default fisheye)")
    p.add_argument(
        "--data",
        default="synthetic",
        choices=("synthetic", "real"),
        help="synthetic street rendered on demand, or prepared real sequences (configs/real/)",
    )
    p.add_argument("--rows", nargs="+", default=None, help="only these row ids of the table")
    p.add_argument("--results", type=Path, default=RESULTS_DIR, help="results folder (default results/)")
    p.add_argument("--data-dir", type=Path, default=DATA_DIR, help="where synthetic data is rendered")
    p.add_argument("--configs", type=Path, default=CONFIG_DIR, help="table configs (default configs/tables/)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="rows trained at once, in worker processes of cores/jobs threads each (default 1: one after the other)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=1,
        help="training seeds per row (default 1): the row's own seed and the next ones, the table shows "
        "mean ± standard deviation; later seeds train in <row>-seed<k> folders",
    )
    p.add_argument("overrides", nargs="*", help="dotted key=value overrides of every row's config, e.g. train.steps=50")
    return p


def _stop_on_sigterm():
    """Make SIGTERM (``kill``, a job scheduler) stop the run like Ctrl-C: Python's default handler
    ends the process on the spot, skipping :func:`run_parallel`'s ``pool.terminate()``, and the
    ``--jobs`` workers then train on as orphans (a rerun starts a second trainer on the same folder).
    Returns a function restoring the previous handler (a no-op outside the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    return lambda: signal.signal(signal.SIGTERM, previous)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.rows:  # `--rows a b key=value`: argparse hands the overrides to --rows
        args.overrides = [r for r in args.rows if "=" in r] + list(args.overrides)
        args.rows = [r for r in args.rows if "=" not in r]
    fast = args.fast or os.environ.get("NRS_FAST") == "1"
    tables = TABLES if args.table == "all" else (args.table,)
    if args.jobs < 1:
        print(f"error: --jobs: expected a number of processes >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    restore = _stop_on_sigterm()
    try:
        plans = [
            plan_table(
                name, fast, args.data, args.overrides, args.results, args.configs, args.data_dir, args.rows, args.seeds
            )
            for name in tables
        ]
        if args.jobs == 1:
            for plan in plans:
                run_sequential(plan, not args.no_figures)
        else:
            failed = run_parallel(plans, args.jobs, not args.no_figures)
            if failed:
                raise ReproduceError(f"{len(failed)} row(s) failed, first: {failed[0]}")
    except ReproduceError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted (a rerun skips the finished rows and resumes the others)", file=sys.stderr)
        return 130
    finally:
        restore()
    _log(f"reproduce: {', '.join(tables)} in {(time.perf_counter() - t0) / 60:.1f} min")
    for name in tables:
        stem = table_stem(name, args.data)
        print(table_dir(args.results, stem, fast) / f"{stem}.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
