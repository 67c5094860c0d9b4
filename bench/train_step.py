"""Time of one training step: NRS (nrs_dummy, softmax projection) vs the pinhole baseline.

Both trainers are built in this one process on the same data and size and their steps are
interleaved (pinhole, NRS, pinhole, NRS, ...) so that a busy machine slows both alike; the
ratio of the median step times is printed, then the peak memory of each mode (CUDA: max
allocated; CPU: peak RSS of a separate short run per mode, since RSS is per process).

    python bench/train_step.py [--size 64x96] [--batch 4] [--window 11] [--coarse 1]
                               [--center template|surface] [--steps 8] [--device cpu] [--threads 1]

The paper uses 41x41 windows at 192x640 on the half-resolution ray surface; at 64x96 the
default here is an 11x11 window at half resolution (coarse=1), i.e. +-5 half-resolution pixels
= +-10 full-resolution pixels, which covers the true motion of the synthetic fisheye drive
(99th percentile ~10 px between neighbouring frames).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from nrs_lite.train import Trainer, load_config  # noqa: E402


def make_trainer(mode: str, data: Path, out: Path, args) -> Trainer:
    h, w = args.size
    cfg = load_config(None, {
        "data.root": str(data), "data.synthetic": {"camera": "fisheye", "size": [h, w], "train_frames": 12,
                                                   "val_frames": 0, "seed": 0},
        "out": str(out / mode), "device": args.device, "model.camera_mode": mode,
        "train.steps": 10_000, "train.batch_size": args.batch, "train.progress": False,
        "schedules.window.start": args.window, "schedules.window.end": args.window,
        "schedules.coarse_until": float(args.coarse), "schedules.lambda_r.end_fraction": 1e-4,
        "model.window_center": args.center,
    }, fast=False)
    return Trainer(cfg)


def batches(trainer):
    while True:
        for b in trainer._loader():
            yield b
        trainer.epoch += 1


def step_time(trainer, batch) -> float:
    if trainer.device.type == "cuda":
        torch.cuda.synchronize()
    t = time.perf_counter()
    trainer.train_step(batch)
    if trainer.device.type == "cuda":
        torch.cuda.synchronize()
    trainer.step += 1
    trainer.schedules.advance()
    return time.perf_counter() - t


def _vm(field: str) -> float:
    """A field of /proc/self/status in MiB (Linux)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def peak_only(args) -> None:
    """Child process: a few steps of one mode; print the peak RSS of the steps (MiB) as JSON.

    The peak is reset after set-up (``/proc/self/clear_refs``), so it measures the training
    steps, not the imports; ``setup_rss_mib`` is the resident size before the first step.
    """
    tr = make_trainer(args.peak_only, Path(args.data), Path(args.out), args)
    it = batches(tr)
    batch = next(it)
    setup = _vm("VmRSS")
    try:
        Path("/proc/self/clear_refs").write_text("5")  # reset VmHWM to the current RSS
    except OSError:
        pass
    step_time(tr, batch)
    for _ in range(2):
        step_time(tr, next(it))
    peak = _vm("VmHWM")
    if peak != peak:  # not Linux: the process-lifetime peak
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"peak_rss_mib": peak, "setup_rss_mib": setup}))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", default="64x96", type=lambda s: tuple(int(x) for x in s.lower().split("x")))
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--window", type=int, default=11)
    p.add_argument("--coarse", type=int, default=1, help="1: associate on the half-resolution ray surface")
    p.add_argument("--center", default="template", choices=["template", "surface"],
                   help="window centres of the NRS association (model.window_center)")
    p.add_argument("--steps", type=int, default=8, help="timed steps per mode (after 2 warm-up steps)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--data", default=None, help="data root (default: generated in a temporary folder)")
    p.add_argument("--peak-only", default=None, help=argparse.SUPPRESS)
    p.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if args.peak_only:
        return peak_only(args)

    tmp = tempfile.TemporaryDirectory()
    data = Path(args.data or Path(tmp.name) / "data")
    out = Path(tmp.name) / "runs"
    modes = ("pinhole_dummy", "nrs_dummy")
    trainers = {m: make_trainer(m, data, out, args) for m in modes}
    iters = {m: batches(t) for m, t in trainers.items()}
    times = {m: [] for m in modes}
    cuda_peak = {}
    for i in range(args.steps + 2):
        for m in modes:
            if trainers[m].device.type == "cuda" and i == 2:
                torch.cuda.reset_peak_memory_stats()
            dt = step_time(trainers[m], next(iters[m]))
            if i >= 2:
                times[m].append(dt)
            if trainers[m].device.type == "cuda":
                cuda_peak[m] = max(cuda_peak.get(m, 0), torch.cuda.max_memory_allocated() / 2**20)
                torch.cuda.reset_peak_memory_stats()
    med = {m: statistics.median(t) for m, t in times.items()}
    h, w = args.size
    print(f"train step, {h}x{w}, batch {args.batch}, 2 contexts, device {args.device}, {args.threads} thread(s)")
    print(f"NRS: window {args.window} on the {'half' if args.coarse else 'full'}-resolution ray surface, "
          f"centred on the {args.center}")
    for m in modes:
        print(f"  {m:14s} median {med[m] * 1e3:8.1f} ms  (min {min(times[m]) * 1e3:.1f}, max {max(times[m]) * 1e3:.1f}, n={len(times[m])})")
    print(f"  ratio nrs_dummy / pinhole_dummy = {med['nrs_dummy'] / med['pinhole_dummy']:.2f}x")
    if cuda_peak:
        for m in modes:
            print(f"  peak CUDA memory {m:14s} {cuda_peak[m]:8.1f} MiB")
    else:
        for m in modes:
            cmd = [sys.executable, __file__, "--peak-only", m, "--data", str(data), "--out", str(out),
                   "--size", f"{h}x{w}", "--batch", str(args.batch), "--window", str(args.window),
                   "--coarse", str(args.coarse), "--device", args.device, "--threads", str(args.threads)]
            res = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
            try:
                r = json.loads(res.stdout.strip().splitlines()[-1])
                print(f"  peak RSS during 3 steps {m:14s} {r['peak_rss_mib']:8.1f} MiB "
                      f"(after set-up {r['setup_rss_mib']:.1f} MiB, own process)")
            except (IndexError, ValueError, KeyError):
                print(f"  peak RSS {m}: child failed: {res.stderr.strip().splitlines()[-1:]}")
    tmp.cleanup()


if __name__ == "__main__":
    main()
