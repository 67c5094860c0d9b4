"""Does ``reproduce --jobs 2`` finish a table sooner than one row after the other?

The same rows (default: the fisheye table's two ray-surface rows, fast profile, a few steps) are
reproduced twice into fresh results folders on already rendered data: once one row after the other
in this process (torch's default threads: every core), once with ``--jobs N`` (N worker processes,
cores/N threads each). Printed: both wall times and their ratio; on a small CPU (64x96 images,
batch 4) one training step does not keep every core busy, so the ratio should be above 1.

    python bench/reproduce_jobs.py [--steps 60] [--jobs 2] [--table fisheye] [--rows nrs_dummy nrs_radial]

Measured on the 2-core machine (defaults, idle): 68.5 s one after the other (2 threads), 52.0 s
with ``--jobs 2`` (1 thread each): 1.32x, worker start-up (about 5 s each) included.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import tempfile
import time
from pathlib import Path

import torch

from nrs_lite import reproduce, train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--table", default="fisheye", choices=reproduce.TABLES)
    ap.add_argument("--rows", nargs="+", default=["nrs_dummy", "nrs_radial"])
    args = ap.parse_args()
    overrides = [f"train.steps={args.steps}", "train.progress=false"]
    with tempfile.TemporaryDirectory(prefix="nrs_jobs_") as tmp:
        tmp = Path(tmp)
        data = tmp / "data"
        plan = reproduce.plan_table(args.table, True, "synthetic", overrides, tmp / "warm", data_dir=data, rows=args.rows)
        first = plan.configs[args.rows[0]]
        train.generate_synthetic(first["data"]["root"], first["data"]["synthetic"])  # not timed

        walls = {}
        for jobs in (1, args.jobs):
            results = tmp / f"jobs{jobs}"
            argv = ["--fast", "--table", args.table, "--rows", *args.rows, "--jobs", str(jobs)]
            argv += ["--results", str(results), "--data-dir", str(data), "--no-figures", *overrides]
            t0 = time.perf_counter()
            with contextlib.redirect_stderr(io.StringIO()):  # the rows' log lines
                assert reproduce.main(argv) == 0, f"reproduce {argv} failed"
            walls[jobs] = time.perf_counter() - t0
    cores = os.cpu_count()
    print(f"{len(args.rows)} rows of {args.table}, {args.steps} steps each, {cores} cores")
    print(f"one after the other ({torch.get_num_threads()} threads): {walls[1]:.1f} s")
    print(f"--jobs {args.jobs} ({max(1, cores // args.jobs)} thread(s) each): {walls[args.jobs]:.1f} s")
    print(f"speed-up of --jobs {args.jobs}: {walls[1] / walls[args.jobs]:.2f}x")


if __name__ == "__main__":
    main()
