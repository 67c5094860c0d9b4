"""Read image sequences in the nrs_lite on-disk format (synthetic and real alike).

Format (one folder per sequence; see DESIGN.md)::

    <root>/<sequence>/meta.json        height, width, fps, source, licence, "depth", "camera"
    <root>/<sequence>/rgb/000000.png   ...
    <root>/<sequence>/depth/000000.npy float32 (H,W), 0 where there is no ground truth (optional)
    <root>/<sequence>/poses.txt        12 floats per line: row-major 3x4 cam_to_world (optional)
    <root>/<sequence>/rays.npy         float32 (3,H,W) true unit rays (optional)
    <root>/<sequence>/valid.npy        (H,W) 1 = the pixel sees the world (optional, nrs_lite addition)
    <root>/<sequence>/origins.npy      float32 (3,H,W) ray origins of a non-central camera (optional)

:class:`SequenceDataset` yields training/evaluation items: a target frame with its temporal
context frames (paper sec. 3.1: I_t and I_c, c in {t-1, t+1} by default), plus whatever ground
truth the sequence has. Poses give ``T_ctx_from_tgt`` = inv(cam_to_world[ctx]) @ cam_to_world[t],
the transform that takes target-frame points into a context frame.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from nrs_lite import cameras
from nrs_lite.checks import is_int

__all__ = ["SequenceDataset", "split_indices", "read_poses", "load_image"]


def load_image(path) -> torch.Tensor:
    """An RGB image file -> float32 tensor (3,H,W) in [0,1]."""
    from PIL import Image

    with Image.open(path) as im:
        arr = np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0
    return torch.from_numpy(arr).permute(2, 0, 1).contiguous()


def read_poses(path) -> torch.Tensor:
    """poses.txt (N lines of 12 floats, row-major 3x4 cam_to_world) -> (N,4,4) float64."""
    path = Path(path)
    rows = []
    for k, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        vals = line.split()
        if len(vals) != 12:
            raise ValueError(f"expected 12 floats per line in {path}, got {len(vals)} on line {k + 1}")
        rows.append([float(v) for v in vals])
    T = torch.eye(4, dtype=torch.float64).repeat(len(rows), 1, 1)
    if rows:
        T[:, :3, :] = torch.tensor(rows, dtype=torch.float64).view(-1, 3, 4)
    return T


def split_indices(n: int, val_fraction: float = 0.1, seed: int = 0) -> tuple[list[int], list[int]]:
    """Deterministic split of frame indices 0..n-1 into (train, val), both sorted.

    Validation frames are drawn at random (``seed``); pass them as ``frames=`` to a dataset to
    evaluate on held-out frames (their context frames may be training frames, as in KITTI).
    """
    if not is_int(n) or n < 1:
        raise ValueError(f"expected n to be a positive int, got {n!r}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"expected val_fraction in [0, 1), got {val_fraction!r}")
    g = torch.Generator().manual_seed(seed)
    perm = torch.randperm(n, generator=g).tolist()
    n_val = int(round(val_fraction * n))
    val = sorted(perm[:n_val])
    train = sorted(perm[n_val:])
    return train, val


class _Sequence:
    """One sequence folder: meta, frame list and the static arrays, checked on open."""

    def __init__(self, path: Path):
        self.path = path
        self.name = path.name
        meta_path = path / "meta.json"
        if not meta_path.is_file():
            raise FileNotFoundError(f"expected a sequence folder with meta.json, got {path}")
        try:
            self.meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"expected valid JSON in {meta_path}, got an error: {e}") from None
        for key in ("height", "width"):
            if not isinstance(self.meta.get(key), int):
                raise ValueError(f"expected an int '{key}' in {meta_path}, got {self.meta.get(key)!r}")
        self.size = (self.meta["height"], self.meta["width"])
        rgb = path / "rgb"
        if not rgb.is_dir():
            raise FileNotFoundError(f"expected a folder of frames {rgb}, got nothing there")
        self.frames = sorted(p for p in rgb.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        if not self.frames:
            raise FileNotFoundError(f"expected frames rgb/000000.png ... in {rgb}, got none")
        self.poses = read_poses(path / "poses.txt") if (path / "poses.txt").is_file() else None
        if self.poses is not None and len(self.poses) != len(self.frames):
            raise ValueError(f"expected one pose per frame in {path / 'poses.txt'} ({len(self.frames)}), "
                             f"got {len(self.poses)}")
        self.rays = self._map("rays.npy", 3)
        self.origins = self._map("origins.npy", 3)
        valid = self._map("valid.npy", None)
        self.valid = None if valid is None else (valid > 0)[None]
        kind = self.meta.get("depth")
        if kind not in (None, "range", "z_depth"):
            raise ValueError(f"expected 'depth' in {meta_path} to be 'range', 'z_depth' or null, got {kind!r}")
        self.depth_kind = kind if (path / "depth").is_dir() else None

    def _map(self, name, channels):
        p = self.path / name
        if not p.is_file():
            return None
        arr = np.load(p)
        want = (self.size if channels is None else (channels, *self.size))
        if arr.shape != want:
            raise ValueError(f"expected {p} of shape {want}, got {arr.shape}")
        return torch.from_numpy(np.ascontiguousarray(arr)).float() if channels else torch.from_numpy(arr)

    def image(self, i):
        img = load_image(self.frames[i])
        if tuple(img.shape[1:]) != self.size:
            raise ValueError(f"expected {self.frames[i]} of size {self.size} (meta.json), got {tuple(img.shape[1:])}")
        return img

    def depth(self, i):
        p = self.path / "depth" / (self.frames[i].stem + ".npy")
        if not p.is_file():
            return None
        d = np.load(p)
        if d.shape != self.size:
            raise ValueError(f"expected {p} of shape {self.size}, got {d.shape}")
        return torch.from_numpy(d.astype(np.float32))[None]


class SequenceDataset(torch.utils.data.Dataset):
    """Target frames with their context frames, from sequences in the nrs_lite on-disk format.

    root: a folder of sequence folders, or one sequence folder (holding meta.json).
    sequences: names to use (default: every sub-folder with a meta.json, sorted).
    context: frame offsets of the context frames (multiplied by ``stride``), default (-1, 1).
    frames: target frame indices to use (a list for every sequence, or {sequence: list});
        default: every frame whose context frames exist.

    Item (a dict): "image" (3,H,W) float [0,1] target; "context" (C,3,H,W); "index" int;
    "sequence" str; and where the sequence has them: "depth" (1,H,W) with "depth_kind"
    ("range" = distance along the ray, or "z_depth"), "cam_to_world" (4,4) and
    "T_ctx_from_tgt" (C,4,4) float32, "rays" (3,H,W), "valid" (1,H,W) bool, "origins" (3,H,W).
    """

    def __init__(self, root, sequences=None, context=(-1, 1), frames=None, stride: int = 1):
        root = Path(root)
        if not root.exists():
            raise FileNotFoundError(f"expected a dataset folder, got a missing path {root}")
        if (root / "meta.json").is_file():
            found = {root.name: root}
        else:
            found = {p.name: p for p in sorted(root.iterdir()) if (p / "meta.json").is_file()}
        if sequences is None:
            sequences = sorted(found)
        if isinstance(sequences, str):
            sequences = [sequences]
        missing = [s for s in sequences if s not in found]
        if missing or not sequences:
            raise FileNotFoundError(f"expected sequence folders with meta.json in {root}, "
                                    f"got {sorted(found)} (asked for {list(sequences)})")
        if not is_int(stride) or stride < 1:
            raise ValueError(f"expected stride to be a positive int, got {stride!r}")
        context = tuple(int(c) for c in context)
        if 0 in context:
            raise ValueError(f"expected non-zero context offsets, got {context}")
        self.context, self.stride = context, stride
        self.sequences = {name: _Sequence(found[name]) for name in sequences}
        self.items = []
        for name, seq in self.sequences.items():
            n = len(seq.frames)
            wanted = frames.get(name, []) if isinstance(frames, dict) else frames
            candidates = range(n) if wanted is None else wanted
            for i in candidates:
                if not 0 <= int(i) < n:
                    raise ValueError(f"expected frame indices in [0, {n - 1}] for {name}, got {i}")
                if all(0 <= i + c * stride < n for c in context):
                    self.items.append((name, int(i)))

    def __len__(self) -> int:
        return len(self.items)

    def meta(self, sequence: str) -> dict:
        """meta.json of a sequence."""
        return dict(self._seq(sequence).meta)

    def camera(self, sequence: str, dtype=None, device=None):
        """The sequence's camera: ``cameras.from_meta`` for a parametric model, else a
        ``cameras.RaySurface`` of rays.npy (with valid.npy as its mask)."""
        seq = self._seq(sequence)
        cam_meta = seq.meta.get("camera")
        if isinstance(cam_meta, dict) and cam_meta.get("model") in ("pinhole", "kannala_brandt", "unified"):
            return cameras.from_meta(cam_meta, *seq.size, dtype=dtype, device=device)
        if seq.rays is None:
            raise ValueError(f"expected a parametric camera in {seq.path / 'meta.json'} or a rays.npy, got neither")
        rays = seq.rays[None].to(device=device, dtype=dtype or torch.float32)
        valid = None if seq.valid is None else seq.valid[None].to(device)
        return cameras.RaySurface(rays, valid)

    def _seq(self, sequence):
        if sequence not in self.sequences:
            raise KeyError(f"expected a sequence name in {sorted(self.sequences)}, got {sequence!r}")
        return self.sequences[sequence]

    def __getitem__(self, k: int) -> dict:
        if not -len(self) <= k < len(self):
            raise IndexError(f"expected an item index in [0, {len(self) - 1}], got {k}")
        name, i = self.items[k]
        seq = self.sequences[name]
        ctx = [i + c * self.stride for c in self.context]
        item = {"image": seq.image(i), "context": torch.stack([seq.image(j) for j in ctx]),
                "index": i, "sequence": name}
        depth = seq.depth(i)
        if depth is not None:
            item["depth"], item["depth_kind"] = depth, seq.depth_kind
        if seq.poses is not None:
            T = seq.poses
            item["cam_to_world"] = T[i].float()
            item["T_ctx_from_tgt"] = torch.stack([torch.linalg.inv(T[j]) @ T[i] for j in ctx]).float()
        if seq.rays is not None:
            item["rays"] = seq.rays
        if seq.valid is not None:
            item["valid"] = seq.valid
        if seq.origins is not None:
            item["origins"] = seq.origins
        return item
