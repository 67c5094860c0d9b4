"""Self-supervised training of depth, pose and ray surface (paper sec. 3-4, implementation details).

``python -m nrs_lite train --config configs/X.yaml [key=value ...] [--resume]``

* Config: ``configs/default.yaml`` documents every key; a run config is merged over it, then
  (under ``NRS_FAST=1``) its ``fast:`` section, then the dotted ``key=value`` overrides.
* Optimiser: Adam (0.9, 0.999), lr 2e-4, batch 4 (the paper). Augmentation: colour jitter on the
  network inputs and horizontal flips (images, depth, known rays flipped *and* x-negated, poses
  mirrored ``S T S``).
* Checkpoints are atomic (``torch.save`` to a temporary file, then ``os.replace``), every
  ``train.checkpoint_every`` steps and at the end. ``--resume`` restores the model, optimiser,
  schedules, data order (epoch, permutation and position in it) and the torch / numpy / python
  RNG states, so a resumed run continues exactly as if it had never stopped.
* Determinism: with a seed and ``num_workers: 0`` a CPU run is bit-for-bit repeatable.
* Scale-out: launched by ``torchrun`` (env ``RANK``/``WORLD_SIZE``) the trainer joins a process
  group (gloo on CPU, nccl on CUDA), wraps the model in DistributedDataParallel and shards the
  data with DistributedSampler; rank 0 alone writes checkpoints and logs.

Evaluation loads a checkpoint with :func:`load_checkpoint` -> ``(model, config)``.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import os
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from nrs_lite.checks import is_int, is_number
from nrs_lite.model import CAMERA_MODES, RAY_MODES, ConfigError, NRSModel, flip_pose, flip_rays
from nrs_lite.schedules import PITCH_OF, SWITCHES, TrainingSchedules, ray_kernel_ramp

__all__ = ["ConfigError", "TrainingCollapsed", "load_config", "Trainer", "load_checkpoint", "flip_batch", "main",
           "DEFAULT_CONFIG"]

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "default.yaml"
CHECKPOINT = "checkpoint.pt"
LOG_FIELDS = ("step", "epoch", "loss", "photometric", "smoothness", "lambda_r", "temperature", "window", "lr",
              "rays_median_deg",  # the model's rays vs the data's true rays: on logged steps and with a
                                  # callback (~9 ms at 64x96, batch 4), else nan; nan without true rays
              "used_pixels")      # pixels the photometric loss used at scale 0 (all ranks together)
# A run whose photometric loss used no pixel for this many steps in a row has collapsed: its loss is 0,
# nothing learns, and it never comes back (every synthesized pixel invalid or lost to the auto-mask).
NO_PIXEL_STEPS = 50


class TrainingCollapsed(RuntimeError):
    """Training stopped: the photometric loss used no pixel for :data:`NO_PIXEL_STEPS` steps in a row."""


# ----------------------------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------------------------
def _merge(base: dict, extra: dict, where: str = "") -> dict:
    """Recursive merge of ``extra`` into a copy of ``base``; unknown keys are a ConfigError."""
    out = copy.deepcopy(base)
    for key, value in (extra or {}).items():
        name = f"{where}{key}"
        if key not in out:
            raise ConfigError(f"config: unknown key {name!r} (see configs/default.yaml for every key)")
        if isinstance(out[key], dict) and isinstance(value, dict) and key not in ("fast",):
            out[key] = _merge(out[key], value, name + ".")
        else:
            out[key] = copy.deepcopy(value)
    return out


def _set_dotted(cfg: dict, key: str, value) -> None:
    parts = key.split(".")
    node = cfg
    for i, p in enumerate(parts[:-1]):
        if not isinstance(node.get(p), dict):
            if p in node and node[p] is None and parts[i] in ("synthetic",):
                node[p] = {}
            else:
                raise ConfigError(f"override {key}: unknown key {'.'.join(parts[:i + 1])!r} (see configs/default.yaml)")
        node = node[p]
    if parts[-1] not in node and not (len(parts) > 1 and parts[-2] == "synthetic"):
        raise ConfigError(f"override {key}: unknown key {key!r} (see configs/default.yaml)")
    node[parts[-1]] = value


def parse_overrides(items) -> list[tuple[str, object]]:
    """``["train.steps=50", "model.camera_mode=oracle"]`` -> [(key, yaml-parsed value)]."""
    out = []
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"override: expected key=value, got {item!r}")
        key, text = item.split("=", 1)
        value = yaml.safe_load(text)
        if isinstance(value, str) and any(c.isdigit() for c in value):  # YAML 1.1 reads 1e-3 (no dot) as a string: take it as the number it is
            try:
                value = float(value)
            except ValueError:
                pass
        out.append((key.strip(), value))
    return out


def load_config(path=None, overrides=None, fast: bool | None = None) -> dict:
    """Merged run config: defaults <- ``path`` <- its ``fast`` section (NRS_FAST=1) <- ``overrides``.

    ``path`` may be a YAML file or a dict; ``overrides`` a list of ``"a.b=value"`` strings or a
    dict of dotted keys. Errors are :class:`ConfigError` with a one-line message.
    """
    with open(DEFAULT_CONFIG) as f:
        cfg = yaml.safe_load(f)
    if path is not None:
        if isinstance(path, dict):
            user = path
        else:
            p = Path(path)
            if not p.is_file():
                raise ConfigError(f"config: expected a YAML file, got {p} (not found)")
            with open(p) as f:
                user = yaml.safe_load(f) or {}
            if not isinstance(user, dict):
                raise ConfigError(f"config {p}: expected a mapping at the top level, got {type(user).__name__}")
        cfg = _merge(cfg, user)
    if fast is None:
        fast = os.environ.get("NRS_FAST") == "1"
    if fast:
        for key, value in (cfg.get("fast") or {}).items():
            _set_dotted(cfg, key, value)
    pairs = list(overrides.items()) if isinstance(overrides, dict) else parse_overrides(overrides)
    for key, value in pairs:
        _set_dotted(cfg, key, value)
    check_config(cfg)
    return cfg


def check_config(cfg: dict, height: int | None = None, width: int | None = None) -> None:
    """Raise a one-line :class:`ConfigError` for settings that cannot run."""
    mode = cfg["model"]["camera_mode"]
    if mode not in CAMERA_MODES:
        raise ConfigError(f"model.camera_mode: expected one of {', '.join(CAMERA_MODES)}, got {mode!r}")
    tr = cfg["train"]
    for key in ("steps", "batch_size"):
        if not is_int(tr[key]) or tr[key] < 1:
            raise ConfigError(f"train.{key}: expected a positive integer, got {tr[key]!r}")
    if not (is_number(tr["lr"]) and tr["lr"] > 0):
        raise ConfigError(f"train.lr: expected a positive number, got {tr['lr']!r}")
    scale = tr.get("ray_lr_scale", 1.0)
    if not (is_number(scale) and scale > 0):
        raise ConfigError(f"train.ray_lr_scale: expected a positive number, got {scale!r}")
    factor = tr.get("lr_decay_factor")
    factor = 0.1 if factor is None else factor
    switches = [(f"schedules.{n}_from", cfg["schedules"].get(f"{n}_from")) for n in SWITCHES]
    for where, value in [("train.lr_decay_at", tr.get("lr_decay_at")), ("train.ray_lr_decay_at", tr.get("ray_lr_decay_at"))] + switches:
        if value is not None and not (is_number(value) and 0 <= value <= 1):
            raise ConfigError(f"{where}: expected null or a fraction of training in [0, 1], got {value!r}")
    ema = tr.get("ema_decay")
    if ema is not None and not (is_number(ema) and 0 < ema < 1):
        raise ConfigError(f"train.ema_decay: expected null or a number in (0, 1), got {ema!r}")
    start = tr.get("automask_from")
    if start is not None and (not is_int(start) or start < 0):
        raise ConfigError(f"train.automask_from: expected null or a step >= 0, got {start!r}")
    if not (is_number(factor) and factor > 0):
        raise ConfigError(f"train.lr_decay_factor: expected a positive number, got {factor!r}")
    pitch_of = (cfg["schedules"].get("temperature") or {}).get("pitch_of")
    if pitch_of is not None and pitch_of not in PITCH_OF:
        raise ConfigError(f"schedules.temperature.pitch_of: expected null or one of {PITCH_OF}, got {pitch_of!r}")
    if cfg["schedules"].get("ray_temperature_pitches") is not None:
        try:
            ray_kernel_ramp(cfg["schedules"]["ray_temperature_pitches"])
        except ValueError as err:
            raise ConfigError(f"schedules.{err}") from None
    win = cfg["schedules"]["window"]
    coarse = float(cfg["schedules"].get("coarse_until", 0.0)) > 0
    for key in ("start", "end"):
        k = win.get(key)
        if k is None:
            continue
        if not isinstance(k, int) or k < 1 or k % 2 == 0:
            raise ConfigError(f"schedules.window.{key}: expected an odd positive integer or null, got {k!r}")
        if height is not None:
            # the window must fit in the image it searches (half resolution with coarse association)
            h, w = ((height + 1) // 2, (width + 1) // 2) if coarse else (height, width)
            most = min(h, w) if min(h, w) % 2 else min(h, w) - 1
            if k > most:
                where = f"the half-resolution {h}x{w} search image" if coarse else "the image"
                raise ConfigError(f"schedules.window.{key}: window {k} is larger than {where} of the "
                                  f"{height}x{width} data (at most {most})")
    if cfg["device"] not in ("auto", "cpu", "cuda") and not str(cfg["device"]).startswith("cuda:"):
        raise ConfigError(f"device: expected auto, cpu, cuda or cuda:N, got {cfg['device']!r}")


# ----------------------------------------------------------------------------------------------
# data
# ----------------------------------------------------------------------------------------------
def prepare_data(cfg: dict, rank: int = 0, world_size: int = 1) -> Path:
    """Return the data root; with ``data.synthetic``, (rank 0) renders it or completes it first.

    Generation is resumable (``synth.write_sequence`` skips finished, checksummed frames), so an
    interrupted render is completed here instead of leaving a partial sequence behind.
    """
    root = Path(cfg["data"]["root"])
    spec = cfg["data"].get("synthetic")
    if spec:
        if rank == 0:
            generate_synthetic(root, spec)
    elif not root.is_dir() or not any(root.glob("*/meta.json")):
        raise ConfigError(f"data.root: expected a folder of sequences (<sequence>/meta.json), got {root} "
                          f"(missing; set data.synthetic to generate it)")
    if world_size > 1:
        torch.distributed.barrier()
    return root


def generate_synthetic(root, spec: dict) -> None:
    """Write the "train" and "val" drives of ``spec`` (see configs/default.yaml) with nrs_lite.synth.

    With ``train_drives: N`` > 1 the training street is driven N times ("train", "train_1", ...), the
    k-th time with the look-around's phase shifted by 360 k / N degrees (``synth.drive``)."""
    from nrs_lite import synth

    n_train, n_val = int(spec.get("train_frames", 80)), int(spec.get("val_frames", 24))
    root = Path(root)
    drives = spec.get("train_drives", 1)
    if not is_int(drives) or drives < 1:
        raise ConfigError(f"data.synthetic.train_drives: expected a positive int, got {drives!r}")
    names = ["train"] + [f"train_{k}" for k in range(1, drives)]
    stale = sorted(p.parent.name for p in root.glob("train_*/meta.json") if p.parent.name not in names)
    if stale:  # the trainer reads every sequence but the held-out one: a drive from a larger N would train too
        raise ConfigError(f"data.synthetic.train_drives: expected {drives} training drive(s) in {root}, got also "
                          f"{stale} from another setting (remove them or use another data.root)")
    for k, name in enumerate(names):  # the same street, each time another look-around
        synth.write_sequence(root / name, frames=n_train, start=0.0, look_phase_deg=360.0 * k / drives,
                             **_street(spec))
    if n_val > 0:
        write_held_out_drive(root / "val", spec)


def write_held_out_drive(out, spec: dict, frames: int | None = None, progress: bool = True) -> Path:
    """The held-out drive of ``data.synthetic`` ``spec``: the same street from ``val_start`` (300 m) on,
    frames never seen in training; ``frames`` (default ``val_frames``) longer continues the same drive
    (its first frames do not depend on its length: bench/diagnostics/heldout_drive.py)."""
    from nrs_lite import synth

    return synth.write_sequence(out, frames=int(spec.get("val_frames", 24)) if frames is None else frames,
                                start=float(spec.get("val_start", 300.0)), progress=progress, **_street(spec))


def _street(spec: dict) -> dict:
    """The ``synth.write_sequence`` arguments that every drive of ``data.synthetic`` ``spec`` shares
    (camera, size, street seed, look-around), with configs/default.yaml's defaults."""
    h, w = (int(x) for x in spec.get("size", (64, 96)))
    return {"camera": spec.get("camera", "fisheye"), "size": (h, w), "seed": int(spec.get("seed", 0)),
            "pan_deg": float(spec.get("pan_deg", 0.0)), "nod_deg": float(spec.get("nod_deg", 0.0))}


def make_datasets(cfg: dict, root: Path):
    """(training dataset, camera meta dict or None, true rays (3,H,W) or None, true valid or None)."""
    from nrs_lite.data import SequenceDataset

    d = cfg["data"]
    sequences = d.get("train_sequences")
    if sequences is None:
        sequences = sorted(p.parent.name for p in root.glob("*/meta.json") if p.parent.name != d.get("val_sequence"))
    if not sequences:
        raise ConfigError(f"data: expected at least one training sequence in {root}, got none")
    ds = SequenceDataset(root, sequences=sequences, context=tuple(d["context"]), stride=int(d["stride"]))
    if len(ds) == 0:
        raise ConfigError(f"data: expected frames with contexts {d['context']} in {root} {sequences}, got none")
    meta = ds.meta(sequences[0])
    rays = valid = None
    rays_file = root / sequences[0] / "rays.npy"
    if rays_file.is_file():
        rays = torch.from_numpy(np.load(rays_file)).float()
    valid_file = root / sequences[0] / "valid.npy"
    if valid_file.is_file():
        valid = torch.from_numpy(np.load(valid_file)).reshape(1, *np.load(valid_file).shape[-2:]) > 0
    return ds, meta, rays, valid


def flip_batch(batch: dict, flipped: torch.Tensor) -> dict:
    """Horizontally flip the items of ``batch`` where ``flipped`` (B,) is True.

    Images, contexts, depth and masks are mirrored left-right; ray maps are mirrored AND their x
    component negated (:func:`nrs_lite.model.flip_rays`); poses become ``S T S`` with
    S = diag(-1,1,1,1) (:func:`nrs_lite.model.flip_pose`): the flipped images are the images of
    the mirrored world, seen by the mirrored camera moving along the mirrored trajectory.
    """
    out = dict(batch)
    f = flipped.bool()
    if not f.any():
        return out

    def sel(x, y):
        shape = (x.shape[0],) + (1,) * (x.dim() - 1)
        return torch.where(f.view(shape).to(x.device), y, x)

    for key in ("image", "context", "depth", "valid"):
        if key in out and isinstance(out[key], torch.Tensor):
            out[key] = sel(out[key], out[key].flip(-1))
    if "rays" in out:
        out["rays"] = sel(out["rays"], flip_rays(out["rays"]))
    for key in ("T_ctx_from_tgt",):
        if key in out:
            out[key] = sel(out[key], flip_pose(out[key]))
    return out


# ----------------------------------------------------------------------------------------------
# trainer
# ----------------------------------------------------------------------------------------------
def _rng_state() -> dict:
    np_state = np.random.get_state()
    state = {"torch": torch.get_rng_state(), "python": list(random.getstate()),
             "numpy": {"name": np_state[0], "keys": torch.from_numpy(np_state[1].astype(np.int64)),
                       "pos": int(np_state[2]), "has_gauss": int(np_state[3]), "cached": float(np_state[4])}}
    state["python"][1] = list(state["python"][1])
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state((n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _atomic_save(obj, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def weights_hash(model: torch.nn.Module, buffers: bool = True) -> str:
    """sha256 of the model's parameters (and buffers): names and bytes, for comparing ranks."""
    h = hashlib.sha256()
    items = model.state_dict().items() if buffers else model.named_parameters()
    for name, t in sorted(items):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


class _Batches(torch.utils.data.Sampler):
    """Batch sampler over a fixed list of index batches (one epoch from a given position)."""

    def __init__(self, batches):
        self.batches = batches

    def __iter__(self):
        return iter(self.batches)

    def __len__(self):
        return len(self.batches)


class WeightAverage:
    """Exponential moving average of a model's parameters and BatchNorm running statistics, for
    evaluation (``train.ema_decay``; Polyak averaging, as in timm's ``ModelEmaV2``). After every
    optimiser step ``avg <- avg + w (x - avg)`` with ``w = 1 - min(decay, (1 + n) / (10 + n))`` at
    update ``n`` (the warm-up of TensorFlow's ExponentialMovingAverage: early updates follow the
    weights instead of holding their random start). Other buffers (the template, lambda_r, the
    true rays) are the model's own, set by the schedules, and are not averaged."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay, self.updates = float(decay), 0
        self.names = [n for n, _ in model.named_parameters()]
        self.names += [n for n, _ in model.named_buffers() if n.endswith(("running_mean", "running_var"))]
        state = model.state_dict()
        self.values = [state[n].detach().clone() for n in self.names]

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        w = 1.0 - min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))
        state = model.state_dict()
        for avg, name in zip(self.values, self.names):
            avg.lerp_(state[name].detach(), w)
        self.updates += 1

    def state_dict(self) -> dict:
        """``{"tensors": {name: average}, "updates": n}``; ``tensors`` loads over a model's state dict."""
        return {"tensors": dict(zip(self.names, self.values)), "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        missing = [n for n in self.names if n not in state["tensors"]]
        if missing:
            raise ValueError(f"weight average: expected every averaged tensor in the checkpoint, {missing[0]} is missing")
        for avg, name in zip(self.values, self.names):
            avg.copy_(state["tensors"][name])
        self.updates = int(state["updates"])


class Trainer:
    """Train an :class:`~nrs_lite.model.NRSModel` from a merged config (see :func:`load_config`).

    ``Trainer(cfg, resume=False).train()`` -> list of logged loss rows. Attributes of interest:
    ``model`` (the bare NRSModel), ``out`` (run folder), ``step``, ``history`` (every step's row),
    ``callback`` (called as ``callback(trainer, row, out)`` after each step, e.g. live plots).
    """

    def __init__(self, cfg: dict, resume: bool = False, callback=None):
        self.cfg = copy.deepcopy(cfg)
        check_config(self.cfg)
        # the run's config as given, before the data's size and camera join cfg["model"]: what
        # <out>/config.yaml holds, so that `train --config <out>/config.yaml` takes it again
        self.run_config = copy.deepcopy(self.cfg)
        self.callback = callback
        self.rank = int(os.environ.get("RANK", "0"))
        self.world_size = int(os.environ.get("WORLD_SIZE", "1"))
        self.distributed = self.world_size > 1
        self.device = self._device()
        if self.distributed and not torch.distributed.is_initialized():
            backend = "nccl" if self.device.type == "cuda" else "gloo"
            torch.distributed.init_process_group(backend=backend)
        tr = self.cfg["train"]
        if tr.get("deterministic", True):
            torch.use_deterministic_algorithms(True, warn_only=True)
            # deterministic mode also fills every new tensor with NaN (a debugging aid against reads of
            # uninitialised memory): ~7 % of an NRS step on CPU (its association buffers are large)
            # and no change to the results, since nothing here reads memory it has not written
            torch.utils.deterministic.fill_uninitialized_memory = False
            if self.device.type == "cuda":
                os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        self._seed(int(self.cfg["seed"]))
        self.out = Path(self.cfg["out"])
        root = prepare_data(self.cfg, self.rank, self.world_size)
        self.dataset, meta, rays, valid = make_datasets(self.cfg, root)
        H, W = int(meta["height"]), int(meta["width"])
        check_config(self.cfg, H, W)
        mcfg = dict(self.cfg["model"])
        mcfg.update(height=H, width=W, camera=meta.get("camera"))
        self.cfg["model"] = mcfg
        self.model = NRSModel(mcfg, true_rays=rays, true_valid=valid).to(self.device)
        self.true_rays = None if rays is None else (rays.reshape(1, 3, H, W).float().to(self.device),
                                                    None if valid is None else valid.reshape(1, 1, H, W).bool().to(self.device))
        self.ddp = self.model
        if self.distributed:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.ddp = torch.nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        # fused: one pass over each parameter instead of ~10 foreach passes with temporaries (the
        # optimiser step of the 14M-parameter model: ~5x faster on one CPU thread, bench/train_step.py)
        self.optimizer = torch.optim.Adam(self.param_groups(), lr=float(tr["lr"]), betas=tuple(tr["betas"]),
                                          fused=self.device.type in ("cpu", "cuda"))
        self._base_lrs = [g["lr"] for g in self.optimizer.param_groups]
        self.ema = None if tr.get("ema_decay") is None else WeightAverage(self.model, float(tr["ema_decay"]))
        # train.lr_decay_at: every lr x lr_decay_factor from this step on (monodepth2's step schedule)
        # train.ray_lr_decay_at: the camera group's lr alone x lr_decay_factor from this step on
        factor = 0.1 if tr.get("lr_decay_factor") is None else float(tr["lr_decay_factor"])
        at, ray_at = tr.get("lr_decay_at"), tr.get("ray_lr_decay_at")
        self._decay = (None if at is None else at * int(tr["steps"]),
                       None if ray_at is None else ray_at * int(tr["steps"]), factor)
        pitch = None
        if self.model.mode in RAY_MODES or (self.model.mode == "oracle" and self.model.analytic is None):
            from nrs_lite import projection

            q = self.model.template if self.model.mode in RAY_MODES else self.model.true_rays
            pitch = float(projection.angular_pitch(q.cpu()).nanmedian())
        s = self.cfg["schedules"]
        self.schedules = TrainingSchedules(int(tr["steps"]), s["lambda_r"], s["temperature"], s["window"],
                                           s["coarse_until"], pitch=pitch if pitch else 1e-2,
                                           ray_temperature_pitches=s.get("ray_temperature_pitches"),
                                           **{f"{n}_from": s.get(f"{n}_from") for n in SWITCHES})
        self._softmax = pitch is not None  # the softmax projection (and its temperature) is used
        self.sampler = torch.utils.data.DistributedSampler(
            self.dataset, num_replicas=self.world_size, rank=self.rank, shuffle=True, seed=int(self.cfg["seed"]))
        self.per_epoch = len(self.sampler) // int(tr["batch_size"])
        if self.per_epoch == 0:
            raise ConfigError(f"train.batch_size: {tr['batch_size']} is larger than the {len(self.sampler)} "
                              f"training frames per process")
        self.step, self.epoch, self.position = 0, 0, 0
        self.history: list[dict] = []
        self._saturation_warned = False  # see _warn_if_depth_saturated
        self._no_pixel_steps = 0  # consecutive steps whose loss used no pixel (see NO_PIXEL_STEPS)
        self.jitter = self._jitter()
        if resume:
            self.load(self.out / CHECKPOINT)

    # -- setup ---------------------------------------------------------------------------------
    def param_groups(self) -> list[dict]:
        """Adam parameter groups: ``camera``, the camera's learned parameters (``model.ray_parameters``: the
        ray-surface decoder, the ``ray_residual`` grid or radial camera, or the learned pinhole's one K) at
        ``train.lr * train.ray_lr_scale``, and ``networks``, the rest, at ``train.lr``. An experiment knob:
        the paper ramps the residual in over 10 epochs (tens of thousands of steps), a CPU run has ~1k;
        measured on the fast fisheye table, 10x and 50x saturated the tanh head and collapsed the rays
        (README)."""
        tr = self.cfg["train"]
        lr, scale = float(tr["lr"]), float(tr.get("ray_lr_scale", 1.0))
        ray = self.model.ray_parameters()
        ray_ids = {id(p) for p in ray}
        rest = [p for p in self.model.parameters() if id(p) not in ray_ids]
        groups = [{"params": rest, "lr": lr, "name": "networks"}]
        if ray:
            groups.append({"params": ray, "lr": lr * scale, "name": "camera"})
        return groups

    def _device(self) -> torch.device:
        want = self.cfg["device"]
        if want == "auto":
            want = "cuda" if torch.cuda.is_available() else "cpu"
        if want.startswith("cuda"):
            if not torch.cuda.is_available():
                raise ConfigError(f"device: {want} requested but CUDA is not available")
            if self.distributed:
                local = int(os.environ.get("LOCAL_RANK", "0"))
                torch.cuda.set_device(local)
                return torch.device("cuda", local)
        return torch.device(want)

    @staticmethod
    def _seed(seed: int) -> None:
        random.seed(seed)
        np.random.seed(seed)
        torch.manual_seed(seed)

    def _jitter(self):
        j = self.cfg["augment"].get("jitter")
        if not j:
            return None
        import torchvision

        return torchvision.transforms.ColorJitter(**j)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    # -- data order ----------------------------------------------------------------------------
    def _epoch_batches(self) -> list[list[int]]:
        self.sampler.set_epoch(self.epoch)
        idx = list(self.sampler)
        b = int(self.cfg["train"]["batch_size"])
        return [idx[i:i + b] for i in range(0, self.per_epoch * b, b)]

    def _loader(self):
        batches = self._epoch_batches()[self.position:]
        g = torch.Generator().manual_seed(int(self.cfg["seed"]) + self.epoch)
        return torch.utils.data.DataLoader(self.dataset, batch_sampler=_Batches(batches), generator=g,
                                           num_workers=int(self.cfg["train"]["num_workers"]),
                                           collate_fn=_collate)

    # -- one step ------------------------------------------------------------------------------
    def _augment(self, batch: dict) -> dict:
        """Flip (known geometry follows) and colour-jitter (network inputs only).

        The random draws come from a generator seeded by (seed, rank, step): every rank has its
        own stream and a resumed run draws exactly what the uninterrupted run drew.
        """
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(self.cfg["seed"]) * 1_000_003 + self.rank * 7919 + self.step)
            return self._augment_now(batch)

    def _augment_now(self, batch: dict) -> dict:
        B = batch["image"].shape[0]
        flipped = torch.rand(B) < float(self.cfg["augment"].get("flip", 0.0))
        batch = flip_batch(batch, flipped)
        batch["flipped"] = flipped
        net_in, net_ctx = batch["image"], batch["context"]
        if self.jitter is not None:
            p = float(self.cfg["augment"].get("jitter_prob", 1.0))
            ims, ctxs = [], []
            for i in range(B):
                stack = torch.cat([batch["image"][i:i + 1], batch["context"][i]], 0)
                if torch.rand(()) < p:
                    # same jitter for target and contexts; torchvision's hue step returns channels-last
                    # strides, and channels-last inputs made every convolution of the networks copy its
                    # weights to that layout, forward and backward (~18 % of a pinhole step on one thread)
                    stack = self.jitter(stack).clamp(0, 1).contiguous()
                ims.append(stack[:1])
                ctxs.append(stack[1:])
            net_in, net_ctx = torch.cat(ims, 0), torch.stack(ctxs, 0)
        batch["net_image"], batch["net_context"] = net_in, net_ctx
        return batch

    def _automask_now(self) -> bool:
        """``train.automask``, switched on only from step ``train.automask_from`` on (null: from the first).

        Auto-masking keeps the pixels that the current warp explains better than no motion at all.
        At the start that is a selection by the random initial motion, and the loss on those pixels
        confirms it: the translation can train reversed and stay so (docs/learning_the_ray_surface.md,
        "Auto-masking at the start confirms the initial motion"). A warm-up of a few steps without the
        mask lets every pixel choose the translation's direction first. It is counted in steps, not as a
        fraction of training: it is about the first updates, whatever the run's length.
        """
        tr = self.cfg["train"]
        start = tr.get("automask_from")
        return bool(tr["automask"]) and (start is None or self.step >= int(start))

    def train_step(self, batch: dict) -> dict:
        tr = self.cfg["train"]
        sched = self.schedules.at()
        batch = self._augment(batch)
        dev = self.device
        mask = batch.get("valid") if self.cfg["data"].get("mask_from_data", True) else None
        true = {}  # diagnostics: the true rotation and/or translation instead of PoseNet's
        for key, part in (("true_rotation", (slice(None, 3), slice(None, 3))), ("true_translation", (slice(None, 3), 3))):
            if tr.get(key):
                if "T_ctx_from_tgt" not in batch:
                    raise ValueError(f"train.{key}: expected true poses in the training data (poses.txt), got none")
                true[key] = batch["T_ctx_from_tgt"][(Ellipsis,) + part].to(dev)
        self.ddp.train()
        out = self.ddp(batch["image"].to(dev), batch["context"].to(dev), sched,
                       net_input=batch["net_image"].to(dev), net_contexts=batch["net_context"].to(dev),
                       target_mask=None if mask is None else mask.to(dev), flipped=batch["flipped"].to(dev),
                       alpha=float(tr["ssim_alpha"]), smooth_weight=float(tr["smooth_weight"]),
                       automask=self._automask_now(),
                       context_offsets=tuple(self.cfg["data"]["context"]), **true)
        self.optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        at, ray_at, factor = self._decay
        for group, base in zip(self.optimizer.param_groups, self._base_lrs):
            decays = (at is not None and self.step >= at) + (
                group["name"] == "camera" and ray_at is not None and self.step >= ray_at)
            group["lr"] = base * factor ** decays
        self.optimizer.step()
        if self.ema is not None:
            self.ema.update(self.model)
        loss = out["loss"].detach()
        used = out["mask"].sum().detach().to(torch.float64)
        if self.distributed:  # log the mean loss and the pixels of all ranks together
            torch.distributed.all_reduce(loss)
            loss = loss / self.world_size
            torch.distributed.all_reduce(used)
        row = {"step": self.step + 1, "epoch": self.epoch, "loss": float(loss),
               "photometric": out["photometric"], "smoothness": out["smoothness"],
               "lambda_r": sched["lambda_r"],
               "temperature": sched["temperature"] if self._softmax else float("nan"),
               "window": sched["window"], "lr": self.optimizer.param_groups[0]["lr"],
               "rays_median_deg": float("nan"), "used_pixels": int(used)}
        step = self.step + 1
        if self.callback is not None or step % int(tr["log_every"]) == 0 or step == int(tr["steps"]):
            row["rays_median_deg"] = self._ray_error(out["pred"]["rays"], batch["flipped"])
        out["batch"] = batch
        return row, out

    def _ray_error(self, rays: torch.Tensor, flipped: torch.Tensor) -> float:
        """Median angle (deg) between the batch's rays (flips undone) and the data's true rays
        (synthetic data, or real data with a calibration): is the camera being learned? nan if unknown."""
        if self.true_rays is None:
            return float("nan")
        from nrs_lite import metrics

        q = rays.detach()
        f = flipped.to(device=q.device, dtype=torch.bool).view(-1, 1, 1, 1)
        q = torch.where(f, flip_rays(q), q)
        true, valid = self.true_rays
        return metrics.ray_angular_error(q, true, mask=None if valid is None else valid.expand(q.shape[0], 1, *q.shape[2:]))["median_deg"]

    # -- loop ----------------------------------------------------------------------------------
    def train(self) -> list[dict]:
        """Run until ``train.steps`` (or ``train.stop_after`` steps of this call); return the rows."""
        from tqdm.auto import tqdm

        tr = self.cfg["train"]
        total, every = int(tr["steps"]), int(tr["checkpoint_every"])
        stop_after = tr.get("stop_after")
        writer = self._tensorboard() if self.is_main else None
        if self.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            with open(self.out / "config.yaml", "w") as f:
                f.write("# the run's merged config: `python -m nrs_lite train --config <this file> [out=<new folder>]`\n")
                yaml.safe_dump(_plain(self.run_config), f, sort_keys=False)
            self._trim_log()
            self._log_fields = self._existing_log_fields()
        bar = tqdm(total=total, initial=self.step, desc=f"train {self.model.mode}",
                   disable=not (self.is_main and tr.get("progress", True)), dynamic_ncols=True)
        done_here = 0
        t0 = time.perf_counter()
        try:  # the bar closes before a TrainingCollapsed or Ctrl-C line, not after it
            while self.step < total:
                for batch in self._loader():
                    row, out = self.train_step(batch)
                    self.step += 1
                    self.position += 1
                    self.schedules.advance()
                    row["time_s"] = time.perf_counter() - t0
                    self.history.append(row)
                    done_here += 1
                    if self.is_main:
                        bar.update(1)
                        bar.set_postfix(loss=f"{row['loss']:.4f}", lam=f"{row['lambda_r']:.2f}")
                        if self.step % int(tr["log_every"]) == 0 or self.step == total:
                            self._log(row, writer)
                            self._warn_if_depth_saturated(out["pred"]["inv_depth"][0])
                    if self.callback is not None:
                        self.callback(self, row, out)
                    self._stop_if_collapsed(row)
                    stop = stop_after is not None and done_here >= int(stop_after)
                    if self.step % every == 0 or self.step == total or stop:
                        self.save()
                    if stop:
                        return self.history
                    if self.step >= total:
                        break
                else:
                    self.epoch += 1
                    self.position = 0
        finally:
            bar.close()
        if self.distributed and tr.get("write_rank_hashes", False):
            # line 1: parameters as trained (identical through DDP's gradient all-reduce);
            # line 2: the full state after taking rank 0's BatchNorm running statistics (DDP
            # broadcasts them at every forward; each rank's last forward updated its own copy)
            params = weights_hash(self.model, buffers=False)
            for buf in self.model.buffers():
                torch.distributed.broadcast(buf, src=0)
            (self.out / f"weights_rank{self.rank}.sha256").write_text(f"{params}\n{weights_hash(self.model)}\n")
        if writer is not None:
            writer.close()
        return self.history

    def _stop_if_collapsed(self, row: dict) -> None:
        """Raise :class:`TrainingCollapsed` after :data:`NO_PIXEL_STEPS` steps in a row whose photometric
        loss used no pixel (the count is over all ranks, so every rank stops at the same step). Such a
        run trains on a loss of exactly 0 and never recovers: a 2000-step catadioptric run did so from
        step ~760 on. The last checkpoint is kept; the log has ``used_pixels`` for every logged step."""
        self._no_pixel_steps = self._no_pixel_steps + 1 if row["used_pixels"] == 0 else 0
        if self._no_pixel_steps >= NO_PIXEL_STEPS:
            raise TrainingCollapsed(
                f"training collapsed at step {self.step}: the photometric loss used no pixel in the last "
                f"{NO_PIXEL_STEPS} steps (every synthesized pixel invalid or lost to the auto-mask); "
                f"stopped, see {self.out / 'losses.csv'}")

    def _warn_if_depth_saturated(self, inv_depth: torch.Tensor) -> None:
        """Say once (stderr) when the depth network predicts one depth bound at every pixel of the
        batch: its sigmoid saturated, depth gets no gradient and the run cannot recover (seen with
        ``train.automask: false``, which pushes every depth far while the poses are still zero)."""
        if self._saturation_warned:
            return
        net = self.model.depth_net
        for bound, name in ((net.max_depth, "model.max_depth"), (net.min_depth, "model.min_depth")):
            if torch.allclose(inv_depth.detach(), inv_depth.new_tensor(1.0 / bound), rtol=1e-3, atol=0.0):
                self._saturation_warned = True
                print(f"warning: step {self.step}: the depth network predicts {bound:g} m ({name}) at every pixel: "
                      f"its sigmoid saturated, depth gets no gradient and this run will not recover "
                      f"(train.automask: {self.cfg['train']['automask']}, train.lr: {self.cfg['train']['lr']:g})",
                      file=sys.stderr)
                return

    def _tensorboard(self):
        if not self.cfg["train"].get("tensorboard", False):
            return None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except Exception:  # tensorboard not installed: the CSV log is the record
            return None
        return SummaryWriter(str(self.out / "tb"))

    def _log(self, row: dict, writer) -> None:
        path = self.out / "losses.csv"
        new = not path.is_file()
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self._log_fields if not new else LOG_FIELDS, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)
        if writer is not None:
            for k in ("loss", "photometric", "smoothness", "lambda_r", "temperature"):
                writer.add_scalar(k, row[k], row["step"])

    def _existing_log_fields(self) -> tuple:
        """Columns of losses.csv: a log begun by an older version keeps its own on resume."""
        path = self.out / "losses.csv"
        if not path.is_file():
            return LOG_FIELDS
        with open(path, newline="") as f:
            return tuple(next(csv.reader(f), None) or LOG_FIELDS)

    def _trim_log(self) -> None:
        """Drop log rows past the current step (written after the checkpoint we resume from)."""
        path = self.out / "losses.csv"
        if not path.is_file():
            return
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        keep = [r for r in rows if int(r["step"]) <= self.step]
        if len(keep) != len(rows):
            tmp = path.with_name(path.name + ".tmp")
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(keep)
            os.replace(tmp, path)

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        state = {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                 "schedules": self.schedules.state_dict(), "config": _plain(self.cfg),
                 "data": {"epoch": self.epoch, "position": self.position, "world_size": self.world_size},
                 "step": self.step, "rng": _rng_state(), "history": self.history}
        if self.ema is not None:
            state["ema"] = self.ema.state_dict()
        return state

    def save(self, path=None) -> None:
        """Atomic checkpoint (rank 0 only): torch.save to a temporary file, then os.replace."""
        if self.is_main:
            _atomic_save(self.state_dict(), Path(path) if path else self.out / CHECKPOINT)
        if self.distributed:
            torch.distributed.barrier()

    def load(self, path) -> None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"--resume: expected a checkpoint at {path}, got none")
        ck = torch.load(path, map_location="cpu", weights_only=True)
        if ck["data"]["world_size"] != self.world_size:
            raise ConfigError(f"--resume: checkpoint was written with {ck['data']['world_size']} processes, "
                              f"this run has {self.world_size}")
        self.model.load_state_dict(ck["model"])
        self.optimizer.load_state_dict(ck["optimizer"])
        for group, fresh in zip(self.optimizer.param_groups, self.param_groups()):
            group["name"] = fresh["name"]  # a checkpoint before 2026-12-25 named the camera's group "ray_decoder"
        self.schedules.load_state_dict(ck["schedules"])
        if self.ema is not None:
            if "ema" not in ck:
                raise ConfigError(f"--resume: train.ema_decay is set but the checkpoint {path} has no weight average "
                                  "(it was trained without one)")
            self.ema.load_state_dict(ck["ema"])
        self.epoch, self.position = ck["data"]["epoch"], ck["data"]["position"]
        if self.position >= self.per_epoch:
            self.epoch, self.position = self.epoch + 1, 0
        self.step = ck["step"]
        self.history = list(ck.get("history", []))
        _set_rng_state(ck["rng"])


def _collate(items):
    out = {}
    for key in items[0]:
        vals = [it[key] for it in items]
        if isinstance(vals[0], torch.Tensor):
            out[key] = torch.stack(vals)
        elif isinstance(vals[0], np.ndarray):
            out[key] = torch.from_numpy(np.stack(vals))
        else:
            out[key] = vals
    return out


def _plain(obj):
    """Config as plain YAML/JSON types (tuples -> lists)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


def load_checkpoint(path, device=None, average: bool = True):
    """Load a training checkpoint -> ``(model, config)`` for evaluation.

    ``model`` is the :class:`~nrs_lite.model.NRSModel` in eval mode (``predict(image)`` ->
    dict(depth (B,1,H,W) range, rays (B,3,H,W), ...), ``pose(target, context)`` ->
    ``T_ctx_from_tgt``), on ``device`` (default CPU); ``config`` the run's merged config dict
    (``config["model"]`` holds camera_mode, height, width and the data's camera). A run trained with
    ``train.ema_decay`` gives its weight average (``average=False``: the last weights);
    ``model.weights`` says which was loaded (``"average"`` or ``"last"``), from the checkpoint itself.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint: expected a file, got {path} (not found)")
    ck = torch.load(path, map_location="cpu", weights_only=True)
    cfg = ck["config"]
    state = ck["model"]
    averaged = average and "ema" in ck
    if averaged:
        state = {**state, **ck["ema"]["tensors"]}
    model = NRSModel(cfg["model"], true_rays=state.get("true_rays"), true_valid=state.get("true_valid"))
    model.load_state_dict(state)
    model.weights = "average" if averaged else "last"
    model.eval()
    return model.to(device or "cpu"), cfg


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------
def main(argv=None) -> int:
    """``python -m nrs_lite train --config X.yaml [key=value ...] [--resume]``."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m nrs_lite train", description="Self-supervised NRS training.")
    p.add_argument("--config", default=None, help="run config (YAML), merged over configs/default.yaml")
    p.add_argument("--resume", action="store_true", help="continue from <out>/checkpoint.pt")
    p.add_argument("overrides", nargs="*", help="dotted key=value overrides, e.g. train.steps=50")
    args = p.parse_args(argv)
    try:
        cfg = load_config(args.config, args.overrides)
        trainer = Trainer(cfg, resume=args.resume)
        rows = trainer.train()
    except (ConfigError, TrainingCollapsed) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()
    if trainer.is_main and rows:
        print(f"step {rows[-1]['step']}: loss {rows[-1]['loss']:.4f} -> {trainer.out / CHECKPOINT}")
    return 0
