"""How much do a table's numbers owe to its short held-out drive? Every finished row of a results
folder evaluated again on a longer drive that starts where the table's held-out drive starts.

A synthetic table evaluates on its ``val_frames`` (24) held-out frames: about 17 m of street, 300 m
past the training drive. This renders the same drive (same street, camera, size and look-around,
``train.write_held_out_drive``, from ``val_start``) with ``--frames`` frames (default 240, about
170 m), whose first 24 frames are the table's held-out drive byte for byte, evaluates every seed's
checkpoint on it (``nrs_lite.evaluate``; ``<row>/heldout<N>/metrics.json`` beside the row's own), and
prints per row the seeds' Abs Rel on both drives and their medians, then the table's targets
(``configs/tables/<table>.yaml``, ``reproduce.check_targets``) on both. Nothing is retrained:
the held-out frames play no part in training, so the checkpoints are the table's.

    python bench/diagnostics/heldout_drive.py --table fisheye --results results [--frames 240]
    # the longer drive alone: data_scripts/make_synthetic.py --camera fisheye --frames 240 --size 64x96
    #     --start 300 --pan-deg 8 --nod-deg 3 --out data/heldout/fisheye

Measured (docs/learning_the_ray_surface.md, "The tables on a ten times longer held-out drive",
session 44; the second machine's numerical path, five seeds): the fisheye radial camera goes from
1.22x to 1.035x the oracle's Abs Rel and the oracle from 0.49x to 0.59x the pinhole's; the
catadioptric radial camera's snippet ATE from 0.193x to 0.346x the pinhole's. Per 17 m window the
table's stretch is the one most favourable to the true fisheye camera and to the learned
catadioptric one.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import yaml

from nrs_lite import evaluate, reproduce, train

METRICS = ("abs_rel", "abs_rel_z", "snippet_ate_mean")


def row_runs(results: Path, table: dict) -> dict:
    """{row id: [(seed, row folder), ...] in seed order} of the table's finished synthetic rows in
    ``results``/<table>/: ``<row>`` and ``<row>-seed<k>`` folders with a checkpoint and a metrics.json
    (``-fast`` and ``-real`` folders are other data and are left out)."""
    ids = [r["id"] for r in table["rows"]]
    runs = {}
    for d in sorted((results / table["name"]).glob("*")):
        row, seed = reproduce.parse_seed_folder(d.name)
        if row not in ids or not (d / "run" / "checkpoint.pt").is_file() or not (d / "metrics.json").is_file():
            continue
        runs.setdefault(row, []).append((int(_config(d).get("seed") or 0) if seed is None else seed, d))
    return {r: sorted(runs[r]) for r in ids if r in runs}


def _config(row_dir: Path) -> dict:
    with open(row_dir / "run" / "config.yaml") as f:
        return yaml.safe_load(f) or {}


def longer_drive(spec: dict, frames: int, data_dir: Path, progress: bool = True) -> Path:
    """The held-out drive of ``data.synthetic`` ``spec`` rendered with ``frames`` frames (resumable)."""
    n_val = int(spec.get("val_frames", 24))
    if frames < n_val:
        raise ValueError(f"--frames: expected at least the table's {n_val} held-out frames, got {frames}")
    h, w = (int(x) for x in spec.get("size", (64, 96)))
    name = (f"{spec.get('camera', 'fisheye')}_{h}x{w}_s{int(spec.get('seed', 0))}_vs{float(spec.get('val_start', 300.0)):g}"
            f"_pan{float(spec.get('pan_deg', 0.0)):g}_nod{float(spec.get('nod_deg', 0.0)):g}_f{frames}")
    return train.write_held_out_drive(Path(data_dir) / name, spec, frames, progress)


def evaluate_runs(runs: dict, frames: int, data_dir: Path, progress: bool = True) -> dict:
    """{row: [(seed, table drive's metrics, longer drive's metrics), ...]}; a row's longer-drive
    metrics are reused while they are newer than its checkpoint."""
    out, drives = {}, {}  # one render (and checksum pass) per drive, not per checkpoint
    for row, seeds in runs.items():
        for seed, d in seeds:
            spec = (_config(d).get("data") or {}).get("synthetic")
            if not spec:
                raise ValueError(f"{d}: expected a synthetic row (data.synthetic in run/config.yaml), got none")
            target = d / f"heldout{frames}" / "metrics.json"
            checkpoint = d / "run" / "checkpoint.pt"
            if target.is_file() and target.stat().st_mtime > checkpoint.stat().st_mtime:
                longer = reproduce._read_json(target)
            else:
                key = json.dumps(spec, sort_keys=True)
                if key not in drives:
                    drives[key] = longer_drive(spec, frames, data_dir, progress)
                folder = drives[key]
                target.parent.mkdir(parents=True, exist_ok=True)
                longer = evaluate.evaluate(checkpoint, folder, out=target, progress=False)
            out.setdefault(row, []).append((seed, reproduce._read_json(d / "metrics.json"), longer))
    return out


def summary_rows(evaluated: dict, which: int) -> list[dict]:
    """Table entries (``reproduce.aggregate``) of the table drive (``which=1``) or the longer one (2)."""
    return [{"id": row, **reproduce.aggregate([s[which] for s in seeds])} for row, seeds in evaluated.items()]


def _values(seeds, which: int, key: str) -> list:
    return [reproduce.flatten(s[which]).get(key) for s in seeds]


def report(table: dict, evaluated: dict, frames: int) -> list[str]:
    lines = []
    for key in METRICS:
        if not any(v is not None for seeds in evaluated.values() for v in _values(seeds, 1, key)):
            continue
        lines.append(f"{reproduce.METRIC_NAMES[key]} per seed (table drive -> longer drive, {frames} frames):")
        for row, seeds in evaluated.items():
            cells = []
            for which in (1, 2):
                v = _values(seeds, which, key)
                if any(x is None for x in v):
                    cells.append("-")
                    continue
                cells.append(" / ".join(f"{x:.3f}" for x in v) + f"  (median {statistics.median(v):.3f})")
            lines.append(f"  {row:16s} seeds {','.join(str(s[0]) for s in seeds):10s} {cells[0]}  ->  {cells[1]}")
    checked = [reproduce.check_targets(table["targets"], summary_rows(evaluated, w)) for w in (1, 2)]
    if checked[0]:
        lines.append("targets on the medians (table drive -> longer drive):")
    for a, b in zip(*checked):
        shown = [x["ratio"] if x["ratio"] is not None else x["value"] for x in (a, b)]
        unit = "x" if a["ratio"] is not None else ""
        lines.append(f"  {a['label']} [{a['row']}]: {shown[0]:.3f}{unit} ({'met' if a['met'] else 'not met'}) -> "
                     f"{shown[1]:.3f}{unit} ({'met' if b['met'] else 'not met'})")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--table", required=True, help="a table of configs/tables (fisheye, pinhole, catadioptric, ...)")
    p.add_argument("--results", default="results", help="the results folder of `reproduce` (default results)")
    p.add_argument("--frames", type=int, default=240, help="frames of the longer held-out drive (default 240)")
    p.add_argument("--data-dir", default="data/synthetic/heldout", help="where the longer drives are rendered")
    p.add_argument("--quiet", action="store_true", help="no progress bar while rendering")
    a = p.parse_args(argv)
    table = reproduce.load_table(a.table)
    runs = row_runs(Path(a.results), table)
    if not runs:
        raise SystemExit(f"expected finished rows of table {a.table} in {Path(a.results) / a.table}, got none")
    for line in report(table, evaluate_runs(runs, a.frames, Path(a.data_dir), not a.quiet), a.frames):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
