"""Camera models as ray fields: pinhole, Kannala-Brandt fisheye, unified (Mei), ray surface.

Every camera in nrs_lite is "a unit ray per pixel plus a way to project" (paper sec. 3.2):

* ``rays()`` -> (B,3,H,W) unit rays Q in the OpenCV camera frame (x right, y down, z forward);
* ``valid_mask()`` -> (B,1,H,W) bool, pixels whose ray exists in the model's domain;
* ``unproject(depth)`` -> points P = D * Q (paper eq. 7 with centre S = 0), depth being the
  *range* along the unit ray (B,1,H,W);
* ``project(points)`` -> ``(uv, valid)``: uv (B,H,W,2) = (column, row) in pixels with pixel centres
  at integers 0..W-1, and valid (B,H,W) bool (behind the camera, outside the image or outside the
  model's domain -> False). uv is finite everywhere; trust it only where valid is True.

Parameters are Python floats or tensors of shape (B,) (a 0-d tensor or float counts as B = 1;
different lengths broadcast when they are 1 or B). The dtype follows the tensor parameters
(float32 unless a tensor says otherwise, or ``dtype=`` is given); everything is differentiable
with respect to tensor parameters and input points. ``.to(device, dtype)`` converts a camera.

The analytic models match OpenCV exactly so that OpenCV can be the test oracle:
:class:`KannalaBrandt` is ``cv2.fisheye`` (skew 0), :class:`Unified` is ``cv2.omnidir`` with
D = 0 and skew 0, :class:`Pinhole` is the paper's eq. 2/3 (and kornia's pinhole).
"""

from __future__ import annotations

import math
from typing import Any

import torch

from nrs_lite.checks import is_int, is_number

__all__ = [
    "Camera",
    "Pinhole",
    "KannalaBrandt",
    "Unified",
    "RaySurface",
    "from_meta",
    "pixel_grid",
    "unit",
    "check_map",
    "PIXEL_SLACK",
]

#: Points projecting up to this many pixels outside the border [0, W-1] x [0, H-1] still count as
#: inside, so that border pixel centres survive float round-off in unproject -> project.
PIXEL_SLACK = 1e-2


# ----------------------------------------------------------------------------------------------
# small shared helpers
# ----------------------------------------------------------------------------------------------
def pixel_grid(height: int, width: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """Pixel-centre coordinates (1,H,W,2) holding (u, v) = (column, row), centres at integers.

    ``grid[0, v, u] == (u, v)``; this is the convention of every pixel map in nrs_lite, matching
    ``grid_sample(..., align_corners=True)`` after normalising by (W-1, H-1).
    """
    height, width = _check_size(height, width)
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device),
        torch.arange(width, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack([u, v], dim=-1).unsqueeze(0)


def unit(x: torch.Tensor, dim: int = 1, eps: float = 1e-12) -> torch.Tensor:
    """``x / max(|x|, eps)`` along ``dim``: ``F.normalize`` for the ray maps (B,3,H,W).

    Same values (to float round-off) and gradients as ``F.normalize``, ~10x faster on CPU for a
    3-channel map, where ``F.normalize``'s strided vector norm dominates (measured on (4,3,64,96)).
    """
    return x / (x * x).sum(dim, keepdim=True).sqrt().clamp_min(eps)


def _check_size(height, width) -> tuple[int, int]:
    for name, value in (("height", height), ("width", width)):
        if not is_int(value) or value <= 0:
            raise ValueError(f"expected {name} to be a positive int, got {value!r}")
    return int(height), int(width)


def check_map(
    x, name: str, channels: int | None = None, batch: int | None = None, size=None, dtype=None
) -> torch.Tensor:
    """Check that ``x`` is a (B,C,H,W) floating tensor; raise a one-line error otherwise.

    ``channels``/``size`` = (H, W) are enforced when given; ``batch`` allows B == batch, or any B
    when batch == 1 (a single camera broadcasts over a batch of maps). ``dtype`` must then match.
    """
    want = f"({'B' if batch is None else batch},{'C' if channels is None else channels},H,W)"
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"expected {name} to be a torch.Tensor of shape {want}, got {type(x).__name__}")
    if x.dim() != 4 or (channels is not None and x.shape[1] != channels):
        raise ValueError(f"expected {name} of shape {want}, got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"expected {name} to be float32 or float64, got {x.dtype}")
    if dtype is not None and x.dtype != dtype:
        raise TypeError(f"expected {name} with dtype {dtype} (the camera's), got {x.dtype}")
    if batch is not None and batch != 1 and x.shape[0] != batch:
        raise ValueError(f"expected {name} with batch size {batch} (the camera's), got {tuple(x.shape)}")
    if size is not None and tuple(x.shape[2:]) != tuple(size):
        raise ValueError(f"expected {name} of spatial size {tuple(size)}, got {tuple(x.shape)}")
    return x


def _param_tensors(params: dict, dtype=None, device=None) -> tuple[dict, int, torch.dtype, torch.device]:
    """Turn floats / (B,) tensors into tensors (B,) of one dtype and device, broadcasting B."""
    tensors = {k: v for k, v in params.items() if isinstance(v, torch.Tensor)}
    for k, v in params.items():
        if not (isinstance(v, torch.Tensor) or is_number(v)):
            raise TypeError(f"expected parameter {k} to be a float or a tensor (B,), got {type(v).__name__}")
    for k, v in tensors.items():
        if not v.is_floating_point():
            raise TypeError(f"expected parameter {k} to be a float32/float64 tensor, got {v.dtype}")
        if v.dim() > 1:
            raise ValueError(f"expected parameter {k} of shape (B,) or (), got {tuple(v.shape)}")
    dtypes = {v.dtype for v in tensors.values()}
    if dtype is None:
        if len(dtypes) > 1:
            raise TypeError(f"expected tensor parameters of one dtype, got {sorted(map(str, dtypes))}")
        dtype = dtypes.pop() if dtypes else torch.float32
    if dtype not in (torch.float32, torch.float64):
        raise TypeError(f"expected dtype float32 or float64, got {dtype}")
    devices = {v.device for v in tensors.values()}
    if device is None:
        if len(devices) > 1:
            raise ValueError(f"expected tensor parameters on one device, got {sorted(map(str, devices))}")
        device = devices.pop() if devices else torch.device("cpu")
    device = torch.device(device)
    lengths = {v.numel() for v in tensors.values() if v.dim() == 1}
    batch = max(lengths) if lengths else 1
    if lengths - {1, batch}:
        got = {k: tuple(v.shape) for k, v in tensors.items()}
        raise ValueError(f"expected parameters of length 1 or one common B, got {got}")
    out = {}
    for k, v in params.items():
        t = v.to(device=device, dtype=dtype) if isinstance(v, torch.Tensor) else torch.tensor(
            float(v), dtype=dtype, device=device
        )
        out[k] = t.reshape(-1).expand(batch)
    return out, batch, dtype, device


def _positive(name: str, value: torch.Tensor) -> None:
    if not bool((value.detach() > 0).all()):
        raise ValueError(f"expected {name} > 0, got {value.detach().cpu().tolist()}")


def _inside(u: torch.Tensor, v: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Whether pixel coordinates fall in [0, W-1] x [0, H-1] (up to :data:`PIXEL_SLACK`)."""
    s = PIXEL_SLACK
    return (u >= -s) & (u <= width - 1 + s) & (v >= -s) & (v <= height - 1 + s)


def _fill(x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """``x`` where ``keep``, 1 elsewhere: a safe operand for sqrt/division (finite gradients)."""
    return torch.where(keep, x, torch.ones_like(x))


def _col(p: torch.Tensor) -> torch.Tensor:
    """(B,) parameter -> (B,1,1) so that it broadcasts against (B,H,W) maps."""
    return p.view(-1, 1, 1)


# ----------------------------------------------------------------------------------------------
# base class
# ----------------------------------------------------------------------------------------------
class Camera:
    """A central camera: a unit ray per pixel (OpenCV frame) and a projection.

    Subclasses implement ``_lift(u, v) -> (x, y, z, valid)`` (unit rays for pixel coordinates)
    and ``_project(x, y, z) -> (u, v, valid)``; the base class does shapes, checks and masks.
    """

    model = "camera"
    param_names: tuple[str, ...] = ()

    def __init__(self, params: dict, height: int, width: int, dtype=None, device=None):
        self.height, self.width = _check_size(height, width)
        tensors, self.batch, self.dtype, self.device = _param_tensors(params, dtype, device)
        for name, value in tensors.items():
            setattr(self, name, value)

    # -- pixel <-> ray ------------------------------------------------------------------------
    def _lift_grid(self):
        grid = pixel_grid(self.height, self.width, self.dtype, self.device)
        return self._lift(grid[..., 0], grid[..., 1])

    def rays(self) -> torch.Tensor:
        """Unit rays (B,3,H,W) in the OpenCV camera frame; invalid pixels hold a clamped ray."""
        x, y, z, _ = self._lift_grid()
        return unit(torch.stack(torch.broadcast_tensors(x, y, z), dim=1))

    def valid_mask(self) -> torch.Tensor:
        """(B,1,H,W) bool: pixels whose ray lies in the model's domain."""
        x, y, z, valid = self._lift_grid()
        shape = (max(self.batch, x.shape[0]), self.height, self.width)
        return valid.expand(shape).unsqueeze(1)

    def unproject(self, depth: torch.Tensor) -> torch.Tensor:
        """Points P = D * Q (B,3,H,W) for a range map D (B,1,H,W) (paper eq. 7, S = 0)."""
        check_map(depth, "depth", 1, self.batch, (self.height, self.width), self.dtype)
        return depth * self.rays()

    def project(self, points: torch.Tensor):
        """Project camera-frame points (B,3,H',W') -> (uv (B,H',W',2) px, valid (B,H',W') bool)."""
        check_map(points, "points", 3, self.batch, dtype=self.dtype)
        u, v, valid = self._project(points[:, 0], points[:, 1], points[:, 2])
        valid = valid & _inside(u, v, self.height, self.width)
        return torch.stack([u, v], dim=-1), valid

    # -- conversions --------------------------------------------------------------------------
    def _params(self) -> dict:
        return {name: getattr(self, name) for name in self.param_names}

    def _options(self) -> dict:
        return {}

    def to(self, device=None, dtype=None) -> "Camera":
        """A copy of the camera on ``device`` with ``dtype`` (None keeps the current one)."""
        device = self.device if device is None else torch.device(device)
        dtype = self.dtype if dtype is None else dtype
        params = {k: v.to(device=device, dtype=dtype) for k, v in self._params().items()}
        return type(self)(**params, **self._options(), height=self.height, width=self.width)

    def to_meta(self) -> dict:
        """JSON-able description {"model": ..., params...}; floats for B = 1, lists otherwise."""
        meta: dict[str, Any] = {"model": self.model}
        for k, v in self._params().items():
            values = v.detach().cpu().double().tolist()
            meta[k] = values[0] if self.batch == 1 else values
        meta.update({k: v for k, v in self._options().items() if v is not None})
        return meta

    def __repr__(self) -> str:
        return f"{type(self).__name__}(B={self.batch}, H={self.height}, W={self.width}, {self.dtype})"

    # -- to implement -------------------------------------------------------------------------
    def _lift(self, u, v):  # pragma: no cover - abstract
        raise NotImplementedError

    def _project(self, x, y, z):  # pragma: no cover - abstract
        raise NotImplementedError


# ----------------------------------------------------------------------------------------------
# pinhole
# ----------------------------------------------------------------------------------------------
class Pinhole(Camera):
    """Pinhole camera with intrinsics K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (paper eq. 2/3).

    ``unproject(depth)`` treats depth as range along the unit ray, like every camera here;
    ``unproject(depth, z_depth=True)`` is the paper's eq. 2, P = d K^-1 p~ with d the z-depth.
    ``project`` is eq. 3, p = K P / P_z, valid for P_z > 0 inside the image.
    """

    model = "pinhole"
    param_names = ("fx", "fy", "cx", "cy")

    def __init__(self, fx, fy, cx, cy, height, width, *, dtype=None, device=None):
        super().__init__(dict(fx=fx, fy=fy, cx=cx, cy=cy), height, width, dtype, device)
        _positive("fx", self.fx)
        _positive("fy", self.fy)

    def K(self) -> torch.Tensor:
        """Intrinsic matrices (B,3,3)."""
        zero, one = torch.zeros_like(self.fx), torch.ones_like(self.fx)
        rows = [
            torch.stack([self.fx, zero, self.cx], -1),
            torch.stack([zero, self.fy, self.cy], -1),
            torch.stack([zero, zero, one], -1),
        ]
        return torch.stack(rows, dim=-2)

    def _lift(self, u, v):
        x = (u - _col(self.cx)) / _col(self.fx)
        y = (v - _col(self.cy)) / _col(self.fy)
        z = torch.ones_like(x)
        return x, y, z, torch.ones_like(x, dtype=torch.bool)

    def unproject(self, depth: torch.Tensor, z_depth: bool = False) -> torch.Tensor:
        """Range map -> points D * Q; with ``z_depth=True`` paper eq. 2: P = d K^-1 p~."""
        if not z_depth:
            return super().unproject(depth)
        check_map(depth, "depth", 1, self.batch, (self.height, self.width), self.dtype)
        x, y, z, _ = self._lift_grid()
        return depth * torch.stack(torch.broadcast_tensors(x, y, z), dim=1)

    def _project(self, x, y, z):
        valid = z > torch.finfo(z.dtype).eps
        z_safe = _fill(z, valid)
        u = _col(self.fx) * x / z_safe + _col(self.cx)
        v = _col(self.fy) * y / z_safe + _col(self.cy)
        return u, v, valid


# ----------------------------------------------------------------------------------------------
# Kannala-Brandt / cv2.fisheye
# ----------------------------------------------------------------------------------------------
class KannalaBrandt(Camera):
    """Kannala-Brandt fisheye, exactly ``cv2.fisheye`` (skew 0), usable beyond 180 deg FOV.

    A point (x, y, z) at angle theta = atan2(sqrt(x^2+y^2), z) from the optical axis maps to
    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8) and
    u = fx theta_d x / r + cx, v = fy theta_d y / r + cy with r = sqrt(x^2+y^2). Using atan2
    (not atan(r/z)) makes rays with z <= 0 (theta > 90 deg) work; for z > 0 it is cv2.fisheye.

    The model is invertible where theta_d(theta) is increasing; ``theta_max`` (B,) is the first
    stationary point of theta_d in [0, pi] (or pi), further capped by ``max_theta`` (radians).
    Pixels with theta_d > theta_d(theta_max) are invalid; ``project`` flags theta > theta_max.
    Unprojection inverts theta_d -> theta with bisection + Newton steps (vectorised) followed by
    one differentiable Newton step, which gives the exact implicit-function gradient.
    """

    model = "kannala_brandt"
    param_names = ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4")

    def __init__(
        self, fx, fy, cx, cy, k1, k2, k3, k4, height, width, *, max_theta=None, dtype=None, device=None
    ):
        params = dict(fx=fx, fy=fy, cx=cx, cy=cy, k1=k1, k2=k2, k3=k3, k4=k4)
        super().__init__(params, height, width, dtype, device)
        _positive("fx", self.fx)
        _positive("fy", self.fy)
        if max_theta is not None and not (0 < float(max_theta) <= math.pi):
            raise ValueError(f"expected max_theta in (0, pi] radians, got {max_theta!r}")
        self.max_theta = None if max_theta is None else float(max_theta)
        self.theta_max, self.theta_d_max = self._invertible_range()

    def _options(self) -> dict:
        return {"max_theta": self.max_theta}

    def _k(self):
        return [_col(k) for k in (self.k1, self.k2, self.k3, self.k4)]

    @staticmethod
    def _distortion(t2, k1, k2, k3, k4):
        """theta_d / theta = 1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8 (t2 = theta^2)."""
        return 1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))

    @classmethod
    def _poly(cls, theta, k1, k2, k3, k4):
        """theta_d(theta) and its derivative d theta_d / d theta."""
        t2 = theta * theta
        df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        return theta * cls._distortion(t2, k1, k2, k3, k4), df

    def _invertible_range(self):
        """theta_max (B,) (first zero of d theta_d/d theta, capped) and theta_d(theta_max) (B,)."""
        with torch.no_grad():
            k = [p.detach().double().view(-1, 1) for p in (self.k1, self.k2, self.k3, self.k4)]
            theta = torch.linspace(0, math.pi, 4097, dtype=torch.float64, device=self.device)
            _, df = self._poly(theta.expand(self.batch, -1), *k)
            bad = df <= 0  # d theta_d / d theta = 1 at theta = 0, so the first bad sample is >= 1
            stationary = bad.any(1)
            first = torch.where(stationary, bad.int().argmax(1), theta.numel() - 1)
            lo, hi = theta[first - 1], theta[first]
            for _ in range(40):  # bisection on d theta_d / d theta between the grid samples
                mid = 0.5 * (lo + hi)
                _, dm = self._poly(mid.view(-1, 1), *k)
                pos = dm.view(-1) > 0
                lo, hi = torch.where(pos, mid, lo), torch.where(pos, hi, mid)
            tmax = torch.where(stationary, lo, torch.full_like(lo, math.pi))
            if self.max_theta is not None:
                tmax = tmax.clamp(max=self.max_theta)
            tdmax, _ = self._poly(tmax.view(-1, 1), *k)
        return tmax.to(self.dtype), tdmax.view(-1).to(self.dtype)

    def _solve_theta(self, theta_d):
        """theta with theta_d(theta) = theta_d, for theta_d in [0, theta_d_max] (else clamped)."""
        k = self._k()
        with torch.no_grad():
            kd = [p.detach() for p in k]
            td = theta_d.detach()
            lo = torch.zeros_like(td)
            hi = _col(self.theta_max).expand_as(td).clone()
            for _ in range(30):  # theta_d is increasing on [0, theta_max]: bisection is safe
                mid = 0.5 * (lo + hi)
                f, _ = self._poly(mid, *kd)
                below = f < td
                lo, hi = torch.where(below, mid, lo), torch.where(below, hi, mid)
            theta = 0.5 * (lo + hi)
            for _ in range(3):  # polish to machine precision
                f, df = self._poly(theta, *kd)
                theta = torch.minimum(torch.maximum(theta - (f - td) / df.clamp(min=1e-12), lo), hi)
        f, df = self._poly(theta, *k)  # one differentiable Newton step: implicit gradient
        return theta - (f - theta_d) / df.clamp(min=1e-12)

    def _lift(self, u, v):
        mx = (u - _col(self.cx)) / _col(self.fx)
        my = (v - _col(self.cy)) / _col(self.fy)
        td2 = mx * mx + my * my
        nonzero = td2 > 0
        td_safe = torch.sqrt(_fill(td2, nonzero))  # 1 at the principal point: no inf gradient
        td = torch.where(nonzero, td_safe, torch.zeros_like(td_safe))
        valid = td <= _col(self.theta_d_max)
        theta = self._solve_theta(torch.minimum(td, _col(self.theta_d_max)))
        # sin(theta) / theta_d -> d theta / d theta_d = 1 at the principal point
        ratio = torch.where(nonzero, torch.sin(theta) / td_safe, torch.ones_like(td))
        return ratio * mx, ratio * my, torch.cos(theta), valid

    def _project(self, x, y, z):
        r2 = x * x + y * y
        nonzero = r2 > 0
        r_safe = torch.sqrt(_fill(r2, nonzero))  # 1 on the optical axis: no inf gradient
        theta = torch.atan2(torch.where(nonzero, r_safe, torch.zeros_like(r_safe)), z)
        # theta_d / r = (theta / r) (theta_d / theta); theta / r -> 1 / z on the optical axis
        scale = torch.where(nonzero, theta / r_safe, 1.0 / _fill(z, z != 0))
        scale = scale * self._distortion(theta * theta, *self._k())
        u = _col(self.fx) * scale * x + _col(self.cx)
        v = _col(self.fy) * scale * y + _col(self.cy)
        tol = 64 * torch.finfo(x.dtype).eps
        valid = (theta <= _col(self.theta_max) + tol) & ((r2 > 0) | (z > 0))
        return u, v, valid


# ----------------------------------------------------------------------------------------------
# unified / Mei / cv2.omnidir
# ----------------------------------------------------------------------------------------------
class Unified(Camera):
    """Unified (Mei) catadioptric model, as ``cv2.omnidir`` with D = 0 and skew 0.

    Project: x_s = P / |P|, m = (x_s / (z_s + xi), y_s / (z_s + xi)), p = K m.
    Unproject (closed-form lifting): with r^2 = m_x^2 + m_y^2,
    eta = (xi + sqrt(1 + (1 - xi^2) r^2)) / (1 + r^2), x_s = (eta m_x, eta m_y, eta - xi).
    The lifting exists where the discriminant 1 + (1 - xi^2) r^2 >= 0: for xi > 1 only inside a
    circle (the mirror's disc), so ``valid_mask`` is a disc there. ``project`` is valid for
    z_s + xi > 0 and, for xi > 1, xi z_s >= -1 (the part of the sphere the model can see).
    """

    model = "unified"
    param_names = ("fx", "fy", "cx", "cy", "xi")

    def __init__(self, fx, fy, cx, cy, xi, height, width, *, dtype=None, device=None):
        super().__init__(dict(fx=fx, fy=fy, cx=cx, cy=cy, xi=xi), height, width, dtype, device)
        _positive("fx", self.fx)
        _positive("fy", self.fy)
        if not bool((self.xi.detach() >= 0).all()):
            raise ValueError(f"expected xi >= 0, got {self.xi.detach().cpu().tolist()}")

    def _lift(self, u, v):
        xi = _col(self.xi)
        mx = (u - _col(self.cx)) / _col(self.fx)
        my = (v - _col(self.cy)) / _col(self.fy)
        r2 = mx * mx + my * my
        disc = 1 + (1 - xi * xi) * r2
        valid = disc >= 0
        pos = disc > 0
        root = torch.where(pos, torch.sqrt(_fill(disc, pos)), torch.zeros_like(disc))
        eta = (xi + root) / (1 + r2)
        return eta * mx, eta * my, eta - xi, valid

    def _project(self, x, y, z):
        xi = _col(self.xi)
        n2 = x * x + y * y + z * z
        nonzero = n2 > 0
        norm = torch.sqrt(_fill(n2, nonzero))
        xs, ys, zs = x / norm, y / norm, z / norm
        denom = zs + xi
        tol = 64 * torch.finfo(x.dtype).eps
        valid = nonzero & (denom > tol) & (xi * zs >= -1 - tol)
        denom = _fill(denom, valid)
        u = _col(self.fx) * xs / denom + _col(self.cx)
        v = _col(self.fy) * ys / denom + _col(self.cy)
        return u, v, valid


# ----------------------------------------------------------------------------------------------
# ray surface
# ----------------------------------------------------------------------------------------------
class RaySurface(Camera):
    """Any per-pixel unit-ray field Q (B,3,H,W) (Grossberg & Nayar; paper eq. 7, centre S = 0).

    ``rays()`` returns the normalised field, ``valid_mask()`` the given mask (or all True).
    Projection has no closed form: ``project`` searches the context rays for the best match with
    the softmax of paper eq. 8-10 (:func:`nrs_lite.projection.softmax_project`).
    """

    model = "ray_surface"

    def __init__(self, rays: torch.Tensor, valid: torch.Tensor | None = None):
        check_map(rays, "rays", 3)
        self.batch, _, self.height, self.width = rays.shape
        self.dtype, self.device = rays.dtype, rays.device
        self._rays = unit(rays)
        if valid is not None:
            if not isinstance(valid, torch.Tensor) or valid.dtype != torch.bool:
                got = type(valid).__name__ if not isinstance(valid, torch.Tensor) else valid.dtype
                raise TypeError(f"expected valid to be a bool tensor (B,1,H,W), got {got}")
            if tuple(valid.shape) != (self.batch, 1, self.height, self.width):
                want = (self.batch, 1, self.height, self.width)
                raise ValueError(f"expected valid of shape {want}, got {tuple(valid.shape)}")
            valid = valid.to(self.device)
        self._valid = valid

    def rays(self) -> torch.Tensor:
        return self._rays

    def valid_mask(self) -> torch.Tensor:
        if self._valid is None:
            return torch.ones(self.batch, 1, self.height, self.width, dtype=torch.bool, device=self.device)
        return self._valid

    def project(self, points: torch.Tensor, temperature: float = 1e-4, window=None, center=None):
        """Softmax projection (eq. 10) onto this ray field -> (uv (B,H,W,2), valid (B,H,W))."""
        from nrs_lite import projection

        return projection.softmax_project(
            points, self.rays(), temperature, window=window, center=center,
            ray_mask=self.valid_mask(), return_valid=True,
        )

    def to(self, device=None, dtype=None) -> "RaySurface":
        valid = None if self._valid is None else self._valid.to(device or self.device)
        return RaySurface(self._rays.to(device=device or self.device, dtype=dtype or self.dtype), valid)

    def to_meta(self) -> dict:
        """{"model": "ray_surface"}; the field itself is stored as rays.npy next to meta.json."""
        return {"model": self.model}


# ----------------------------------------------------------------------------------------------
# meta.json <-> camera
# ----------------------------------------------------------------------------------------------
_MODELS = {"pinhole": Pinhole, "kannala_brandt": KannalaBrandt, "unified": Unified}


def from_meta(meta: dict, height: int, width: int, batch: int = 1, dtype=None, device=None) -> Camera:
    """Build a camera from its ``to_meta()`` dict (the "camera" entry of meta.json).

    Scalar parameters are repeated ``batch`` times; list parameters give one value per item.
    """
    if not isinstance(meta, dict) or "model" not in meta:
        raise ValueError(f"expected a camera dict with a 'model' key, got {meta!r}")
    model = meta["model"]
    if model not in _MODELS:
        raise ValueError(
            f"expected camera model one of {sorted(_MODELS)}, got {model!r}"
            + (" (load rays.npy into cameras.RaySurface instead)" if model == "ray_surface" else "")
        )
    cls = _MODELS[model]
    missing = [k for k in cls.param_names if k not in meta]
    if missing:
        raise ValueError(f"expected {model} parameters {list(cls.param_names)}, missing {missing}")
    dtype = torch.float32 if dtype is None else dtype
    params = {}
    for k in cls.param_names:
        value = torch.as_tensor(meta[k], dtype=dtype, device=device).reshape(-1)
        if value.numel() == 1:
            value = value.expand(batch)
        elif value.numel() != batch:
            raise ValueError(f"expected {k} with 1 or {batch} values, got {value.numel()}")
        params[k] = value
    options = {"max_theta": meta["max_theta"]} if model == "kannala_brandt" and "max_theta" in meta else {}
    return cls(**params, **options, height=height, width=width)
