"""Projection onto a ray surface: the hard argmax (paper eq. 8/9) and its softmax relaxation (eq. 10).

A ray surface is a map of unit rays ``Q`` (B,3,H,W) of a *central* camera whose centre is the
origin (``S = 0``, paper sec. 4.2), in the OpenCV camera frame (x right, y down, z forward).
A 3D point ``P`` in that camera's frame projects to the pixel whose ray is most aligned with the
direction ``P / |P|``:

* eq. 8/9 (:func:`argmax_project`): ``i* = argmax_i <Q_i, P/|P|>`` -- exact but not
  differentiable;
* eq. 10 (:func:`softmax_project`): ``uv = sum_i softmax_i(<Q_i, P/|P|> / tau) * (u_i, v_i)`` --
  differentiable w.r.t. the points (depth, pose) and the rays.

The search runs either over the whole context image (``window=None``) or over a ``k x k``
window (paper sec. 4.3, "patch-based data association") centred on each target pixel's own
location or on a given ``center`` map (e.g. the template/pinhole projection). Candidates outside
the image or masked by ``ray_mask`` are excluded (their logit is ``-inf``).

Memory. The windowed op never builds the ``[B,3,H,W,K]`` candidate tensor of the original
release: it streams over window rows (shifted views of the padded ray map, or one gather per
chunk when a ``center`` is given) with an online softmax (running max, running sum, running
expected ``u, v``), and a custom :class:`torch.autograd.Function` whose backward recomputes the
logits chunk by chunk, saving only its inputs and four (B,H,W) maps. Full search streams the
same way over chunks of target pixels (its cosines come from one matrix product per chunk).

Precision. Rays and point directions are normalised, and the windowed op evaluates the cosine as
``<Q, r> = 1 - |r - Q|^2 / 2`` (exact for unit vectors): a float32 cosine near 1 only resolves
~6e-8, which at tau ~ 1e-6 (fine annealing at 192x640) would already be 0.06 logit units of noise.
Logits are computed in float32 (float64 stays float64), even under ``torch.autocast``.

Temperature. With unit vectors ``<Q, r> = cos(theta) ~ 1 - theta^2 / 2``, so
``exp(cos(theta) / T) ~ exp(-theta^2 / (2 T))``: a softmax with temperature ``T`` is a Gaussian
angular kernel of width ``sqrt(T)`` radians (:func:`angular_width`). Compare that width with the
ray field's angular pitch (:func:`angular_pitch`, the angle between neighbouring pixels' rays):
below ~0.3 pitch the softmax is practically an argmax (sub-pixel only between two rays),
above ~2 pitches it blurs over several pixels. :class:`TemperatureSchedule` anneals between the two.
"""

from __future__ import annotations

import math
from contextlib import nullcontext

import torch
import torch.nn.functional as F

from nrs_lite.cameras import unit

__all__ = [
    "softmax_project",
    "argmax_project",
    "surface_center",
    "angular_width",
    "temperature_for_width",
    "angular_pitch",
    "TemperatureSchedule",
    "FOV_TOLERANCE_PITCHES",
]

#: a point is inside the ray surface's field of view when its best-matching ray is within this
#: many angular pitches (median angle between neighbouring rays) of its direction.
FOV_TOLERANCE_PITCHES = 2.0

# elements (candidates x target pixels x batch) per chunk of the streaming loops
_CHUNK_ELEMENTS = 1 << 21


# --------------------------------------------------------------------------------------------
# temperature helpers
# --------------------------------------------------------------------------------------------
def angular_width(temperature):
    """Angular width ``sqrt(T)`` in radians of the kernel of a cosine softmax with temperature T.

    ``exp(cos(theta) / T)`` is, up to a constant, ``exp(-theta^2 / (2 T))`` for small ``theta``
    (eq. 10 with unit rays): a Gaussian of standard deviation ``sqrt(T)`` radians.
    Accepts a float (returns a float) or a tensor.
    """
    if isinstance(temperature, torch.Tensor):
        return temperature.sqrt()
    if temperature < 0:
        raise ValueError(f"temperature must be >= 0, got {temperature}")
    return math.sqrt(temperature)


def temperature_for_width(width_rad):
    """Inverse of :func:`angular_width`: the temperature ``width^2`` whose kernel is ``width_rad`` wide."""
    if isinstance(width_rad, torch.Tensor):
        return width_rad.square()
    if width_rad < 0:
        raise ValueError(f"angular width must be >= 0 rad, got {width_rad}")
    return float(width_rad) ** 2


def angular_pitch(rays, ray_mask=None):
    """Median angle (radians) between horizontally and vertically neighbouring rays: (B,) tensor.

    ``rays`` (B,3,H,W) unit rays; ``ray_mask`` (B,1,H,W) bool restricts to valid rays (a pair
    counts when both rays are valid). Angles use ``atan2(|a x b|, a . b)``, accurate for the tiny
    angles of neighbouring pixels.
    """
    _check_map("rays", rays)
    B, _, H, W = rays.shape
    if H < 2 and W < 2:
        raise ValueError(f"angular_pitch needs at least 2 pixels, got rays of shape {tuple(rays.shape)}")
    q = unit(rays.detach())
    mask = _check_mask(ray_mask, rays)
    angles, pairs = [], []
    for a, c, ma, mc in ((q[..., 1:], q[..., :-1], mask[..., 1:], mask[..., :-1]),      # horizontal
                         (q[..., 1:, :], q[..., :-1, :], mask[..., 1:, :], mask[..., :-1, :])):  # vertical
        if a.numel():
            cross = torch.linalg.cross(a, c, dim=1)
            angles.append(torch.atan2((cross * cross).sum(1).sqrt(), (a * c).sum(1)).flatten(1))
            pairs.append((ma & mc)[:, 0].flatten(1))
    angles, pairs = torch.cat(angles, 1), torch.cat(pairs, 1)
    pitches = [ang[ok].median() if ok.any() else ang.new_tensor(float("nan")) for ang, ok in zip(angles, pairs)]
    return torch.stack(pitches)


class TemperatureSchedule:
    """Anneal the softmax temperature (eq. 10) from ``start`` to ``end`` over ``steps`` steps.

    ``start`` and ``end`` are temperatures (unitless: the divisor of the cosine logits). Think of
    them as angular widths: ``T = width_rad^2`` (:func:`temperature_for_width`), e.g. for a
    192x640 pinhole with f = W/2 the pitch is ~0.18 deg, and 2 pitches -> 0.2 pitch is
    0.36 deg -> 0.036 deg, i.e. T = 3.9e-5 -> 3.9e-7. Use :meth:`from_pitch` to build it from a ray
    field, and :meth:`width_deg` to read the width in degrees.

    ``kind="geometric"`` interpolates ``log T`` linearly (the width shrinks by the same factor
    every step); ``"linear"`` interpolates ``T``; ``"cosine"`` follows a half cosine in ``log T``.
    Steps before 0 give ``start``, steps past ``steps`` give ``end``.
    """

    KINDS = ("geometric", "linear", "cosine")

    def __init__(self, start, end, steps, kind="geometric"):
        if not (start > 0 and end > 0):
            raise ValueError(f"temperatures must be > 0, got start={start}, end={end}")
        if int(steps) != steps or steps < 1:
            raise ValueError(f"steps must be a positive integer, got {steps!r}")
        if kind not in self.KINDS:
            raise ValueError(f"kind must be one of {self.KINDS}, got {kind!r}")
        self.start, self.end, self.steps, self.kind = float(start), float(end), int(steps), kind

    @classmethod
    def from_pitch(cls, rays, steps, start_pitches=2.0, end_pitches=0.2, kind="geometric"):
        """Schedule whose kernel width goes from ``start_pitches`` to ``end_pitches`` ray pitches."""
        pitch = float(angular_pitch(rays).nanmedian())
        return cls(temperature_for_width(start_pitches * pitch), temperature_for_width(end_pitches * pitch), steps, kind)

    def __call__(self, step):
        t = min(max(float(step) / self.steps, 0.0), 1.0)
        if self.kind == "linear":
            return self.start + t * (self.end - self.start)
        if self.kind == "cosine":
            t = 0.5 - 0.5 * math.cos(math.pi * t)
        return math.exp(math.log(self.start) + t * (math.log(self.end) - math.log(self.start)))

    def width_deg(self, step):
        """Angular kernel width in degrees at ``step``."""
        return math.degrees(angular_width(self(step)))

    def __repr__(self):
        return (f"TemperatureSchedule(start={self.start:.3g}, end={self.end:.3g}, steps={self.steps}, "
                f"kind={self.kind!r}; width {self.width_deg(0):.3g} -> {self.width_deg(self.steps):.3g} deg)")


# --------------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------------
def _check_map(name, x):
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor of shape (B,3,H,W), got {type(x).__name__}")
    if x.dim() != 4 or x.shape[1] != 3:
        raise ValueError(f"{name} must have shape (B,3,H,W), got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating point tensor, got dtype {x.dtype}")


def _check_mask(ray_mask, rays):
    B, _, H, W = rays.shape
    if ray_mask is None:
        return torch.ones(B, 1, H, W, dtype=torch.bool, device=rays.device)
    if not isinstance(ray_mask, torch.Tensor):
        raise TypeError(f"ray_mask must be a bool tensor of shape (B,1,H,W), got {type(ray_mask).__name__}")
    if ray_mask.dim() != 4 or ray_mask.shape[1] != 1 or ray_mask.shape[2:] != (H, W) or ray_mask.shape[0] not in (1, B):
        raise ValueError(f"ray_mask must have shape ({B},1,{H},{W}), got {tuple(ray_mask.shape)}")
    return ray_mask.to(device=rays.device, dtype=torch.bool).expand(B, 1, H, W)


def _prepare(points, rays, temperature, window, center, ray_mask, need_temperature=True):
    """Validate inputs; return (r unit directions, point norms ok, rays, mask, tau (B,), center, dtype)."""
    _check_map("points", points)
    _check_map("rays", rays)
    B, _, H, W = points.shape
    if rays.shape[2:] != (H, W) or rays.shape[0] not in (1, B):
        raise ValueError(f"rays must have shape ({B},3,{H},{W}) or (1,3,{H},{W}) like points, got {tuple(rays.shape)}")
    if rays.device != points.device:
        raise ValueError(f"points and rays must be on the same device, got {points.device} and {rays.device}")
    dtype = torch.float64 if torch.float64 in (points.dtype, rays.dtype) else torch.float32
    if window is not None:
        if isinstance(window, bool) or int(window) != window or window < 1 or window % 2 == 0:
            raise ValueError(f"window must be a positive odd integer (or None for full search), got {window!r}")
        window = int(window)
        if window > 2 * max(H, W) - 1:
            raise ValueError(f"window {window} is larger than the image ({H}x{W}) needs (at most {2 * max(H, W) - 1}); use window=None for full search")
    if center is not None:
        if window is None:
            raise ValueError("center only makes sense with a window; got center with window=None")
        if not isinstance(center, torch.Tensor) or center.shape != (B, H, W, 2) and center.shape != (1, H, W, 2):
            got = tuple(center.shape) if isinstance(center, torch.Tensor) else type(center).__name__
            raise ValueError(f"center must be pixel coordinates of shape ({B},{H},{W},2), got {got}")
        center = center.detach().to(device=points.device).expand(B, H, W, 2)
    mask = _check_mask(ray_mask, rays)
    tau = None
    if need_temperature:
        tau = torch.as_tensor(temperature, dtype=dtype, device=points.device).detach()
        if tau.dim() > 1 or (tau.dim() == 1 and tau.shape[0] not in (1, B)):
            raise ValueError(f"temperature must be a float, a scalar tensor or shape ({B},), got shape {tuple(tau.shape)}")
        if not bool(torch.isfinite(tau).all()) or not bool((tau > 0).all()):
            raise ValueError(f"temperature must be finite and > 0, got {tau.tolist()}")
        tau = tau.reshape(-1).expand(B).contiguous()
    pts = points.to(dtype)
    norm = (pts * pts).sum(1, keepdim=True).sqrt()  # faster than Tensor.norm on a (B,3,H,W) map
    ok = torch.isfinite(pts).all(1) & (norm[:, 0] > 0)
    r = pts / norm.clamp_min(torch.finfo(dtype).tiny)
    r = torch.where(ok[:, None], r, torch.zeros_like(r))
    q = unit(rays.to(dtype)).expand(B, 3, H, W)
    return r, ok, q, mask, tau, window, center, dtype


def _half_chord(r, q_channels, bias):
    """cos - 1 = -|r - q|^2 / 2 for unit r, q, as a fresh contiguous (B,rows,k,H,W) tensor (+ bias).

    The squared chord keeps full relative precision for nearby directions, where a float32 cosine
    near 1 only resolves ~6e-8 (that is 0.06 logit units at T = 1e-6, i.e. noisy weights).
    """
    shape = q_channels[0].shape
    e, t = r.new_empty(shape), r.new_empty(shape)
    torch.sub(r[:, 0, None, None], q_channels[0], out=e).square_()
    for ch in (1, 2):
        torch.sub(r[:, ch, None, None], q_channels[ch], out=t)
        e.addcmul_(t, t)
    if bias is None:
        return e.mul_(-0.5)
    return torch.add(bias, e, alpha=-0.5, out=e)


def _exp_logits(x):
    """exp of shifted logits (<= 0), in place. Logits below -60 are clamped first: exp(-60) ~ 1e-26
    is nothing next to the best candidate's weight 1, and exp of large negative (or -inf) inputs
    runs ~20x slower on CPU (denormal / out-of-range paths). Excluded candidates (-inf) thus weigh
    1e-26 instead of 0; pixels with no valid candidate are detected from the running max instead.
    """
    return x.clamp_(min=-60.0).exp_()


# --------------------------------------------------------------------------------------------
# windowed streaming: candidate providers
# --------------------------------------------------------------------------------------------
# A chunk is a range [d0, d1) of window rows; its candidates are laid out (B, rows, k, H, W) so
# that every elementwise op and reduction runs over contiguous target pixels. Coordinates are
# kept relative to the window centre: u_i = cx + dx_i, v_i = cy + dy_i.
class _Window:
    def __init__(self, B, H, W, k, dtype, device, chunk):
        self.B, self.H, self.W, self.k, self.rad = B, H, W, k, k // 2
        rows = chunk or max(1, _CHUNK_ELEMENTS // (k * B * H * W))
        self.chunks = [(d0, min(d0 + rows, k)) for d0 in range(0, k, rows)]
        offs = torch.arange(-self.rad, self.rad + 1, device=device, dtype=dtype)
        dy, dx = torch.meshgrid(offs, offs, indexing="ij")
        # rows [1, dx, dy] per candidate, row-major over the k x k window
        self.offs = torch.stack([torch.ones_like(dx), dx, dy]).reshape(3, k * k)
        self.local_index = torch.arange(k * k, device=device, dtype=dtype)

    def chunk_offsets(self, c):
        return self.offs[:, c[0] * self.k:c[1] * self.k]


class _ShiftWindow(_Window):
    """Window centred on each target pixel: candidates are shifted views of the padded ray map."""

    def __init__(self, q, mask, k, chunk):
        B, _, H, W = q.shape
        super().__init__(B, H, W, k, q.dtype, q.device, chunk)
        rad = self.rad
        # rays plus a channel of ones (it sums g in the same pass as g * Q, see _WindowSoftmax)
        self.q_pad = F.pad(torch.cat([q, torch.ones_like(q[:, :1])], 1), (rad, rad, rad, rad))
        bias = torch.zeros(mask.shape, dtype=q.dtype, device=q.device).masked_fill(~mask, -math.inf)
        self.bias_pad = F.pad(bias, (rad, rad, rad, rad), value=-math.inf)
        # [b, c, dy, dx, y, x] = pad[b, c, y + dy, x + dx]  (views, no copy)
        self.q_view = self.q_pad.unfold(2, H, 1).unfold(3, W, 1)
        self.bias_view = self.bias_pad.unfold(2, H, 1).unfold(3, W, 1)[:, 0]

    def cos(self, r, c):
        """cos - 1 = -|r - Q|^2 / 2 (B,rows,k,H,W), -inf for excluded candidates."""
        qv = self.q_view[:, :, c[0]:c[1]]
        return _half_chord(r, [qv[:, ch] for ch in range(3)], self.bias_view[:, c[0]:c[1]])

    def grad_r(self, g, c):
        """sum over the chunk's candidates of g_i * [Q_i, 1], (B,4,H,W)."""
        out = self.q_pad.new_zeros((self.B, 4, self.H, self.W))
        for i, dy in enumerate(range(c[0], c[1])):
            for dx in range(self.k):
                out.addcmul_(self.q_view[:, :, dy, dx], g[:, i, dx, None])
        return out

    def new_grad_q(self):
        return torch.zeros_like(self.q_pad)

    def add_grad_q(self, acc, g, r4, c):
        """acc[:, :, y+dy, x+dx] += g[:, dy, dx, y, x] * [r, 1][:, :, y, x]: one shifted slice per offset."""
        H, W = self.H, self.W
        for i, dy in enumerate(range(c[0], c[1])):
            for dx in range(self.k):
                acc[:, :, dy:dy + H, dx:dx + W].addcmul_(r4, g[:, i, dx, None])

    def finish_grad_q(self, acc):
        rad = self.rad
        return acc[:, :, rad:rad + self.H, rad:rad + self.W]


def _round_center(center):
    """Nearest-pixel window centres (B,H,W) int64 cx, cy; non-finite centres land far outside."""
    c = torch.nan_to_num(center.to(torch.float64), nan=-1e9, posinf=1e9, neginf=-1e9).clamp(-1e9, 1e9)
    c = torch.round(c).to(torch.int64)
    return c[..., 0], c[..., 1]


class _GatherWindow(_Window):
    """Window centred on ``center`` (rounded): one gather of the chunk's candidate rays.

    Each candidate is gathered once per chunk as [Q, 1, bias] (bias 0 for valid rays, -inf for
    masked ones) with ``index_select`` on a flat index; the backward reuses the chunk's gather
    for the logits, grad_r and grad_q.
    """

    def __init__(self, q, mask, k, center, chunk):
        B, _, H, W = q.shape
        super().__init__(B, H, W, k, q.dtype, q.device, chunk)
        bias = torch.zeros_like(q[:, :1]).masked_fill(~mask.reshape(B, 1, H, W), -math.inf)
        self.q_planar = torch.cat([q, torch.ones_like(q[:, :1]), bias], 1).permute(1, 0, 2, 3).reshape(5, B * H * W)
        cx, cy = _round_center(center)
        self.cx, self.cy = cx[:, None, None], cy[:, None, None]  # (B,1,1,H,W)
        self.base = (torch.arange(B, device=q.device) * (H * W)).view(B, 1, 1, 1, 1)
        self.ar = torch.arange(-self.rad, self.rad + 1, device=q.device)
        self._last = None

    def _gather(self, c):
        """(flat index, inside, candidates (5,B,rows,k,H,W)) of chunk ``c``, cached for the next call."""
        if self._last is not None and self._last[0] == c:
            return self._last[1:]
        x = self.cx + self.ar.view(1, 1, -1, 1, 1)
        y = self.cy + self.ar[c[0]:c[1]].view(1, -1, 1, 1, 1)
        inside = (x >= 0) & (x < self.W) & (y >= 0) & (y < self.H)
        idx = (self.base + y.clamp(0, self.H - 1) * self.W + x.clamp(0, self.W - 1)).reshape(-1)
        # one 1-D gather per channel: several times faster on CPU than index_select along dim 1 of (5, N)
        cand = self.q_planar.new_empty((5, idx.numel()))
        for ch in range(5):
            torch.index_select(self.q_planar[ch], 0, idx, out=cand[ch])
        cand = cand.view(5, *inside.shape)
        self._last = (c, idx, inside, cand)
        return idx, inside, cand

    def cos(self, r, c):
        _, inside, cand = self._gather(c)
        return _half_chord(r, cand, cand[4]).masked_fill_(~inside, -math.inf)

    def grad_r(self, g, c):
        _, _, cand = self._gather(c)
        return torch.stack([(g * cand[ch]).sum((1, 2)) for ch in range(4)], 1)

    def new_grad_q(self):
        return torch.zeros_like(self.q_planar[:4])

    def add_grad_q(self, acc, g, r4, c):
        idx, _, _ = self._gather(c)
        # (4,B,rows,k,H,W); a contiguous (4,B,H,W) factor keeps the product contiguous, so the
        # reshape below is a view (a permuted one made it copy the whole chunk)
        contrib = r4.transpose(0, 1).contiguous()[:, :, None, None] * g[None]
        acc.index_add_(1, idx, contrib.reshape(4, -1))

    def finish_grad_q(self, acc):
        return acc.view(4, self.B, self.H, self.W).permute(1, 0, 2, 3)


def _window_provider(q, mask, k, center, chunk):
    return _ShiftWindow(q, mask, k, chunk) if center is None else _GatherWindow(q, mask, k, center, chunk)


def _stream_forward(provider, r, tau):
    """Online softmax over window chunks (eq. 10).

    ``provider.cos`` gives cos - 1 (-inf for excluded candidates). Returns m (best cos - 1),
    s (sum of exp((cos - 1 - m)/tau)), U, V (expected offset from the window centre), the best
    candidate's window index and whether any candidate was valid; all (B,H,W).
    """
    B, _, H, W = r.shape
    m = r.new_full((B, H * W), -math.inf)
    sums = r.new_zeros((B, 3, H * W))  # running [s, s*dx, s*dy]
    best = torch.zeros((B, H * W), dtype=torch.int64, device=r.device)
    inv_tau = (1.0 / tau).view(B, 1, 1)
    for c in provider.chunks:
        cos = provider.cos(r, c).view(B, -1, H * W)
        n = cos.shape[1]
        cmax = cos.amax(1, keepdim=True)
        # index of the best candidate (the last one on ties); amax + where is ~3x faster than max(dim)
        carg = torch.where(cos >= cmax, provider.local_index[:n].view(1, n, 1), -1.0).amax(1).long()
        cmax = cmax[:, 0]
        best = torch.where(cmax > m, carg + c[0] * provider.k, best)
        m_new = torch.maximum(m, cmax)
        m_safe = torch.where(torch.isfinite(m_new), m_new, torch.zeros_like(m_new))
        scale = torch.exp((m - m_safe) * inv_tau[:, 0])
        w = _exp_logits(cos.sub_(m_safe[:, None]).mul_(inv_tau))
        sums = sums * scale[:, None] + torch.matmul(provider.chunk_offsets(c), w)
        m = m_new
    has = torch.isfinite(m)
    s = torch.where(has, sums[:, 0], torch.ones_like(sums[:, 0]))
    view = lambda x: x.view(B, H, W)  # noqa: E731
    return view(m), view(s), view(sums[:, 1] / s), view(sums[:, 2] / s), view(best), view(has)


class _WindowSoftmax(torch.autograd.Function):
    """Windowed eq. 10 with a streaming backward that recomputes the logits chunk by chunk.

    Saved for backward: the inputs and the (B,H,W) maps m, s, U, V (no candidate tensors).
    With p_i = softmax_i and (U, V) = sum_i p_i (dx_i, dy_i):  d(U, V)/d cos_i = p_i (dx_i - U, dy_i - V) / tau.
    """

    @staticmethod
    def forward(ctx, r, q, mask, tau, center, k, chunk):
        provider = _window_provider(q, mask, k, center, chunk)
        m, s, U, V, best, has = _stream_forward(provider, r, tau)
        ctx.save_for_backward(r, q, mask, tau, center, m, s, U, V)
        ctx.k, ctx.chunk = k, chunk
        ctx.mark_non_differentiable(m, best, has)
        return U, V, m, best, has

    @staticmethod
    def backward(ctx, gU, gV, _gm, _gbest, _ghas):
        r, q, mask, tau, center, m, s, U, V = ctx.saved_tensors
        B, _, H, W = r.shape
        provider = _window_provider(q, mask, ctx.k, center, ctx.chunk)
        m_safe = torch.where(torch.isfinite(m), m, torch.zeros_like(m)).view(B, 1, H * W)
        inv_tau = (1.0 / tau).view(B, 1, 1)
        # g_i = p_i / tau * (gU (dx_i - U) + gV (dy_i - V)) = w_i * [1, dx_i, dy_i] . coef
        coef = torch.stack([-(gU * U + gV * V), gU, gV], 1).view(B, 3, H * W) * inv_tau / s.view(B, 1, H * W)
        # logit_i = (cos_i - 1) / tau = -|r - Q_i|^2 / (2 tau):  d/dr = (Q_i - r) / tau,  d/dQ_i = (r - Q_i) / tau
        grad_r = r.new_zeros((B, 4, H, W)) if ctx.needs_input_grad[0] else None
        grad_q = provider.new_grad_q() if ctx.needs_input_grad[1] else None
        r4 = torch.cat([r, torch.ones_like(r[:, :1])], 1)
        for c in provider.chunks:
            cos = provider.cos(r, c)
            shape = cos.shape
            w = _exp_logits(cos.view(B, -1, H * W).sub_(m_safe).mul_(inv_tau))
            g = w.mul_(torch.matmul(provider.chunk_offsets(c).T, coef)).view(shape)
            if grad_r is not None:
                grad_r += provider.grad_r(g, c)
            if grad_q is not None:
                provider.add_grad_q(grad_q, g, r4, c)
        if grad_r is not None:  # sum_i g_i Q_i - r sum_i g_i
            grad_r = grad_r[:, :3] - r * grad_r[:, 3:]
        if grad_q is not None:  # sum_{i -> Q} g_i r - Q sum_{i -> Q} g_i
            grad_q = provider.finish_grad_q(grad_q)
            grad_q = grad_q[:, :3] - q * grad_q[:, 3:]
        return grad_r, grad_q, None, None, None, None, None


# --------------------------------------------------------------------------------------------
# full search streaming (chunks of target pixels)
# --------------------------------------------------------------------------------------------
def _full_chunks(B, N, chunk):
    n = chunk or max(1, _CHUNK_ELEMENTS // max(1, B * N))
    return [(i, min(i + n, N)) for i in range(0, N, n)]


def _full_cos(r_flat, q_flat, mask_flat, i0, i1):
    cos = torch.bmm(r_flat[:, i0:i1], q_flat)  # (B,n,N)
    return cos.masked_fill(~mask_flat[:, None, :], -math.inf)


class _FullSoftmax(torch.autograd.Function):
    """Full-search eq. 10 over all HW context rays, chunked over target pixels."""

    @staticmethod
    def forward(ctx, r, q, mask, tau, uu, vv, chunk):
        B, _, H, W = r.shape
        N = H * W
        r_flat = r.reshape(B, 3, N).transpose(1, 2)  # (B,N,3)
        q_flat = q.reshape(B, 3, N)
        mask_flat = mask.reshape(B, N)
        t3 = tau.view(-1, 1, 1)
        outs = [[] for _ in range(5)]
        for i0, i1 in _full_chunks(B, N, chunk):
            cos = _full_cos(r_flat, q_flat, mask_flat, i0, i1)
            m, arg = cos.max(-1)
            m_safe = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
            w = _exp_logits((cos - m_safe[..., None]) / t3)
            s = w.sum(-1)
            for lst, val in zip(outs, (m, s, (w @ uu[:, :, None])[..., 0] / s, (w @ vv[:, :, None])[..., 0] / s, arg)):
                lst.append(val)
        m, s, U, V, best = (torch.cat(x, 1).view(B, H, W) for x in outs)
        ctx.save_for_backward(r, q, mask, tau, uu, vv, m, s, U, V)
        ctx.chunk = chunk
        has = torch.isfinite(m)
        ctx.mark_non_differentiable(m, best, has)
        return U, V, m, best, has

    @staticmethod
    def backward(ctx, gU, gV, _gm, _gb, _gh):
        r, q, mask, tau, uu, vv, m, s, U, V = ctx.saved_tensors
        B, _, H, W = r.shape
        N = H * W
        r_flat = r.reshape(B, 3, N).transpose(1, 2)
        q_flat = q.reshape(B, 3, N)
        mask_flat = mask.reshape(B, N)
        m, s, U, V, gU, gV = (x.reshape(B, N, 1) for x in (m, s, U, V, gU, gV))
        m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
        t3 = tau.view(-1, 1, 1)
        grad_r = torch.zeros_like(r_flat)
        grad_q = torch.zeros_like(q_flat)
        for i0, i1 in _full_chunks(B, N, ctx.chunk):
            cos = _full_cos(r_flat, q_flat, mask_flat, i0, i1)
            p = _exp_logits((cos - m[:, i0:i1]) / t3) / s[:, i0:i1]
            g = p * (gU[:, i0:i1] * (uu[:, None, :] - U[:, i0:i1]) + gV[:, i0:i1] * (vv[:, None, :] - V[:, i0:i1])) / t3
            grad_r[:, i0:i1] = torch.bmm(g, q_flat.transpose(1, 2))
            grad_q += torch.bmm(r_flat[:, i0:i1].transpose(1, 2), g)
        return (grad_r.transpose(1, 2).reshape(B, 3, H, W), grad_q.reshape(B, 3, H, W),
                None, None, None, None, None)


# --------------------------------------------------------------------------------------------
# public ops
# --------------------------------------------------------------------------------------------
def _pixel_grid(B, H, W, dtype, device):
    uu = torch.arange(W, dtype=dtype, device=device).repeat(H)
    vv = torch.arange(H, dtype=dtype, device=device).repeat_interleave(W)
    return uu.expand(B, -1).contiguous(), vv.expand(B, -1).contiguous()


def _no_autocast(device):
    if device.type in ("cuda", "cpu"):
        return torch.autocast(device_type=device.type, enabled=False)
    return nullcontext()


def _softmax_core(r, ok, q, mask, tau, window, center, chunk):
    """uv (B,H,W,2) and valid (B,H,W) at the resolution of ``r``."""
    B, _, H, W = r.shape
    if window is None:
        uu, vv = _pixel_grid(B, H, W, r.dtype, r.device)
        U, V, m, best, has = _FullSoftmax.apply(r, q, mask, tau, uu, vv, chunk)
        m = m - 1  # best cos - 1, like the windowed op
        bx, by = best % W, best // W
        on_border = torch.zeros_like(has)
    else:
        U, V, m, best, has = _WindowSoftmax.apply(r, q, mask, tau, center, window, chunk)
        rad = window // 2
        dy, dx = best // window - rad, best % window - rad
        on_border = (dy.abs() == rad) | (dx.abs() == rad) if rad > 0 else torch.zeros_like(has)
        if center is None:
            cx = torch.arange(W, device=r.device).view(1, 1, W).expand(B, H, W)
            cy = torch.arange(H, device=r.device).view(1, H, 1).expand(B, H, W)
        else:
            cx, cy = _round_center(center)
        bx, by = cx + dx, cy + dy
        # U, V are offsets from the window centre; no valid candidate: the centre (clamped to the
        # image, no gradient), flagged invalid
        U = torch.where(has, U + cx.to(r.dtype), cx.clamp(0, W - 1).to(r.dtype))
        V = torch.where(has, V + cy.to(r.dtype), cy.clamp(0, H - 1).to(r.dtype))
    # the best ray on the image edge: the true match may lie outside the image
    on_border = on_border | (bx <= 0) | (bx >= W - 1) | (by <= 0) | (by >= H - 1)
    pitch = torch.nan_to_num(angular_pitch(q, mask), nan=math.pi)
    # best cos - 1 >= cos(tol) - 1 = -2 sin^2(tol / 2)
    tol = (FOV_TOLERANCE_PITCHES * pitch).clamp(max=math.pi)
    valid = has & ok & ~on_border & (m >= -2 * torch.sin(tol / 2).square().view(B, 1, 1))
    return torch.stack([U, V], dim=-1), valid


def softmax_project(points, rays, temperature, window=None, center=None, *, ray_mask=None,
                    return_valid=False, coarse=False, chunk=None):
    """Differentiable projection onto a ray surface, paper eq. 10 (softmax relaxation of eq. 8/9).

    ``uv_j = sum_i softmax_i(<Q_i, P_j/|P_j|> / tau) * (u_i, v_i)`` where ``Q_i`` are the context
    camera's unit rays (OpenCV frame, camera centre S = 0) and ``P_j`` the points in that frame.

    Args:
        points: (B,3,H,W) 3D points in the context camera frame (one per target pixel).
        rays: (B,3,H,W) or (1,3,H,W) rays of the context camera (normalised here: only their
            directions matter; gradients flow through the normalisation).
        temperature: ``tau`` > 0, float, scalar tensor or (B,). Kernel width ``sqrt(tau)`` rad
            (:func:`angular_width`). Logits are computed in float32 (float64 inputs stay float64),
            also under ``torch.autocast``; the running max is subtracted so tau down to 1e-8 is finite.
        window: None searches all HW context pixels (chunked over target pixels); an odd ``k``
            searches a k x k window (paper sec. 4.3, 41 in the paper).
        center: (B,H,W,2) pixel coordinates (u, v) the windows are centred on (rounded to the nearest
            pixel), e.g. the template/pinhole projection; None centres each window on the target
            pixel's own location (the paper).
        ray_mask: (B,1,H,W) bool; False rays are never candidates.
        return_valid: also return ``valid`` (B,H,W) bool: False for zero-norm/non-finite points,
            points outside the ray field's field of view (best cosine below
            ``cos(FOV_TOLERANCE_PITCHES * angular_pitch)``, e.g. behind a pinhole), matches whose
            argmax lies on the window border or the image edge (the true match may be outside), or
            no valid candidate (then uv is the window centre).
        coarse: associate at half resolution (rays and points bilinearly downsampled, uv scaled to
            full-resolution pixels, then bilinearly upsampled), paper sec. 4.3 last paragraph.
            ``window`` then counts half-resolution pixels.
        chunk: window rows per chunk (windowed) or target pixels per chunk (full); None picks a
            size that keeps each chunk at about 2M candidate evaluations.

    Returns:
        uv (B,H,W,2) float32 (float64 for float64 inputs) in context pixels, and ``valid`` when
        ``return_valid``.
    """
    r, ok, q, mask, tau, window, center, dtype = _prepare(points, rays, temperature, window, center, ray_mask)
    if chunk is not None and (int(chunk) != chunk or chunk < 1):
        raise ValueError(f"chunk must be a positive integer or None, got {chunk!r}")
    with _no_autocast(points.device):
        if not coarse:
            uv, valid = _softmax_core(r, ok, q, mask, tau, window, center, chunk)
        else:
            uv, valid = _coarse(r, ok, q, mask, tau, window, center, chunk)
    return (uv, valid) if return_valid else uv


def _coarse(r, ok, q, mask, tau, window, center, chunk):
    """Half-resolution association (paper sec. 4.3), bilinearly upsampled to full resolution."""
    B, _, H, W = r.shape
    if H < 3 or W < 3:
        raise ValueError(f"coarse=True needs an image of at least 3x3, got {H}x{W}")
    h, w = (H + 1) // 2, (W + 1) // 2
    sx, sy = (W - 1) / (w - 1), (H - 1) / (h - 1)

    def down(x):
        return F.interpolate(x, size=(h, w), mode="bilinear", align_corners=True)

    rc = unit(down(r))
    okc = down(ok[:, None].to(r.dtype))[:, 0] >= 1 - 1e-6
    rc = torch.where(okc[:, None], rc, torch.zeros_like(rc))
    qc = unit(down(q))
    mc = down(mask.to(r.dtype)) >= 1 - 1e-6
    cc = None
    if center is not None:
        c = center.to(r.dtype).permute(0, 3, 1, 2)
        c = torch.nan_to_num(c, nan=-1e9, posinf=1e9, neginf=-1e9)
        cc = down(c).permute(0, 2, 3, 1) / c.new_tensor([sx, sy])
    uv_c, valid_c = _softmax_core(rc, okc, qc, mc, tau, window, cc, chunk)
    uv_c = uv_c * uv_c.new_tensor([sx, sy])
    uv = F.interpolate(uv_c.permute(0, 3, 1, 2), size=(H, W), mode="bilinear", align_corners=True).permute(0, 2, 3, 1)
    valid = F.interpolate(valid_c[:, None].to(r.dtype), size=(H, W), mode="bilinear", align_corners=True)[:, 0] >= 1 - 1e-6
    return uv, valid & ok


def surface_center(points, rays, ray_mask=None, iters: int = 4, max_keys: int = 256):
    """Where the ray surface itself sees each point: window centres (B,H,W,2) for
    :func:`softmax_project`, coarse to fine and without gradient.

    1. Coarse: the argmax of eq. 8/9 over a regular subset of at most ``max_keys`` of the surface's
       own pixels (every f-th row and column), i.e. a full search at low resolution (sec. 4.3's
       coarse association, without its fixed half resolution).
    2. Fine: ``iters`` Gauss-Newton steps on ``|P/|P| - Q(u, v)|^2`` with Q bilinear between pixels
       (its derivatives by central differences), each step at most f pixels; a step is kept where
       it lowers the residual and lands on valid rays.

    Unlike a centre from a fixed template's flow (``NRSModel.window_center``), this follows the
    learned surface: at the true rays it is the true match (sub-pixel), wherever the template's
    camera would have seen the point. A k x k window then only has to hold the softmax kernel.

    Args:
        points: (B,3,H,W) points in the context camera frame; rays: (B,3,H,W) or (1,3,H,W);
        ray_mask: (B,1,H,W) bool, False rays are never centres.
    Returns:
        (B,H,W,2) float pixel coordinates (u, v) inside the image (the target pixel itself where a
        point has no direction or the surface no valid ray).
    """
    r, ok, q, mask, _, _, _, dtype = _prepare(points, rays, None, None, None, ray_mask, need_temperature=False)
    if int(iters) != iters or iters < 0 or int(max_keys) != max_keys or max_keys < 1:
        raise ValueError(f"surface_center: expected iters >= 0 and max_keys >= 1 integers, got {iters!r}, {max_keys!r}")
    B, _, H, W = r.shape
    if H < 2 or W < 2:
        raise ValueError(f"surface_center: expected an image of at least 2x2, got {H}x{W}")
    with torch.no_grad(), _no_autocast(points.device):
        r, q = r.detach(), q.detach()
        f = max(1, math.ceil(math.sqrt(H * W / max_keys)))
        ys = torch.arange(0, H, f, device=r.device)
        xs = torch.arange(0, W, f, device=r.device)
        keys = q[:, :, ys][:, :, :, xs].reshape(B, 3, -1)
        mask = mask.expand(B, 1, H, W)
        key_ok = mask[:, :, ys][:, :, :, xs].reshape(B, 1, -1)
        r_flat = r.reshape(B, 3, H * W).transpose(1, 2)
        n = max(1, _CHUNK_ELEMENTS // (B * keys.shape[-1]))
        bias = torch.zeros_like(keys[:, :1]).masked_fill(~key_ok, -math.inf)
        idx = torch.cat([torch.baddbmm(bias, r_flat[:, i:i + n], keys).max(-1).indices  # ~2x faster than argmax
                         for i in range(0, H * W, n)], 1)
        start = torch.stack([xs[idx % len(xs)], ys[idx // len(xs)]], -1).to(dtype).view(B, H, W, 2)
        has = key_ok.any(-1).view(B, 1, 1) & ok
        p = torch.where(has[..., None], start, torch.stack(_pixel_grid(B, H, W, dtype, r.device), -1).view(B, H, W, 2))
        # fine: Gauss-Newton on the bilinear surface
        maps = torch.cat([q, torch.gradient(q, dim=3)[0], torch.gradient(q, dim=2)[0], mask.to(dtype)], 1)
        scale = r.new_tensor([2.0 / max(W - 1, 1), 2.0 / max(H - 1, 1)])

        def sample(p):
            s = F.grid_sample(maps, p * scale - 1, mode="bilinear", padding_mode="border", align_corners=True)
            return s[:, :3], s[:, 3:6], s[:, 6:9], s[:, 9] >= 1 - 1e-6

        qs, ju, jv, _ = sample(p)
        err = ((r - qs) ** 2).sum(1)
        lim = p.new_tensor([W - 1, H - 1])
        for _ in range(int(iters)):
            e = r - qs
            a11, a12, a22 = (ju * ju).sum(1), (ju * jv).sum(1), (jv * jv).sum(1)
            b1, b2 = (ju * e).sum(1), (jv * e).sum(1)
            det = a11 * a22 - a12 * a12
            good = det > 1e-12 * (a11 * a22).clamp_min(1e-30)
            det = torch.where(good, det, torch.ones_like(det))
            step = torch.stack([(a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det], -1)
            step = torch.where(good[..., None], step, torch.zeros_like(step))
            step = step * (f / step.norm(dim=-1, keepdim=True).clamp_min(f))  # at most f pixels
            cand = torch.minimum(torch.maximum(p + step, torch.zeros_like(p)), lim)
            qs_c, ju_c, jv_c, valid_c = sample(cand)
            err_c = ((r - qs_c) ** 2).sum(1)
            take = has & valid_c & (err_c < err)
            p = torch.where(take[..., None], cand, p)
            qs, ju, jv = (torch.where(take[:, None], a, b) for a, b in ((qs_c, qs), (ju_c, ju), (jv_c, jv)))
            err = torch.where(take, err_c, err)
        return p


def argmax_project(points, rays, window=None, center=None, ray_mask=None):
    """Hard projection onto a ray surface, paper eq. 8/9: the pixel of the most aligned ray.

    ``i* = argmax_i <Q_i, P/|P|>`` over all context pixels (``window=None``, chunked over target
    pixels) or over a k x k window centred on the target pixel (or on ``center``, rounded);
    candidates outside the image or with ``ray_mask`` False are excluded. Not differentiable;
    the reference for :func:`softmax_project`. Returns integer-valued uv (B,H,W,2); pixels with no
    valid candidate get the window centre.
    """
    r, ok, q, mask, _, window, center, dtype = _prepare(points, rays, None, window, center, ray_mask, need_temperature=False)
    B, _, H, W = r.shape
    with torch.no_grad(), _no_autocast(points.device):
        r, q = r.detach(), q.detach()
        if window is None:
            N = H * W
            r_flat, q_flat, mask_flat = r.reshape(B, 3, N).transpose(1, 2), q.reshape(B, 3, N), mask.reshape(B, N)
            idx = torch.cat([_full_cos(r_flat, q_flat, mask_flat, i0, i1).argmax(-1) for i0, i1 in _full_chunks(B, N, None)], 1)
            return torch.stack([idx % W, idx // W], -1).to(dtype).view(B, H, W, 2)
        rad = window // 2
        if center is None:
            ys, xs = torch.meshgrid(torch.arange(H, device=r.device), torch.arange(W, device=r.device), indexing="ij")
            cx, cy = xs.expand(B, H, W), ys.expand(B, H, W)
        else:
            c = torch.round(torch.nan_to_num(center.to(torch.float64), nan=-1e9).clamp(-1e9, 1e9)).to(torch.int64)
            cx, cy = c[..., 0], c[..., 1]
        best = r.new_full((B, H, W), -math.inf)
        bu, bv = cx.to(dtype).clone(), cy.to(dtype).clone()
        q_rows = q.permute(0, 2, 3, 1).reshape(-1, 3)
        m_flat = mask.reshape(-1)
        base = (torch.arange(B, device=r.device) * H * W).view(B, 1, 1)
        for dy in range(-rad, rad + 1):
            for dx in range(-rad, rad + 1):
                x, y = cx + dx, cy + dy
                inside = (x >= 0) & (x < W) & (y >= 0) & (y < H)
                idx = base + y.clamp(0, H - 1) * W + x.clamp(0, W - 1)
                cos = -0.5 * (q_rows[idx] - r.permute(0, 2, 3, 1)).square().sum(-1)  # cos - 1, as softmax_project
                cos = cos.masked_fill(~(inside & m_flat[idx]), -math.inf)
                better = cos > best
                best = torch.where(better, cos, best)
                bu = torch.where(better, x.to(dtype), bu)
                bv = torch.where(better, y.to(dtype), bv)
        return torch.stack([bu, bv], -1)
