"""Generate synthetic sequences: a drive through the procedural street, seen by a zoo camera.

    python data_scripts/make_synthetic.py --camera fisheye --frames 200 --size 96x128 --seed 0 --out data/synth
    python data_scripts/make_synthetic.py --preset multifov-lite --frames 200 --out data/multifov
    python data_scripts/make_synthetic.py --camera fisheye --frames 240 --size 64x96 --start 300 \
        --pan-deg 8 --nod-deg 3 --out data/heldout/fisheye      # a table's held-out drive, ten times as long

--camera writes one sequence into OUT; --preset multifov-lite writes OUT/pinhole, OUT/fisheye and
OUT/catadioptric (one drive, three cameras). The output follows the on-disk sequence format
(meta.json, rgb/, depth/, poses.txt, rays.npy, valid.npy, origins.npy for non-central cameras,
manifest.json with sha256 checksums). Interrupt at any time; rerunning the same command skips the
finished frames and completes the rest. The logic lives in nrs_lite.synth.write_sequence.
"""

from __future__ import annotations

import argparse
import sys

from nrs_lite import synth, zoo


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--camera", choices=zoo.CAMERAS, help="one zoo camera")
    which.add_argument("--preset", choices=sorted(synth.PRESETS), help="several cameras on one drive")
    p.add_argument("--frames", type=int, default=100, help="frames per sequence (default 100)")
    p.add_argument("--size", default="96x128", help="HxW in pixels (default 96x128)")
    p.add_argument("--seed", type=int, default=0, help="scene/drive seed (default 0)")
    p.add_argument("--fps", type=float, default=10.0, help="frame rate (default 10)")
    p.add_argument("--start", type=float, default=0.0,
                   help="metres along the street where the drive starts (default 0; the tables' held-out drives: 300)")
    p.add_argument("--supersample", type=int, default=2, help="sub-pixel rays per axis (default 2)")
    p.add_argument("--pan-deg", type=float, default=0.0,
                   help="camera pans (yaw) by +- this many degrees; rotation makes the camera model observable")
    p.add_argument("--nod-deg", type=float, default=0.0, help="camera nods (pitch) by +- this many degrees")
    p.add_argument("--look-phase-deg", type=float, default=0.0,
                   help="shift the pan's and nod's phase (the same places, another look-around; default 0)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        size = synth.parse_size(a.size)
        kw = dict(frames=a.frames, size=size, seed=a.seed, fps=a.fps, start=a.start, supersample=a.supersample,
                  progress=not a.quiet, pan_deg=a.pan_deg, nod_deg=a.nod_deg,
                  look_phase_deg=a.look_phase_deg)
        if a.camera:
            paths = [synth.write_sequence(a.out, a.camera, **kw)]
        else:
            paths = synth.write_preset(a.out, a.preset, **kw)
    except ValueError as e:
        p.error(str(e))
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
