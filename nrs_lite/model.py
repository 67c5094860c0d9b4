"""NRSModel: the depth/ray network, the pose network and a camera mode, with the training loss.

One training step (DESIGN.md "Data flow", paper sec. 3-4)::

    DepthRayNet(target) -> inverse depth -> depth D; residual rays Qr
    rays Q = normalize(Q0 + lambda_r Qr)                       (sec. 4.3, template Q0)
    PoseNet(target, context) -> T_ctx_from_tgt
    P = D Q (eq. 7) -> T_ctx_from_tgt P -> project into the context -> warp (eq. 1)
    loss = photometric (eq. 5, min over contexts, auto-mask) + lambda_d smoothness (eq. 6) (eq. 4)

Camera modes (config key ``camera_mode``), the rows of the paper's tables:

====================  ======================================================================
``pinhole_known``     true K from the data's meta.json; pinhole projection (eq. 2/3)
``pinhole_dummy``     f = (W/2, H/2), c = (W/2, H/2) (the paper's dummy calibration), pinhole
``pinhole_learned``   K from :class:`~nrs_lite.networks.IntrinsicsHead` (Gordon et al. 2019), or one
                      learned K for the video (``model.intrinsics: global``)
``template_known``    PH-K: rays = template of the known K, no residual, softmax projection
``nrs_known``         RS-K: known-K template + learned residual, softmax projection
``nrs_dummy``         RS-L: dummy pinhole template + learned residual, softmax projection
``oracle``            the data's true camera: its analytic model (meta.json) when there is one,
                      else (or with ``model.oracle_projection: softmax``) its true ray field
                      (rays.npy) with softmax projection
====================  ======================================================================

The network predicts z-depth for the pinhole modes (eq. 2) and range along the ray for the
ray-surface modes (eq. 7); :meth:`NRSModel.predict` always returns both, ``depth`` being range.
Known quantities follow horizontal flips (known cx -> W-1-cx, known ray fields flipped and
x-negated); dummy priors do not.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from nrs_lite import cameras, losses, projection, warp
from nrs_lite.checks import is_int, is_number
from nrs_lite.networks import DepthRayNet, PoseNet, dummy_intrinsics_logits, intrinsics_from_logits

__all__ = ["CAMERA_MODES", "RAY_MODES", "ConfigError", "NRSModel", "RadialCamera", "RadialRays", "flip_rays", "flip_pose"]

CAMERA_MODES = ("pinhole_known", "pinhole_dummy", "pinhole_learned", "template_known",
                "nrs_known", "nrs_dummy", "oracle")
#: modes whose rays are a (template or learned) ray surface projected with the softmax (eq. 10)
RAY_MODES = ("template_known", "nrs_known", "nrs_dummy")
POSE_ORDERS = ("pair", "temporal")  # model.pose_order, see NRSModel.pose
#: model.ray_radial_projection (null = softmax): how a learned radial camera projects (NRSModel._camera)
RADIAL_PROJECTIONS = ("softmax", "analytic", "template_analytic")
INTRINSICS = ("per_frame", "global")
_ANALYTIC = ("pinhole", "kannala_brandt", "unified")


class ConfigError(ValueError):
    """A configuration that cannot run; the message is one line saying what is wrong."""


def flip_rays(rays: torch.Tensor) -> torch.Tensor:
    """Ray field of the horizontally flipped camera: flip the map left-right AND negate x.

    Flipping the image of camera ``Q`` gives the image of the mirrored world (x -> -x) seen by
    the camera whose ray at pixel u is the mirror of ``Q`` at pixel W-1-u.
    """
    out = rays.flip(-1).clone()
    out[:, 0] = -out[:, 0]
    return out


def flip_pose(T: torch.Tensor) -> torch.Tensor:
    """Pose (...,4,4) of the mirrored world: ``S T S`` with ``S = diag(-1, 1, 1, 1)``."""
    s = torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=T.dtype, device=T.device)
    return T * s[:, None] * s[None, :]


def _pinhole_params(meta: dict | None, mode: str) -> dict:
    if not meta or not all(k in meta for k in ("fx", "fy", "cx", "cy")):
        got = None if not meta else meta.get("model")
        raise ConfigError(f"camera_mode {mode} needs known intrinsics (fx, fy, cx, cy) in the data's "
                          f"meta.json camera, got camera model {got!r}")
    return {k: float(meta[k]) for k in ("fx", "fy", "cx", "cy")}


def _candidates(cam, ray_mask: torch.Tensor | None) -> torch.Tensor:
    """Candidate rays of eq. 10: the ray surface's valid ones, and of those only where ``ray_mask``."""
    return cam.valid_mask() if ray_mask is None else cam.valid_mask() & ray_mask.bool()


class RadialRays(nn.Module):
    """A learned central camera symmetric about its optical axis (``model.ray_residual: radial``).

    Experimental, not the paper's recipe: instead of a free per-pixel residual the ray surface is
    restricted to the radially symmetric central cameras (pinhole, Kannala-Brandt fisheye, the
    unified/omnidirectional models, a central catadioptric mirror), whose rays depend on one
    function of one variable. With the template pinhole's (fx, fy, cx, cy) as the start,

        x = (u - cx') / fx,   y = (v - cy') / (fy e^a),   rho = |(x, y)|
        theta(rho) = atan(rho) + delta(rho),   Q = (sin theta x / rho, sin theta y / rho, cos theta)

    learns the centre offset (cx' - cx, cy' - cy) in pixels (``center="template"`` holds it at zero:
    near the axis a shifted centre is a tilted camera, a rotation the poses can absorb, so
    the learned centre can drift), the log pixel aspect ``a`` and the polar-angle residual
    ``delta``, piecewise linear on ``knots`` knots rho_k over [0, rho_max] (constant beyond rho_max,
    1.25x the template's corner). The profile cannot fold: between knots theta grows by
    ``(atan(rho_k) - atan(rho_k-1)) exp(w_k)``, the template's growth stretched by the learned
    ``log_stretch`` w_k, so theta(rho) increases with rho as a camera's polar angle must (knots
    next to the image circle's edge see few pixels; a free residual there folded the rays of the
    image's bottom rows). All start at zero, i.e. at the template (eq. 2). Every pixel at the same
    radius shares its parameters, so the image's well-observed parts set the rays of the
    ill-observed ones (the near road of a driving camera).
    :meth:`forward` gives the rays (1,3,H,W); the model blends them in as the residual
    ``Q_r = Q - Q0`` of sec. 4.3.
    """

    def __init__(self, fx: float, fy: float, cx: float, cy: float, height: int, width: int, knots: int = 16,
                 center: str = "learned"):
        super().__init__()
        if not is_int(knots) or knots < 2:
            raise ConfigError(f"model.ray_radial_knots: expected an int >= 2, got {knots!r}")
        if center not in ("learned", "template"):
            raise ConfigError(f"model.ray_radial_center: expected 'learned' or 'template', got {center!r}")
        self.fx, self.fy, self.cx, self.cy = float(fx), float(fy), float(cx), float(cy)
        self.register_buffer("grid", cameras.pixel_grid(height, width, torch.float32, None)[0])  # (H,W,2)
        corner = max(abs(self.cx), abs(width - 1 - self.cx)) / self.fx, max(abs(self.cy), abs(height - 1 - self.cy)) / self.fy
        self.rho_max = 1.25 * float(torch.tensor(corner).norm())
        if center == "learned":
            self.center = nn.Parameter(torch.zeros(2))
        else:  # held at the template's: a shifted centre is close to a tilted camera, which the poses absorb
            self.register_buffer("center", torch.zeros(2))
        self.log_aspect = nn.Parameter(torch.zeros(()))
        self.log_stretch = nn.Parameter(torch.zeros(knots - 1))  # one per interval between knots
        rho_k = torch.linspace(0, self.rho_max, knots, dtype=torch.float64)
        self.register_buffer("atan_step", torch.diff(torch.atan(rho_k)).float())  # the template's growth

    def _scaled(self, lam=1.0):
        """(centre offset, log aspect, log stretches) blended in by ``lam`` in parameter space: every
        ``lam`` gives a radial camera, ``lam = 0`` the template itself (``ray_radial_projection: analytic``)."""
        return lam * self.center, lam * self.log_aspect, lam * self.log_stretch

    def _knot_values(self, log_stretch: torch.Tensor, dtype) -> torch.Tensor:
        """delta_k at the K knots: delta_0 = 0, delta_k = sum_{j<k} atan_step_j (exp(w_j) - 1)."""
        steps = self.atan_step.to(dtype) * torch.expm1(log_stretch.to(dtype))
        return torch.cat([steps.new_zeros(1), steps.cumsum(0)])

    def profile(self, rho: torch.Tensor, log_stretch: torch.Tensor | None = None, slope: bool = False):
        """theta(rho) = atan(rho) + delta(rho), delta piecewise linear on the knots (clamped), its knot
        values delta_k = sum_{j<k} atan_step_j (exp(w_j) - 1), delta_0 = 0. With ``slope`` also
        d theta / d rho (the segment's slope, 0 beyond rho_max, plus atan's)."""
        w_k = self.log_stretch if log_stretch is None else log_stretch
        K = w_k.numel() + 1
        t = (rho / self.rho_max).clamp(0, 1) * (K - 1)
        i = t.detach().floor().clamp(max=K - 2).long()
        w = t - i
        d = self._knot_values(w_k, rho.dtype)
        theta = torch.atan(rho) + (1 - w) * d[i] + w * d[i + 1]
        if not slope:
            return theta
        seg = (d[i + 1] - d[i]) * ((K - 1) / self.rho_max) * (rho < self.rho_max)
        return theta, 1.0 / (1.0 + rho * rho) + seg

    def _invert(self, theta: torch.Tensor, log_stretch: torch.Tensor):
        """rho with profile(rho) = theta, and whether the profile reaches theta (no gradient).

        On a knot segment theta(rho) = atan(rho) + a + s rho is increasing and concave, so Newton's
        method from the segment's left end approaches the root from below without overshooting;
        beyond rho_max delta is constant and rho = tan(theta - delta_K) in closed form."""
        with torch.no_grad():
            K = log_stretch.numel() + 1
            rho_k = torch.linspace(0, self.rho_max, K, dtype=theta.dtype, device=theta.device)
            d = self._knot_values(log_stretch, theta.dtype)
            theta_k = torch.atan(rho_k) + d
            i = (torch.searchsorted(theta_k, theta.contiguous(), right=True) - 1).clamp(0, K - 1)
            inner = i < K - 1
            j = i.clamp(max=K - 2)
            s = (d[j + 1] - d[j]) * ((K - 1) / self.rho_max)
            a = d[j] - s * rho_k[j]
            rho = rho_k[j]
            for _ in range(12):
                f = torch.atan(rho) + a + s * rho - theta
                rho = torch.minimum(rho - f / (1.0 / (1.0 + rho * rho) + s), rho_k[j + 1])
            beyond = theta - d[-1]
            reach = beyond < 0.5 * math.pi - 1e-4
            outer = torch.tan(beyond.clamp(max=0.5 * math.pi - 1e-4)).clamp_min(self.rho_max)
            rho = torch.where(inner, rho, outer)
            return rho, inner | reach

    def lift(self, u: torch.Tensor, v: torch.Tensor, lam=1.0):
        """Unit rays (x, y, z) at pixels (u, v) of the camera blended in by ``lam`` (see :meth:`_scaled`)."""
        c, a, w_k = self._scaled(lam)
        c = c.to(u.dtype)
        x = (u - self.cx - c[0]) / self.fx
        y = (v - self.cy - c[1]) / (self.fy * a.to(u.dtype).exp())
        rho = (x * x + y * y + 1e-12).sqrt()  # > 0: no 0/0 at the centre pixel
        theta = self.profile(rho, w_k)
        s = theta.sin() / rho
        return s * x, s * y, theta.cos()

    def project(self, x: torch.Tensor, y: torch.Tensor, z: torch.Tensor, lam=1.0):
        """Camera-frame points -> pixels (u, v) and valid, in closed form: the polar angle of the point,
        rho from the inverted profile, then the centre, aspect and focal length of :meth:`lift` undone.

        The profile is inverted without gradient (:meth:`_invert`); one Newton step with the slope held
        carries the implicit-function gradient, d rho = (d theta - d profile) / profile'."""
        c, a, w_k = self._scaled(lam)
        r2 = x * x + y * y
        nonzero = r2 > 0
        r = torch.sqrt(torch.where(nonzero, r2, torch.ones_like(r2)))  # 1 on the axis: finite gradients
        theta = torch.atan2(torch.where(nonzero, r, torch.zeros_like(r)), z)
        rho0, valid = self._invert(theta.detach(), w_k.detach())
        at, slope = self.profile(rho0, w_k, slope=True)
        rho = rho0 + (theta - at) / slope.detach()
        # rho / r -> 1 / (z profile'(0)) on the optical axis
        scale = torch.where(nonzero, rho / r, 1.0 / (torch.where(z != 0, z, torch.ones_like(z)) * slope.detach()))
        c = c.to(x.dtype)
        u = self.cx + c[0] + self.fx * scale * x
        v = self.cy + c[1] + self.fy * a.to(x.dtype).exp() * scale * y
        return u, v, valid & ((r2 > 0) | (z > 0))

    def forward(self, dtype=torch.float32) -> torch.Tensor:
        g = self.grid.to(dtype)
        return torch.stack(self.lift(g[..., 0], g[..., 1]))[None]

    def fit(self, rays: torch.Tensor, mask: torch.Tensor | None = None, steps: int = 400, lr: float = 0.02) -> "RadialRays":
        """Fit this camera to a ray field (1,3,H,W) (mean 1 - cos of the angle over ``mask`` (H,W) or
        every pixel; Adam), e.g. to see how close the family comes to a true camera; returns self."""
        keep = torch.ones(rays.shape[-2:], dtype=torch.bool, device=rays.device) if mask is None else mask.reshape(rays.shape[-2:])
        opt = torch.optim.Adam(self.parameters(), lr=lr)
        for _ in range(steps):
            loss = (1 - (self() * rays).sum(1))[0][keep].mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        return self


class RadialCamera(cameras.Camera):
    """The learned radial camera as an analytic camera (``model.ray_radial_projection: analytic``).

    Experimental, not the paper's recipe: a camera of :class:`RadialRays`' family has a closed-form
    projection (its polar-angle profile is monotone, so it can be inverted), so the points can be
    projected exactly like the oracle's analytic model instead of through the softmax of eq. 10;
    the camera's parameters then learn through the same bilinear image gradient as the poses, the
    way parametric self-calibration learns a camera model end to end. ``lam`` (lambda_r) blends the
    camera in from the template in parameter space (every lambda gives a radial camera); items with
    ``flipped`` see the horizontally mirrored camera (the :func:`flip_rays` of the ray modes).
    Measured (docs/learning_the_ray_surface.md, session 24): from the blend on, the fisheye camera
    learns far slower than through eq. 10's wide ray kernel (15.6 against ~2-3 degrees at the end);
    switched in at 50 % (``schedules.radial_analytic_from``) it trains faster, with no better depth.
    With ``ray_radial_projection: template_analytic`` it is used only while lambda_r is 0, i.e. as the
    template's own pinhole; on the catadioptric drive that start learned in 11 runs of 11 over two
    machines, where the template through eq. 10 lost one run's depth in five; on the fisheye it lost
    two runs' depth in four (eq. 10: none in five; docs, sessions 41-42).
    """

    model = "radial_learned"

    def __init__(self, radial: RadialRays, lam, flipped: torch.Tensor, dtype=torch.float32):
        self.height, self.width = radial.grid.shape[:2]
        self.batch, self.dtype, self.device = flipped.numel(), dtype, radial.grid.device
        self.radial, self.lam, self.flipped = radial, lam, flipped.view(-1, 1, 1)

    def _lift(self, u, v):
        u = torch.where(self.flipped, (self.width - 1) - u, u)
        x, y, z = self.radial.lift(u, v, self.lam)
        return torch.where(self.flipped, -x, x), y, z, torch.ones_like(x, dtype=torch.bool)

    def _project(self, x, y, z):
        u, v, valid = self.radial.project(torch.where(self.flipped, -x, x), y, z, self.lam)
        return torch.where(self.flipped, (self.width - 1) - u, u), v, valid

    def to(self, device=None, dtype=None) -> "RadialCamera":
        """The same camera computing in ``dtype``; its parameters live in the model, so the device is the model's."""
        if device is not None and torch.device(device) != self.device:
            raise ValueError(f"RadialCamera.to: the camera's parameters are the model's, on {self.device}; "
                             f"move the model to {device} instead")
        return RadialCamera(self.radial, self.lam, self.flipped.view(-1), self.dtype if dtype is None else dtype)

    def to_meta(self) -> dict:
        return {"model": self.model}


class NRSModel(nn.Module):
    """Networks + camera mode. ``config`` is the ``model`` section of a run config:

    ``camera_mode``, ``height``, ``width``, ``min_depth``, ``max_depth``, ``num_scales``,
    ``pretrained``, ``ray_residual`` (``decoder``: the paper's per-frame tanh residual; ``grid``: one
    learned residual grid of ``ray_grid_cell`` pixels for the camera; ``radial``: a learned radially
    symmetric central camera, :class:`RadialRays` with ``ray_radial_knots`` knots), ``ray_grid_symmetry`` (grid
    only, experimental: ``vertical`` ties each row's residual to its mirror row's, a camera symmetric
    about its horizontal centre line), ``mask_candidates`` (ray
    surfaces: the loss's ``target_mask`` also limits which context pixels eq. 10 may associate a
    point with, default True; ``match``: every context pixel is a candidate, so the kernel is not cut
    at the mask's edge, and a match whose bilinear footprint touches a masked pixel is dropped from
    the loss, see :meth:`project`), ``depth_normalization`` (null: the loss warps with the predicted depth, the
    paper; ``mean_inverse``: with each image's depth scaled to a mean inverse depth of 1, Wang et al.
    2018, see :meth:`forward`; ``normalized_depth``: normalise to a mean inverse depth of 1/this instead),
    ``depth_level_weight`` (a weight on each image's squared log mean inverse depth off that of
    ``init_depth``, or of sqrt(min * max)), ``init_depth`` (the untrained depth, :class:`DepthRayNet`),
    ``pose_init`` (``zero``: :class:`PoseNet` starts with no motion), ``intrinsics`` (``pinhole_learned``: null /
    ``per_frame`` = :class:`~nrs_lite.networks.IntrinsicsHead` on each image, Gordon et al.; ``global`` = one
    learned pinhole camera for the video, in the camera's learning-rate group), ``pose_rotation_scale`` (null: the
    angles scaled by 0.01 like the translation, Zhou et al.; else this scale on the angles), and, filled in from the data
    by the trainer, ``camera`` (the meta.json camera dict or None). ``true_rays``/``true_valid``
    (3,H,W)/(1,H,W) are needed by ``oracle`` without an analytic camera; they are stored as
    buffers so a checkpoint is self-contained.
    """

    def __init__(self, config: dict, true_rays: torch.Tensor | None = None,
                 true_valid: torch.Tensor | None = None):
        super().__init__()
        self.config = dict(config)
        mode = self.config.get("camera_mode")
        if mode not in CAMERA_MODES:
            raise ConfigError(f"camera_mode: expected one of {', '.join(CAMERA_MODES)}, got {mode!r}")
        self.mode = mode
        H, W = int(self.config["height"]), int(self.config["width"])
        if H % 32 or W % 32:
            raise ConfigError(f"image size: expected height and width multiples of 32, got {H}x{W}")
        self.height, self.width = H, W
        # the dummy pinhole (the paper's f = c = (W/2, H/2)); model.template_center: image puts c at the
        # image's centre in this kit's pixel convention (pixel centres at integers): ((W-1)/2, (H-1)/2)
        template_center = self.config.get("template_center")
        if template_center not in (None, "image"):
            raise ConfigError(f"model.template_center: expected null (the paper's W/2, H/2) or 'image', got {template_center!r}")
        c = ((W - 1) / 2, (H - 1) / 2) if template_center == "image" else (W / 2, H / 2)
        self.dummy = {"fx": W / 2, "fy": H / 2, "cx": c[0], "cy": c[1]}
        meta = self.config.get("camera")
        residual = self.config.get("ray_residual", "decoder")
        if residual not in ("decoder", "grid", "radial"):
            raise ConfigError(f"model.ray_residual: expected 'decoder', 'grid' or 'radial', got {residual!r}")
        self.center_mode = self.config.get("window_center") or "template"
        # pose_order: "temporal" (configs/default.yaml) = monodepth2's: PoseNet always sees the earlier
        # frame first, a past context's pose is the inverse; null (checkpoints before 2026-12-17) = "pair"
        self.pose_order = self.config.get("pose_order") or "pair"
        if self.pose_order not in POSE_ORDERS:
            raise ConfigError(f"model.pose_order: expected null or one of {', '.join(POSE_ORDERS)}, got {self.pose_order!r}")
        self.depth_normalization = self.config.get("depth_normalization")
        if self.depth_normalization not in (None, "mean_inverse"):
            raise ConfigError(f"model.depth_normalization: expected null or 'mean_inverse', got {self.depth_normalization!r}")
        init_depth = self.config.get("init_depth")
        if init_depth is not None and not is_number(init_depth):
            raise ConfigError(f"model.init_depth: expected null or a depth in metres, got {init_depth!r}")
        self.init_depth = None if init_depth is None else float(init_depth)
        self.normalized_depth = self.config.get("normalized_depth")
        if self.normalized_depth is not None and (not is_number(self.normalized_depth) or self.normalized_depth <= 0):
            raise ConfigError(f"model.normalized_depth: expected null or a depth > 0 in metres, got {self.normalized_depth!r}")
        self.depth_level_weight = self.config.get("depth_level_weight")
        if self.depth_level_weight is not None and (not is_number(self.depth_level_weight) or self.depth_level_weight < 0):
            raise ConfigError(f"model.depth_level_weight: expected null or a weight >= 0, got {self.depth_level_weight!r}")
        pose_init = self.config.get("pose_init")
        if pose_init not in (None, "zero"):
            raise ConfigError(f"model.pose_init: expected null or 'zero', got {pose_init!r}")
        pose_net = self.config.get("pose_net")
        if pose_net not in (None, "split"):
            raise ConfigError(f"model.pose_net: expected null or 'split', got {pose_net!r}")
        rotation_scale = self.config.get("pose_rotation_scale")
        if rotation_scale is not None and (not is_number(rotation_scale) or rotation_scale <= 0):
            raise ConfigError(f"model.pose_rotation_scale: expected null or a scale > 0, got {rotation_scale!r}")
        self.mask_candidates = self.config.get("mask_candidates", True)
        if not isinstance(self.mask_candidates, bool) and self.mask_candidates != "match":
            raise ConfigError(f"model.mask_candidates: expected true, false or 'match', got {self.mask_candidates!r}")
        if self.center_mode not in ("template", "surface"):
            raise ConfigError(f"model.window_center: expected 'template', 'surface' or null, got {self.center_mode!r}")
        learned = mode in ("nrs_known", "nrs_dummy")
        self.ray_grid = None
        if learned and residual == "grid":
            cell = int(self.config.get("ray_grid_cell", 8))
            if cell < 1 or H % cell or W % cell:
                raise ConfigError(f"model.ray_grid_cell: expected a divisor of {H}x{W}, got {cell!r}")
            # one residual for the camera (not per frame): a zero (H/cell, W/cell, 3) grid, bilinearly upsampled
            self.ray_grid = nn.Parameter(torch.zeros(1, 3, H // cell, W // cell))
        self.ray_radial = None
        if learned and residual == "radial":
            k = _pinhole_params(meta, mode) if mode == "nrs_known" else self.dummy
            self.ray_radial = RadialRays(k["fx"], k["fy"], k["cx"], k["cy"], H, W,
                                         knots=16 if self.config.get("ray_radial_knots") is None else self.config["ray_radial_knots"],
                                         center=self.config.get("ray_radial_center") or "learned")
        # ray_radial_projection: null / softmax = eq. 10 onto the radial camera's rays (blended in as a
        # residual); analytic = its closed-form projection (RadialCamera), blended in parameter space;
        # template_analytic = closed form while lambda_r is 0 (the camera is still the template), eq. 10 after
        self.radial_projection = self.config.get("ray_radial_projection") or "softmax"
        if self.radial_projection not in RADIAL_PROJECTIONS:
            raise ConfigError(f"model.ray_radial_projection: expected null or one of {RADIAL_PROJECTIONS}, "
                              f"got {self.radial_projection!r}")
        if self.radial_projection != "softmax" and self.ray_radial is None:
            raise ConfigError(f"model.ray_radial_projection: {self.radial_projection} needs camera_mode nrs_dummy/nrs_known "
                              f"with ray_residual: radial, got camera_mode {mode!r}, ray_residual {residual!r}")
        self.grid_symmetry = self.config.get("ray_grid_symmetry")
        if self.grid_symmetry not in (None, "vertical"):
            raise ConfigError(f"model.ray_grid_symmetry: expected null or 'vertical', got {self.grid_symmetry!r}")
        if self.grid_symmetry and learned and residual != "grid":
            raise ConfigError(f"model.ray_grid_symmetry: {self.grid_symmetry!r} needs model.ray_residual: grid, got {residual!r}")
        # model.intrinsics (pinhole_learned): per_frame = IntrinsicsHead on each image (Gordon et al. 2019); global =
        # one learned pinhole camera for the whole video, 4 parameters in the camera's lr group (train.ray_lr_scale)
        intrinsics = self.config.get("intrinsics") or "per_frame"
        if intrinsics not in INTRINSICS:
            raise ConfigError(f"model.intrinsics: expected null or one of {INTRINSICS}, got {intrinsics!r}")
        if intrinsics != "per_frame" and mode != "pinhole_learned":
            raise ConfigError(f"model.intrinsics: {intrinsics} needs camera_mode pinhole_learned, got {mode!r}")
        self.intrinsics_logits = nn.Parameter(dummy_intrinsics_logits()) if intrinsics == "global" else None
        self.depth_net = DepthRayNet(
            min_depth=float(self.config.get("min_depth", 0.1)), max_depth=float(self.config.get("max_depth", 100.0)),
            num_scales=int(self.config.get("num_scales", 1)), ray_surface=learned and residual == "decoder",
            intrinsics=mode == "pinhole_learned" and self.intrinsics_logits is None, pretrained=bool(self.config.get("pretrained", False)),
            init_depth=self.init_depth)
        self.pose_net = PoseNet(zero_init=pose_init == "zero", rotation_scale=rotation_scale)
        # model.pose_net: split (experimental): the rotation from a second PoseNet of the same design, the
        # translation from the first (it learns the turn where a shared network does not in
        # bench/diagnostics/pose_rotation.py, not in joint training: docs, session 35)
        self.rot_net = PoseNet(zero_init=pose_init == "zero", rotation_scale=rotation_scale) if pose_net == "split" else None
        self.register_buffer("lambda_r", torch.tensor(1.0))
        self.known = None  # (fx, fy, cx, cy) floats of a known pinhole
        if mode in ("pinhole_known", "template_known", "nrs_known"):
            self.known = _pinhole_params(meta, mode)
        self.analytic = None
        # oracle_projection: null = the analytic model where meta.json has one; softmax = the true rays
        # (rays.npy) through the softmax projection of eq. 10 even then: what the projection itself costs
        oracle_projection = self.config.get("oracle_projection")
        if oracle_projection not in (None, "softmax"):
            raise ConfigError(f"model.oracle_projection: expected null or 'softmax', got {oracle_projection!r}")
        if oracle_projection is not None and mode != "oracle":
            raise ConfigError(f"model.oracle_projection: only for camera_mode oracle, got camera_mode {mode!r}")
        if mode == "oracle":
            if meta and meta.get("model") in _ANALYTIC and oracle_projection is None:
                self.analytic = dict(meta)
            elif true_rays is None and oracle_projection is not None:
                raise ConfigError("model.oracle_projection softmax: expected the data's true rays (rays.npy), got none")
            elif true_rays is None:
                raise ConfigError(f"camera_mode oracle needs an analytic camera in meta.json or rays.npy, "
                                  f"got camera {None if not meta else meta.get('model')!r} and no rays")
        if mode in RAY_MODES:
            if mode == "nrs_dummy":
                q0 = cameras.Pinhole(*(self.dummy[n] for n in ("fx", "fy", "cx", "cy")), H, W).rays()
            else:
                k = self.known
                q0 = cameras.Pinhole(k["fx"], k["fy"], k["cx"], k["cy"], H, W).rays()
            self.register_buffer("template", q0.float())
        if mode == "oracle" and self.analytic is None:
            self.register_buffer("true_rays", F.normalize(true_rays.reshape(1, 3, H, W).float(), dim=1))
            tv = torch.ones(1, 1, H, W, dtype=torch.bool) if true_valid is None else true_valid.reshape(1, 1, H, W).bool()
            self.register_buffer("true_valid", tv)

    # ------------------------------------------------------------------------------------------
    def _flip_mask(self, flipped, batch, device):
        if flipped is None:
            return torch.zeros(batch, dtype=torch.bool, device=device)
        return flipped.to(device=device, dtype=torch.bool).reshape(batch)

    def _template_pinhole(self, flipped: torch.Tensor, B: int, device, dtype):
        """The pinhole camera whose rays are the template Q0 of a ray mode (flips followed like Q0)."""
        H, W = self.height, self.width
        k = self.known or self.dummy
        fx, fy, cx, cy = (torch.full((B,), k[n], dtype=dtype, device=device) for n in ("fx", "fy", "cx", "cy"))
        if self.mode != "nrs_dummy":
            cx = torch.where(flipped, (W - 1) - cx, cx)
        return cameras.Pinhole(fx, fy, cx, cy, H, W)

    def window_center(self, template, depth: torch.Tensor, T_ctx_from_tgt: torch.Tensor) -> torch.Tensor:
        """Window centres (B,H,W,2) of the patch-based association (sec. 4.3): where the template
        camera sees each target pixel's point, ``pi0(T D Q0)`` (Q0 the template rays, pi0 its pinhole
        projection, eq. 3), i.e. the target pixel moved by the template's flow for the same range.

        Centring the window on the target pixel itself (the paper) misses every match whose motion
        exceeds the window radius, which with a wide-angle template happens at the image edges (up to
        31 px at 64x96; those pixels are then flagged invalid and never train). The template flow is
        exact for ``template_known`` and close while the residual is small; where the template cannot
        project the point (behind its image plane) the window stays on the target pixel.
        """
        from nrs_lite import poses

        with torch.no_grad():
            P = poses.transform_points(T_ctx_from_tgt.detach(), depth.detach() * template.rays().to(depth.dtype))
            u, v, ok = template._project(P[:, 0], P[:, 1], P[:, 2])  # eq. 3, also outside the image
            # grazing points (< ~0.6 deg in front of the image plane) project far away: not a centre
            ok = ok & (P[:, 2] > 1e-2 * (P * P).sum(1).sqrt()) & torch.isfinite(u) & torch.isfinite(v)
            grid = cameras.pixel_grid(self.height, self.width, P.dtype, P.device)  # (1,H,W,2) pixel (u, v)
            return torch.where(ok[..., None], torch.stack([u, v], -1), grid.expand(*u.shape, 2))

    def _camera(self, out: dict, flipped: torch.Tensor, B: int, device, dtype, radial_analytic: bool = False):
        """The camera of this batch: a cameras.Camera (analytic) or a RaySurface (ray modes)."""
        H, W = self.height, self.width
        if self.mode in ("pinhole_known", "pinhole_dummy", "pinhole_learned"):
            if self.mode == "pinhole_learned":
                fx, fy, cx, cy = out["intrinsics"].to(dtype).unbind(1)
            else:
                k = self.known or self.dummy
                fx, fy, cx, cy = (torch.full((B,), k[n], dtype=dtype, device=device) for n in ("fx", "fy", "cx", "cy"))
                if self.mode == "pinhole_known":
                    cx = torch.where(flipped, (W - 1) - cx, cx)
            return cameras.Pinhole(fx, fy, cx, cy, H, W)
        if self.mode == "oracle" and self.analytic is not None:
            cam = cameras.from_meta(self.analytic, H, W, batch=B, dtype=dtype, device=device)
            if flipped.any():
                meta = dict(self.analytic)
                cx = torch.full((B,), float(meta["cx"]), dtype=dtype, device=device)
                meta["cx"] = torch.where(flipped, (W - 1) - cx, cx).tolist()
                cam = cameras.from_meta(meta, H, W, batch=B, dtype=dtype, device=device)
            return cam
        if self.mode == "oracle":
            q = self.true_rays.to(dtype).expand(B, 3, H, W)
            m = self.true_valid.expand(B, 1, H, W)
            q = torch.where(flipped.view(B, 1, 1, 1), flip_rays(q), q)
            m = torch.where(flipped.view(B, 1, 1, 1), m.flip(-1), m)
            return cameras.RaySurface(q, m)
        q0 = self.template.to(dtype).expand(B, 3, H, W)
        if self.ray_grid is not None or self.ray_radial is not None:
            # the camera's own residual (one for every frame): the flipped image sees the flipped surface
            if self.ray_grid is not None:
                r = F.interpolate(self.ray_grid.to(dtype), size=(H, W), mode="bilinear", align_corners=True)
                if self.grid_symmetry == "vertical":  # the residual of row v is that of row H-1-v with y negated
                    r = 0.5 * (r + r.flip(-2) * r.new_tensor([1.0, -1.0, 1.0]).view(1, 3, 1, 1))
            elif (self.radial_projection == "analytic" or radial_analytic
                  or (self.radial_projection == "template_analytic" and float(self.lambda_r) == 0.0)):
                return RadialCamera(self.ray_radial, self.lambda_r.to(dtype), flipped, dtype)
            else:  # Q_r = radial camera - template, blended in by lambda_r
                r = self.ray_radial(dtype) - q0[:1]
            q = cameras.unit(q0[:1] + self.lambda_r.to(dtype) * r).expand(B, 3, H, W)
            return cameras.RaySurface(torch.where(flipped.view(B, 1, 1, 1), flip_rays(q), q))
        if self.mode != "nrs_dummy":
            q0 = torch.where(flipped.view(B, 1, 1, 1), flip_rays(q0), q0)
        if out["ray_residual"] is None:
            return cameras.RaySurface(q0)
        q = cameras.unit(q0 + self.lambda_r.to(dtype) * out["ray_residual"].to(dtype))
        return cameras.RaySurface(q)

    def ray_parameters(self) -> list:
        """The camera's learned parameters: the ray surface's (decoder, grid or radial camera) or the learned
        pinhole's one camera (``model.intrinsics: global``); empty if none."""
        if self.intrinsics_logits is not None:
            return [self.intrinsics_logits]
        if self.depth_net.ray_decoder is not None:
            return list(self.depth_net.ray_decoder.parameters())
        if self.ray_radial is not None:
            return list(self.ray_radial.parameters())
        return [self.ray_grid] if self.ray_grid is not None else []

    @property
    def learns_rays(self) -> bool:
        """True when the camera has learned parameters (nrs_known / nrs_dummy, pinhole_learned's global camera)."""
        return bool(self.ray_parameters())

    def predict(self, image: torch.Tensor, flipped: torch.Tensor | None = None, radial_analytic: bool = False) -> dict:
        """Depth and rays for target images (B,3,H,W) in [0,1]; ``radial_analytic`` (``sched["radial_analytic"]``):
        a learned radial camera is returned as its analytic :class:`RadialCamera` even under the softmax.

        Returns a dict: ``depth`` (B,1,H,W) range along the unit rays, ``z_depth`` (B,1,H,W),
        ``rays`` (B,3,H,W) unit (OpenCV frame), ``camera`` (a cameras.Camera used for
        projection), ``intrinsics`` (B,4) or None, ``inv_depth`` (list, multi-scale network
        output), ``depth_scales`` (list of full-resolution range maps, one per scale),
        ``ray_residual`` or None, ``analytic`` (True when ``camera.project`` is closed-form),
        ``template`` (the pinhole camera of the template Q0 in the ray modes, else None).
        """
        if tuple(image.shape[-2:]) != (self.height, self.width):
            raise ValueError(f"image: expected (B,3,{self.height},{self.width}) as configured, got {tuple(image.shape)}")
        B = image.shape[0]
        flipped = self._flip_mask(flipped, B, image.device)
        out = self.depth_net(image)
        if self.intrinsics_logits is not None:  # model.intrinsics: global; a flipped image sees the camera mirrored
            fx, fy, cx, cy = intrinsics_from_logits(self.intrinsics_logits[None].expand(B, 4), self.height, self.width).unbind(1)
            out["intrinsics"] = torch.stack([fx, fy, torch.where(flipped, (self.width - 1) - cx, cx), cy], dim=1)
        cam = self._camera(out, flipped, B, image.device, image.dtype, radial_analytic)
        rays = cam.rays().expand(B, 3, self.height, self.width)
        # pinhole modes predict z-depth (eq. 2): range = z / Q_z; ray modes predict range (eq. 7)
        to_range = 1.0 / rays[:, 2:3].clamp_min(1e-6) if isinstance(cam, cameras.Pinhole) else None
        depth_scales = []
        for inv in out["inv_depth"]:
            if inv.shape[-2:] != image.shape[-2:]:
                inv = F.interpolate(inv, size=image.shape[-2:], mode="bilinear", align_corners=False)
            d = 1.0 / inv
            depth_scales.append(d * to_range if to_range is not None else d)
        depth = depth_scales[0]
        template = self._template_pinhole(flipped, B, image.device, image.dtype) if self.mode in RAY_MODES else None
        return {"depth": depth, "z_depth": depth * rays[:, 2:3], "rays": rays, "camera": cam, "template": template,
                "valid": cam.valid_mask(), "intrinsics": out["intrinsics"], "inv_depth": out["inv_depth"],
                "depth_scales": depth_scales, "ray_residual": out["ray_residual"],
                "analytic": not isinstance(cam, cameras.RaySurface)}

    def pose(self, target: torch.Tensor, context: torch.Tensor, offset: int = 1) -> torch.Tensor:
        """``T_ctx_from_tgt`` (B,4,4) from PoseNet's (translation, Euler angles) output; ``offset`` is the
        context's frame offset from the target (the data's ``context``, e.g. -1 / +1).

        ``pose_order: temporal`` (monodepth2, Godard et al. 2019): PoseNet sees the earlier frame first,
        so a past context's pose is the inverse of PoseNet(context, target). Both contexts then ask the
        network for the same forward motion. With ``pair`` (PoseNet(target, context) for every context)
        the untrained network predicts about the same motion for t-1 and t+1, one of them with the wrong
        sign; the minimum over contexts (eq. 5) then takes each pixel from the other and the wrong one is
        never corrected. On the fisheye drive every seed measured did this at step 150 (t-1 reversed in
        seed 2, t+1 in seed 0), and a seed whose t-1 is reversed loses the near road, which under
        forward motion only t-1 still sees (docs/learning_the_ray_surface.md, "Depth collapse").
        """
        from nrs_lite import poses

        inverse = self.pose_order == "temporal" and offset < 0
        first, second = (context, target) if inverse else (target, context)
        vec = self.pose_net(first, second)
        if self.rot_net is not None:  # model.pose_net: split - the rotation from its own network
            vec = torch.cat([vec[:, :3], self.rot_net(first, second)[:, 3:]], dim=1)
        T = poses.pose_vec_to_mat(vec, rotation="euler")
        return poses.invert(T) if inverse else T

    # ------------------------------------------------------------------------------------------
    def project(self, cam, points: torch.Tensor, sched: dict, center: torch.Tensor | None = None,
                ray_mask: torch.Tensor | None = None):
        """Project context-frame points with the batch's camera -> (uv, valid (B,H,W)).

        Ray surfaces use the softmax projection (eq. 10); a windowed search is centred on
        ``center`` (B,H,W,2) (e.g. :meth:`window_center`), else on each target pixel. Candidate
        rays are the camera's valid ones, and of those only where ``ray_mask`` (B,1,H,W) is True.

        With ``mask_candidates: match`` ``ray_mask`` limits the matches instead of the candidates:
        eq. 10's expectation runs over all of the camera's valid rays, and a match is valid only where
        the bilinear footprint of ``uv`` lies on ``ray_mask`` pixels. A mask that cuts the kernel
        (a mirror's inner and outer edge, a fisheye's image circle) pulls the soft match away from the
        cut; the rays learned through it then spread out at the edges to compensate
        (docs/learning_the_ray_surface.md, session 21). Experimental: with true depth and poses the
        radial camera learns the mirror better this way (3.1 against 5.7 degrees), but in joint training
        a dropped match costs nothing and the camera shrank towards its axis (47-49 degrees off at step 450).
        ``sched["mask_match"]`` (``schedules.mask_match_from``) switches a candidate mask to this mode
        part-way through training: from 50 % on, after the cut mask has moved the catadioptric radial
        camera out to the rim, it no longer shrinks, and its rays end 8-10 degrees off instead of 11-15.
        """
        if isinstance(cam, RadialCamera):
            # closed form; a learned camera has no domain edge of its own (a fisheye's image circle, a
            # mirror's ring): with ray_mask a match is valid only where its bilinear footprint is on the mask
            uv, valid = cam.project(points)
            return (uv, valid) if ray_mask is None else (uv, valid & warp.on_mask(ray_mask, uv))
        if not isinstance(cam, cameras.RaySurface):
            return cam.project(points)
        # schedules.mask_match_from: a candidate mask becomes a match mask from that fraction of training on
        match = self.mask_candidates == "match" or (self.mask_candidates and bool(sched.get("mask_match")))
        after = match and ray_mask is not None
        uv, valid = projection.softmax_project(points, cam.rays(), sched["temperature"], window=sched["window"],
                                               center=center if sched["window"] is not None else None,
                                               ray_mask=_candidates(cam, None if after else ray_mask), return_valid=True,
                                               coarse=bool(sched.get("coarse", False)))
        return uv, (valid & warp.on_mask(ray_mask, uv)) if after else valid

    def forward(self, target: torch.Tensor, contexts: torch.Tensor, sched: dict,
                net_input: torch.Tensor | None = None, net_contexts: torch.Tensor | None = None,
                target_mask: torch.Tensor | None = None, flipped: torch.Tensor | None = None,
                alpha: float = 0.85, smooth_weight: float = 1e-3, automask: bool = True,
                context_offsets=None, true_rotation: torch.Tensor | None = None,
                true_translation: torch.Tensor | None = None) -> dict:
        """Self-supervised loss of one batch (eq. 4), averaged over scales.

        Args:
            target: (B,3,H,W) target images the loss compares against.
            contexts: (B,C,3,H,W) context images (warped into the target).
            sched: schedule values (lambda_r, temperature, window, coarse), see schedules.py.
            net_input, net_contexts: the (colour-jittered) images the networks see; default
                ``target`` / ``contexts``.
            target_mask: (B,1,H,W) bool pixels that see the world (e.g. a mirror mask).
            flipped: (B,) bool, which items were flipped horizontally.
            context_offsets: each context's frame offset from the target (the data's ``context``);
                used by ``pose_order: temporal``; None = every context counts as later (+1).
            true_rotation: (B,C,3,3) or None. A diagnostic (``train.true_rotation``): each context's
                rotation taken from the truth, the translation still PoseNet's; what the loss reaches
                when the pose network's rotation is right.
            true_translation: (B,C,3) or None. The same for the translation (``train.true_translation``);
                with both given the warp uses the true poses, and depth learns their metric scale.

        With ``sched["ray_temperature"]`` set (``schedules.ray_temperature_pitches``) and a learned
        ray surface, the loss has two projections: depth and pose see the rays detached at
        ``sched["temperature"]``, the ray surface sees depth and pose detached at the (wider) ray
        temperature; each block thus gets its own partial derivative of eq. 4 with its own kernel
        (with the paper's decoder, the shared encoder learns from both). ``photometric`` reports the
        first projection's loss.

        Returns a dict: ``loss`` (scalar), ``photometric``, ``smoothness`` (detached floats),
        and for plotting ``pred`` (the target's :meth:`predict` dict), ``synth`` (list of
        synthesized targets at scale 0), ``mask`` (pixels used at scale 0).
        """
        from nrs_lite import poses

        net_input = target if net_input is None else net_input
        net_contexts = contexts if net_contexts is None else net_contexts
        with torch.no_grad():
            self.lambda_r.fill_(float(sched.get("lambda_r", 1.0)))
        pred = self.predict(net_input, flipped, radial_analytic=bool(sched.get("radial_analytic")))
        B, C = contexts.shape[:2]
        cam = pred["camera"]
        mask = pred["valid"].expand(B, 1, self.height, self.width)
        if target_mask is not None:
            mask = mask & target_mask.bool()
        # model.mask_candidates: context pixels that do not see the world (outside a fisheye's image
        # circle, a mirror's mask) are no candidates of eq. 10 either; the camera is the same in all frames
        cand = target_mask if (target_mask is not None and self.mask_candidates) else None
        offsets = [1] * C if context_offsets is None else [int(o) for o in context_offsets]
        if len(offsets) != C:
            raise ValueError(f"context_offsets: expected one offset per context ({C}), got {offsets}")
        Ts = [self.pose(net_input, net_contexts[:, c], offsets[c]) for c in range(C)]
        for name, given, label, shape in (("true_rotation", true_rotation, "(B, C, 3, 3)", (B, C, 3, 3)),
                                          ("true_translation", true_translation, "(B, C, 3)", (B, C, 3))):
            if given is not None and tuple(given.shape) != shape:
                raise ValueError(f"{name}: expected {label} = {shape}, got {tuple(given.shape)}")
        if true_rotation is not None or true_translation is not None:
            Ts = [poses._from_rt(T[:, :3, :3] if true_rotation is None else true_rotation[:, c].to(T),
                                 T[:, :3, 3] if true_translation is None else true_translation[:, c].to(T))
                  for c, T in enumerate(Ts)]
        # decoupled ray gradient (schedules.ray_temperature_pitches): depth and pose learn through a
        # projection onto the detached rays at the schedule's temperature; the rays learn through a
        # second projection of the detached points at the wider ray temperature
        # (a ray kernel equal to the schedule's is the joint projection: one projection, the same gradients)
        rt = sched.get("ray_temperature")
        split = (rt is not None and self.learns_rays and isinstance(cam, cameras.RaySurface) and float(sched.get("lambda_r", 1.0)) > 0
                 and not math.isclose(float(rt), float(sched["temperature"]), rel_tol=1e-6))
        rays_net = pred["rays"].detach() if split else pred["rays"]
        cam_net = cameras.RaySurface(rays_net, cam.valid_mask()) if split else cam
        temperature, ray_temperature = sched.get("temperature"), sched.get("ray_temperature")
        if sched.get("pitch_unit") and isinstance(cam, cameras.RaySurface):
            # schedules.temperature.pitch_of: surface -- widths in pitches of the surface searched now, over
            # the pixels the loss uses (a 190 deg fisheye's are ~2.7x further apart than the dummy template's)
            ratio = (projection.angular_pitch(rays_net.detach(), mask) / sched["pitch_unit"]) ** 2
            ratio = torch.nan_to_num(ratio, nan=1.0).clamp(1e-2, 1e2)
            temperature = temperature * ratio
            ray_temperature = None if ray_temperature is None else ray_temperature * ratio
        photo, smooth, ray_photo = 0.0, 0.0, 0.0
        first = None

        def synthesize(camera, points, Tc, centers, temperature):
            synths, masks = [], []
            for c in range(C):
                uv, valid = self.project(camera, poses.transform_points(Tc[c], points),
                                         dict(sched, temperature=temperature), center=centers[c], ray_mask=cand)
                synth, m = warp.warp(contexts[:, c], uv, valid)
                synths.append(synth)
                masks.append(m)
            return losses.reprojection_loss(target, synths, masks, contexts=list(contexts.unbind(1)),
                                            target_mask=mask, alpha=alpha, automask=automask), synths

        norm = None
        if self.depth_normalization == "mean_inverse" or self.depth_level_weight:
            # Wang et al. 2018: the loss sees depth scaled to a mean inverse depth of 1 per image (over
            # the loss's pixels), so the translation alone sets the scale and no global change of the
            # depth (all of it far, or a drifting scale) can take the parallax out of the warp; the
            # network's own scale is then free (docs/learning_the_ray_surface.md, session 15)
            inv0 = 1.0 / pred["depth_scales"][0]
            m = mask.to(inv0.dtype)
            norm = (inv0 * m).sum(dim=(2, 3), keepdim=True) / m.sum(dim=(2, 3), keepdim=True).clamp(min=1)
        level = None
        if self.depth_level_weight:
            # the level anchor: under depth normalisation the loss is blind to each depth map's level, so
            # nothing else holds it where the sigmoid has a gradient (PH-K's seed 2 saturated at
            # max_depth); pull each image's mean inverse depth towards that of model.init_depth (null:
            # sqrt(min * max), the middle of the sigmoid's range in log depth). There it is a gauge, not a
            # prior (the warp does not change); without the normalisation it picks the scale that depth
            # and translation share.
            net = self.depth_net
            ref = self.init_depth if self.init_depth is not None else math.sqrt(net.min_depth * net.max_depth)
            level = (norm.log() + math.log(ref)).pow(2).mean()
        if self.depth_normalization != "mean_inverse":
            norm = None
        elif self.normalized_depth is not None:
            norm = norm * float(self.normalized_depth)
        for s, depth in enumerate(pred["depth_scales"]):
            if norm is not None:
                depth = depth * norm
            points = depth * rays_net  # eq. 7 (S = 0); for a pinhole the same points as eq. 2
            centers = [None] * C  # window centres (no gradient), shared by both projections
            surface = self.center_mode == "surface" or bool(sched.get("surface_centers"))
            if sched["window"] is not None and surface and isinstance(cam, cameras.RaySurface):
                centers = [projection.surface_center(poses.transform_points(Ts[c].detach(), points.detach()),
                                                     rays_net.detach(), ray_mask=_candidates(cam, cand)) for c in range(C)]
            elif pred["template"] is not None and sched["window"] is not None and isinstance(cam, cameras.RaySurface):
                centers = [self.window_center(pred["template"], depth, Ts[c]) for c in range(C)]
            rep, synths = synthesize(cam_net, points, Ts, centers, temperature)
            sm = losses.smoothness_loss(pred["inv_depth"][s], target, mask) / (2 ** s)
            photo = photo + rep["loss"]
            smooth = smooth + sm
            if split:
                d = depth.detach()
                ray_rep, _ = synthesize(cam, d * pred["rays"], [T.detach() for T in Ts], centers, ray_temperature)
                ray_photo = ray_photo + ray_rep["loss"]
            if first is None:
                first = (synths, rep["mask"])
        n = len(pred["depth_scales"])
        photo, smooth = photo / n, smooth / n
        loss = losses.total_loss(photo, smooth, smooth_weight) + ray_photo / n
        if level is not None:
            loss = loss + float(self.depth_level_weight) * level
        return {"loss": loss, "photometric": float(photo.detach()), "smoothness": float(smooth.detach()),
                "pred": pred, "synth": first[0], "mask": first[1], "T_ctx_from_tgt": Ts}
