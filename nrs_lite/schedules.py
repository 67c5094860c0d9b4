"""Per-iteration training schedules (paper sec. 4.3-4.4 and implementation details).

* ``lambda_r`` -- weight of the ray residual in ``Q = normalize(Q0 + lambda_r Qr)``: 0 -> 1
  linearly over the first ``ramp_fraction`` of training (paper: the first 10 of 20 epochs).
* temperature ``tau`` of the softmax projection (eq. 10), annealed with
  :class:`nrs_lite.projection.TemperatureSchedule` (unit: a softmax over cosine logits with
  temperature tau acts like a Gaussian angular kernel of width sqrt(tau) radians).
* window -- side of the ``k x k`` patch searched by the projection (patch-based association,
  sec. 4.4), optionally shrinking from ``start`` to ``end`` (always odd).
* coarse -- search on the half-resolution ray surface (sec. 4.4) for the first steps.

All schedules are pure functions of the global step; :class:`TrainingSchedules` bundles them
and its ``state_dict`` stores the step and the settings, so a resumed run continues exactly.
"""

from __future__ import annotations

import dataclasses

from nrs_lite.checks import is_number

__all__ = ["LinearRamp", "WindowSchedule", "CoarseSchedule", "TrainingSchedules", "COARSE_PITCH_RATIO", "SWITCHES"]

#: angular pitch of the half-resolution ray surface (coarse association) over the full-resolution one
COARSE_PITCH_RATIO = 2.0


def _check_fraction(name: str, value: float) -> float:
    value = float(value)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name}: expected a fraction of training in [0,1], got {value}")
    return value


@dataclasses.dataclass
class LinearRamp:
    """``start -> end`` linearly between ``begin_fraction`` and ``end_fraction`` of ``total_steps``.

    Before the ramp the value is ``start``, after it ``end``. ``lambda_r`` uses
    ``LinearRamp(total_steps, 0.0, 1.0, 0.0, 0.5)`` (paper: 0 -> 1 over 10 of 20 epochs).
    """

    total_steps: int
    start: float = 0.0
    end: float = 1.0
    begin_fraction: float = 0.0
    end_fraction: float = 0.5

    def __post_init__(self):
        if int(self.total_steps) < 1:
            raise ValueError(f"total_steps: expected >= 1, got {self.total_steps}")
        _check_fraction("begin_fraction", self.begin_fraction)
        _check_fraction("end_fraction", self.end_fraction)
        if self.end_fraction < self.begin_fraction:
            raise ValueError(f"ramp: expected begin_fraction <= end_fraction, got {self.begin_fraction} > {self.end_fraction}")

    def __call__(self, step: int) -> float:
        a = self.begin_fraction * self.total_steps
        b = self.end_fraction * self.total_steps
        if step <= a:
            return float(self.start)
        if step >= b:
            return float(self.end)
        t = (step - a) / (b - a)
        return float(self.start + t * (self.end - self.start))


@dataclasses.dataclass
class WindowSchedule:
    """Odd window side ``start -> end`` over ``[begin_fraction, end_fraction]``; None = full image."""

    total_steps: int
    start: int | None = 41
    end: int | None = None
    begin_fraction: float = 0.0
    end_fraction: float = 1.0

    def __post_init__(self):
        for name in ("start", "end"):
            v = getattr(self, name)
            if v is not None and (int(v) != v or v < 1 or v % 2 == 0):
                raise ValueError(f"window {name}: expected an odd positive integer or null, got {v}")
        if self.end is None:
            self.end = self.start
        if (self.start is None) != (self.end is None):
            raise ValueError(f"window: start and end must both be integers or both null, got {self.start}, {self.end}")
        self._ramp = LinearRamp(self.total_steps, 0.0, 1.0, self.begin_fraction, self.end_fraction)

    def __call__(self, step: int) -> int | None:
        if self.start is None:
            return None
        k = self.start + self._ramp(step) * (self.end - self.start)
        k = int(round(k))
        return k if k % 2 == 1 else k + (1 if self.end > self.start else -1)


@dataclasses.dataclass
class CoarseSchedule:
    """Half-resolution association (sec. 4.4) while ``step < until_fraction * total_steps``."""

    total_steps: int
    until_fraction: float = 0.0

    def __post_init__(self):
        _check_fraction("coarse until_fraction", self.until_fraction)

    def __call__(self, step: int) -> bool:
        return step < self.until_fraction * self.total_steps


#: switches that turn on at a fraction of training: ``schedules.<name>_from`` -> ``at()[name]``
SWITCHES = ("surface_centers", "mask_match", "radial_analytic")


class TrainingSchedules:
    """All per-step schedules of one run; ``at(step)`` returns their values as a dict.

    Args:
        total_steps: number of optimisation steps of the run.
        lambda_r: dict(start, end, begin_fraction, end_fraction) for :class:`LinearRamp`
            (default 0 -> 1 over the first half, the paper's 10 of 20 epochs).
        temperature: dict for :class:`nrs_lite.projection.TemperatureSchedule`: ``start``/``end``
            temperatures, or ``start_pitches``/``end_pitches`` kernel widths in units of the ray
            field's angular pitch (needs ``pitch``, T = (n * pitch)^2), plus ``fraction`` of
            training to anneal over (default 1.0) and ``kind`` ("geometric", "linear", "cosine"),
            and ``pitch_of``: "template" (or None; widths count ``pitch``) or "surface" (``at()``
            also returns ``pitch_unit`` = ``pitch``, and the model rescales the temperature by
            (pitch of the surface it searches / ``pitch_unit``)^2 at every step).
        window: dict(start, end, begin_fraction, end_fraction) for :class:`WindowSchedule`.
        coarse_until: fraction of training with coarse (half-resolution) association.
        surface_centers_from: fraction of training from which the windows are centred on the learned
            surface (``at()``: ``surface_centers``), see ``model.window_center``.
        mask_match_from: fraction of training from which a candidate mask limits the matches instead
            of the candidates (``at()``: ``mask_match``; ``model.mask_candidates: match`` from then on).
        radial_analytic_from: fraction of training from which a learned radial camera projects in closed
            form (``at()``: ``radial_analytic``; ``model.ray_radial_projection: analytic`` from then on).
        pitch: angular pitch in radians of the template ray field (see ``projection.angular_pitch``).
        ray_temperature_pitches: kernel width (full-resolution pitches) of the ray surface's own
            projection (decoupled ray gradient, :meth:`nrs_lite.model.NRSModel.forward`); ``at()``
            returns it as ``ray_temperature`` (None: one joint projection). A number holds the width;
            a dict(start, end, begin_fraction, end_fraction) ramps it linearly (:class:`LinearRamp`),
            e.g. from a wide kernel to the schedule's own width, where the two projections are the
            joint one again (the decoupled branches settle where the joint loss is stationary only
            when their kernels are equal).

    Temperatures given in pitches are widths in pitches of the ray field actually searched: while
    ``coarse`` is on, that is the half-resolution surface (pitch ``COARSE_PITCH_RATIO`` x ``pitch``),
    so ``at()`` returns ``COARSE_PITCH_RATIO**2`` x the full-resolution temperature. Temperatures
    given directly (``start``/``end``) are returned as they are.
    """

    def __init__(self, total_steps: int, lambda_r: dict | None = None, temperature: dict | None = None,
                 window: dict | None = None, coarse_until: float = 0.0, pitch: float | None = None,
                 ray_temperature_pitches: float | dict | None = None, surface_centers_from: float | None = None,
                 mask_match_from: float | None = None, radial_analytic_from: float | None = None):
        self.total_steps = int(total_steps)
        self.config = {"lambda_r": dict(lambda_r or {}), "temperature": dict(temperature or {}),
                       "window": dict(window or {}), "coarse_until": float(coarse_until),
                       "pitch": None if pitch is None else float(pitch)}
        # switches that turn on at a fraction of training (step, or None when never); the config keeps
        # only the ones that are set, so checkpoints of runs without them still load
        self._switch_steps = {}
        fractions = (surface_centers_from, mask_match_from, radial_analytic_from)
        for name, fraction in zip(SWITCHES, fractions):
            if fraction is not None:
                self.config[f"{name}_from"] = _check_fraction(f"{name}_from", fraction)
                self._switch_steps[name] = self.config[f"{name}_from"] * self.total_steps
        self._ray_width = None  # step -> ray kernel width in pitches
        if ray_temperature_pitches is not None:
            rt = ray_temperature_pitches
            ramp = ray_kernel_ramp(rt)
            if pitch is None or not pitch > 0:
                raise ValueError(f"ray_temperature_pitches: needs the ray field's pitch (> 0 rad), got {pitch}")
            self.config["ray_temperature_pitches"] = float(rt) if not isinstance(rt, dict) else dict(rt)
            self._ray_width = LinearRamp(self.total_steps, **ramp)
        self.lambda_r = LinearRamp(self.total_steps, **self.config["lambda_r"])
        self.window = WindowSchedule(self.total_steps, **self.config["window"])
        self.coarse = CoarseSchedule(self.total_steps, self.config["coarse_until"])
        self.temperature = make_temperature(self.total_steps, self.config["temperature"], pitch)
        # widths in pitches count pitches of the ray field that is searched: the half-resolution
        # surface of the coarse association has twice the pitch, so 4x the temperature (T = width^2)
        self._in_pitches = not ({"start", "end"} & set(self.config["temperature"]))
        pitch_of = self.config["temperature"].get("pitch_of") or "template"
        if pitch_of not in PITCH_OF:
            raise ValueError(f"temperature pitch_of: expected one of {PITCH_OF} (or null), got {pitch_of!r}")
        # pitch_of surface: at() also returns the template pitch the temperature was built on, and the
        # model rescales it to the pitch of the surface it searches (NRSModel.forward)
        self._pitch_unit = self.config["pitch"] if pitch_of == "surface" and self._in_pitches else None
        self.step = 0

    def at(self, step: int | None = None) -> dict:
        """Values at ``step`` (default: the current step): lambda_r, temperature, window, coarse,
        ray_temperature, pitch_unit, surface_centers, mask_match, radial_analytic."""
        s = self.step if step is None else int(step)
        coarse = self.coarse(s)
        temperature = float(self.temperature(s))
        if coarse and self._in_pitches:
            temperature *= COARSE_PITCH_RATIO ** 2
        ray_temperature = None
        if self._ray_width is not None:
            from nrs_lite.projection import temperature_for_width

            ray_temperature = float(temperature_for_width(self._ray_width(s) * self.config["pitch"]))
        return {"lambda_r": self.lambda_r(s), "temperature": temperature,
                "window": self.window(s), "coarse": coarse, "ray_temperature": ray_temperature,
                "pitch_unit": self._pitch_unit,
                **{name: name in self._switch_steps and s >= self._switch_steps[name]
                   for name in SWITCHES}}

    def advance(self) -> None:
        """Move to the next optimisation step."""
        self.step += 1

    def state_dict(self) -> dict:
        return {"step": self.step, "total_steps": self.total_steps, "config": self.config}

    def load_state_dict(self, state: dict) -> None:
        if state["total_steps"] != self.total_steps or state["config"] != self.config:
            raise ValueError(f"schedules: checkpoint settings differ from this run's "
                             f"({state['total_steps']} steps, {state['config']} vs {self.total_steps}, {self.config})")
        self.step = int(state["step"])


_RAY_KERNEL_KEYS = {"start", "end", "begin_fraction", "end_fraction"}


def ray_kernel_ramp(spec) -> dict:
    """``schedules.ray_temperature_pitches`` (a width > 0, or a dict of ``_RAY_KERNEL_KEYS`` with widths
    > 0) -> :class:`LinearRamp` keyword arguments of the width in pitches; ValueError (one line) else."""
    ramp = dict(spec) if isinstance(spec, dict) else {"start": spec, "end": spec}
    ramp.setdefault("end", ramp.get("start"))
    widths = (ramp.get("start"), ramp["end"])
    if set(ramp) - _RAY_KERNEL_KEYS or not all(
            is_number(w) and w > 0 for w in widths):
        raise ValueError(f"ray_temperature_pitches: expected null, a width > 0 or a dict of "
                         f"{sorted(_RAY_KERNEL_KEYS)} with widths > 0, got {spec!r}")
    return {k: float(v) for k, v in ramp.items()}
_TEMPERATURE_KEYS = {"start", "end", "start_pitches", "end_pitches", "fraction", "kind", "pitch_of"}
PITCH_OF = ("template", "surface")


def make_temperature(total_steps: int, cfg: dict, pitch: float | None = None):
    """``projection.TemperatureSchedule`` from a config dict (see :class:`TrainingSchedules`)."""
    from nrs_lite.projection import TemperatureSchedule, temperature_for_width

    unknown = set(cfg) - _TEMPERATURE_KEYS
    if unknown:
        raise ValueError(f"temperature: unknown keys {sorted(unknown)}, expected some of {sorted(_TEMPERATURE_KEYS)}")
    cfg = {k: v for k, v in cfg.items() if k != "pitch_of"}  # (read by TrainingSchedules)
    fraction = _check_fraction("temperature fraction", cfg.get("fraction", 1.0))
    steps = max(1, int(round(fraction * total_steps)))
    kind = cfg.get("kind", "geometric")
    if "start" in cfg or "end" in cfg:
        return TemperatureSchedule(cfg.get("start", 1e-3), cfg.get("end", cfg.get("start", 1e-3)), steps, kind)
    if pitch is None or not pitch > 0:
        raise ValueError(f"temperature in pitches needs the ray field's angular pitch (> 0 rad), got {pitch}")
    start = temperature_for_width(float(cfg.get("start_pitches", 2.0)) * pitch)
    end = temperature_for_width(float(cfg.get("end_pitches", 0.2)) * pitch)
    return TemperatureSchedule(start, end, steps, kind)
