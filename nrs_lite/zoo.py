"""The camera zoo: five cameras that see the synthetic street, from pinhole to non-central.

``make_camera(name, height, width)`` returns a :class:`ZooCamera` for each name in
:data:`CAMERAS`. All of them share one interface (OpenCV camera frame: x right, y down,
z forward):

* ``rays()`` (1,3,H,W) unit rays Q, ``origins()`` (1,3,H,W) ray origins S (zeros for a central
  camera), so a pixel with range D sees P = S + D Q (paper eq. 7) - ``unproject(depth)``;
* ``valid_mask()`` (1,1,H,W) bool: pixels that see the world (fisheye image circle, the mirror
  ring of the catadioptric camera);
* ``project(points (B,3,H,W)) -> (uv (B,H,W,2), valid (B,H,W))`` with pixel centres at integers;
* ``to_meta()`` the "camera" entry of meta.json (``{"model": "ray_field", ...}`` when there is
  no parametric model - the rays are then stored in rays.npy/origins.npy);
* ``mount`` (4,4) float64 T_rig_from_cam: how the camera sits on the car, whose frame
  :func:`nrs_lite.synth.drive` moves (cam_to_world = rig_to_world @ mount);
* ``medium(image, range)`` what the medium between lens and scene does to the image (identity,
  except under water: range-dependent attenuation and veiling light).

The cameras:

``pinhole``       90 deg horizontal FOV, square pixels (paper eq. 2/3).
``fisheye``       Kannala-Brandt (cv2.fisheye) with 190 deg FOV; the image circle fits the
                  frame's height, pixels outside it are invalid (black).
``catadioptric``  unified (Mei) model, xi = 0.9, on the car roof 0.5 m above the rig camera,
                  *looking straight down* at its mirror: camera z = world down, camera -y =
                  driving direction, so the street is seen all around in a ring with forward at
                  the top of the image. The ring is the mirror: rays 50-110 deg from the
                  downward axis (i.e. from 40 deg below to 20 deg above the horizon); the centre
                  (the car itself) and the outside of the mirror are masked.
``underwater``    a pinhole (90 deg HFOV in air) behind a flat port: glass 12 mm thick, 10 cm in
                  front of the centre, refraction air -> glass -> water by Snell's law
                  (n = 1.0, 1.49, 1.333). Each ray leaves the port at its own point (origins), in
                  its own refracted direction: a truly non-central (axial) camera. Water
                  attenuates colour with range (red first) and adds blue-green veiling light.
``dashcam``       a 160-deg-diagonal fisheye behind a tilted, curved windshield: the glass acts as
                  a weak, varying prism that bends every ray by a smooth non-parametric field
                  (up to ~2 deg, strongest at the top). Mounted 8 deg pitched down. Central.

Projection without a closed form (underwater, dashcam) is a Gauss-Newton search over the
bilinearly interpolated ray field, started from the analytic model of the camera behind the
glass; it converges to the pixel whose ray passes through the point.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from nrs_lite import cameras
from nrs_lite.checks import is_int

__all__ = ["CAMERAS", "ZooCamera", "make_camera", "capture", "refract"]

CAMERAS = ("pinhole", "fisheye", "catadioptric", "underwater", "dashcam")


def refract(d: torch.Tensor, n: torch.Tensor, eta: float) -> torch.Tensor:
    """Snell's law in vector form: unit directions d (...,3) through a surface with unit normal n
    (facing against d), relative index eta = n_in / n_out. Total internal reflection -> NaN."""
    cos_i = -(d * n).sum(-1, keepdim=True)
    k = 1 - eta ** 2 * (1 - cos_i ** 2)
    return torch.where(k >= 0, eta * d + (eta * cos_i - torch.sqrt(k.clamp(min=0))) * n,
                       torch.full_like(d, math.nan))


def _rot_x(deg: float) -> torch.Tensor:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=torch.float64)


def _mount(R=None, t=(0.0, 0.0, 0.0)) -> torch.Tensor:
    T = torch.eye(4, dtype=torch.float64)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = torch.tensor(t, dtype=torch.float64)
    return T


def _sample(fields: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of fields (1 or B,C,H,W) at pixel coordinates uv (B,h,w,2) -> (B,C,h,w)."""
    H, W = fields.shape[-2:]
    grid = torch.stack([2 * uv[..., 0] / max(W - 1, 1) - 1, 2 * uv[..., 1] / max(H - 1, 1) - 1], -1)
    src = fields.expand(uv.shape[0], -1, -1, -1)
    return F.grid_sample(src, grid, mode="bilinear", padding_mode="border", align_corners=True)


class ZooCamera:
    """One camera of the zoo (see the module docstring for the interface and the five cameras).

    ``model`` is the analytic nrs_lite camera when there is one (pinhole, fisheye, catadioptric)
    and None for the ray-field cameras; ``base`` is the analytic camera behind the glass that
    seeds the projection search of a ray-field camera.
    """

    def __init__(self, name, height, width, rays, origins=None, valid=None, model=None, base=None,
                 mount=None, meta=None, ray_ok=None, init=None, medium=None):
        self.name, self.height, self.width = name, height, width
        self._rays = rays
        self._origins = torch.zeros_like(rays) if origins is None else origins
        self._valid = torch.ones(1, 1, height, width, dtype=torch.bool) if valid is None else valid
        self.model, self.base = model, base
        self.mount = _mount() if mount is None else mount
        self._meta = meta
        self._ray_ok = ray_ok
        self._init = init
        self._medium = medium
        self.central = origins is None

    def __repr__(self) -> str:
        kind = type(self.model).__name__ if self.model is not None else "ray field"
        return f"ZooCamera({self.name!r}, {kind}, H={self.height}, W={self.width}, central={self.central})"

    # -- rays -----------------------------------------------------------------------------------
    def rays(self) -> torch.Tensor:
        """Unit rays Q (1,3,H,W), camera frame."""
        return self._rays

    def origins(self) -> torch.Tensor:
        """Ray origins S (1,3,H,W), camera frame (zeros for a central camera)."""
        return self._origins

    def valid_mask(self) -> torch.Tensor:
        """(1,1,H,W) bool: pixels that see the world."""
        return self._valid

    def unproject(self, depth: torch.Tensor) -> torch.Tensor:
        """Points P = S + D Q (B,3,H,W) for a range map D (B,1,H,W) (paper eq. 7)."""
        cameras.check_map(depth, "depth", 1, size=(self.height, self.width))
        return self._origins.to(depth) + depth * self._rays.to(depth)

    def to_meta(self) -> dict:
        """The meta.json "camera" entry: the analytic model's, else {"model": "ray_field", ...}."""
        return dict(self._meta) if self._meta is not None else self.model.to_meta()

    def medium(self, image: torch.Tensor, range_: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """Apply the medium (under water: attenuation + veiling light over ``range_``) to images."""
        return image if self._medium is None else self._medium(image, range_, valid)

    # -- projection -------------------------------------------------------------------------------
    def project(self, points: torch.Tensor, iterations: int = 8):
        """Camera-frame points (B,3,H',W') -> (uv (B,H',W',2) px, valid (B,H',W') bool).

        Analytic cameras use their model (plus the zoo's mask); ray-field cameras search the
        ray field with Gauss-Newton from the analytic camera behind the glass. ``valid`` means:
        a pixel's ray passes through the point (angular residual < 1e-3 rad), inside the
        image and the camera's mask.
        """
        cameras.check_map(points, "points", 3)
        if self.model is not None:
            uv, valid = self.model.project(points.to(device=self.model.device, dtype=self.model.dtype))
            uv, valid = uv.to(points), valid.to(points.device)
            if self._ray_ok is not None:
                valid = valid & self._ray_ok(F.normalize(points, dim=1))
            return uv, valid
        return self._search(points, iterations)

    def _residual(self, points, uv):
        f = _sample(torch.cat([self._origins, self._rays], 1).to(points), uv)
        o, q = f[:, :3], F.normalize(f[:, 3:], dim=1)
        return F.normalize(points - o, dim=1) - q  # (B,3,h,w)

    def _search(self, points, iterations):
        H, W = self.height, self.width
        lim = torch.tensor([W - 1.0, H - 1.0], dtype=points.dtype, device=points.device)
        uv = torch.minimum(torch.maximum(self._init(points).to(points.device), torch.zeros_like(lim)), lim)
        h = 0.25
        ex = torch.tensor([1.0, 0.0], dtype=points.dtype, device=points.device)
        ey = torch.tensor([0.0, 1.0], dtype=points.dtype, device=points.device)
        for _ in range(iterations):
            r = self._residual(points, uv)
            # one-sided differences that stay inside the image (the field is clamped outside)
            hs = torch.where(uv + h > lim, -h, h)
            ju = (self._residual(points, uv + hs * ex) - r) / hs[..., 0][:, None]
            jv = (self._residual(points, uv + hs * ey) - r) / hs[..., 1][:, None]
            a, b, c = (ju * ju).sum(1), (ju * jv).sum(1), (jv * jv).sum(1)
            gu, gv = (ju * r).sum(1), (jv * r).sum(1)
            a, c = a * (1 + 1e-6) + 1e-12, c * (1 + 1e-6) + 1e-12
            det = a * c - b * b
            du = -(c * gu - b * gv) / det
            dv = -(a * gv - b * gu) / det
            step = torch.stack([du, dv], -1)
            norm = step.norm(dim=-1, keepdim=True)
            step = step * (8.0 / norm.clamp(min=8.0))  # trust region: at most 8 px per step
            uv = torch.minimum(torch.maximum(uv + torch.nan_to_num(step), torch.zeros_like(lim)), lim)
        err = self._residual(points, uv).norm(dim=1)
        ui = uv[..., 0].round().long().clamp(0, W - 1)
        vi = uv[..., 1].round().long().clamp(0, H - 1)
        inside_mask = self._valid[0, 0].to(points.device)[vi, ui]
        return uv, (err < 1e-3) & inside_mask


# ----------------------------------------------------------------------------------------------
# the five cameras
# ----------------------------------------------------------------------------------------------
def _pinhole(height, width, hfov_deg=90.0):
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    return cameras.Pinhole(f, f, (width - 1) / 2, (height - 1) / 2, height, width)


def _angle_from_axis(q: torch.Tensor) -> torch.Tensor:
    """Angle (B,H,W) of unit rays (B,3,H,W) from the optical axis +z."""
    return torch.atan2(q[:, :2].norm(dim=1), q[:, 2])


def make_camera(name: str, height: int, width: int) -> ZooCamera:
    """A zoo camera ``name`` (one of :data:`CAMERAS`) for images of height x width pixels."""
    if name not in CAMERAS:
        raise ValueError(f"expected camera name one of {CAMERAS}, got {name!r}")
    for label, v in (("height", height), ("width", width)):
        if not is_int(v) or v < 8:
            raise ValueError(f"expected {label} to be an int >= 8, got {v!r}")
    H, W = height, width
    if name == "pinhole":
        cam = _pinhole(H, W)
        return ZooCamera(name, H, W, cam.rays(), valid=cam.valid_mask(), model=cam)

    if name == "fisheye":
        theta_max = math.radians(95.0)
        k = (0.03, -0.006, 0.0006, 0.0)
        td = theta_max * (1 + k[0] * theta_max ** 2 + k[1] * theta_max ** 4 + k[2] * theta_max ** 6)
        f = 0.97 * (min(H, W) / 2) / td
        cam = cameras.KannalaBrandt(f, f, (W - 1) / 2, (H - 1) / 2, *k, H, W, max_theta=theta_max)
        return ZooCamera(name, H, W, cam.rays(), valid=cam.valid_mask(), model=cam)

    if name == "catadioptric":
        xi, th_in, th_out = 0.9, math.radians(50.0), math.radians(110.0)
        m_out = math.sin(th_out) / (math.cos(th_out) + xi)
        f = 0.98 * (min(H, W) / 2) / m_out
        cam = cameras.Unified(f, f, (W - 1) / 2, (H - 1) / 2, xi, H, W)
        rays = cam.rays()

        def ray_ok(q):
            a = _angle_from_axis(q)
            return (a >= th_in) & (a <= th_out)

        valid = cam.valid_mask() & ray_ok(rays)[:, None]
        R = torch.tensor([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=torch.float64)  # z_cam = down
        return ZooCamera(name, H, W, rays, valid=valid, model=cam, mount=_mount(R, (0.0, -0.5, 0.0)),
                         ray_ok=ray_ok)

    if name == "underwater":
        cam = _pinhole(H, W)
        d_port, thick, n_air, n_glass, n_water = 0.10, 0.012, 1.0, 1.49, 1.333
        q = cam.rays().double()
        nrm = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64).view(1, 3, 1, 1)
        qq = q.permute(0, 2, 3, 1)
        p1 = qq * (d_port / qq[..., 2:3])  # inner port surface z = d
        g = refract(qq, nrm.view(3), n_air / n_glass)
        p2 = p1 + g * (thick / g[..., 2:3])  # outer port surface z = d + thick
        w = refract(g, nrm.view(3), n_glass / n_water)
        rays = F.normalize(w, dim=-1).permute(0, 3, 1, 2).float()
        origins = p2.permute(0, 3, 1, 2).float()
        beta = torch.tensor([0.08, 0.035, 0.025]).view(1, 3, 1, 1)
        water = torch.tensor([0.04, 0.30, 0.36]).view(1, 3, 1, 1)

        def medium(image, rng, valid=None):
            r = rng if valid is None else torch.where(valid, rng, torch.full_like(rng, 1e3))
            att = torch.exp(-beta.to(image) * r)
            return image * att + water.to(image) * (1 - att)

        def init(points):  # invert Snell for the direction from the port centre: a "virtual pinhole"
            p = points.double()
            rad = p[:, :2].norm(dim=1)
            z = (p[:, 2] - d_port - thick).clamp(min=1e-6)
            sin_w = rad / torch.sqrt(rad ** 2 + z ** 2)
            sin_a = (n_water / n_air * sin_w).clamp(max=0.999)
            tan_a = sin_a / torch.sqrt(1 - sin_a ** 2)
            scale = tan_a / rad.clamp(min=1e-12)
            u = float(cam.fx[0]) * p[:, 0] * scale + float(cam.cx[0])
            v = float(cam.fy[0]) * p[:, 1] * scale + float(cam.cy[0])
            return torch.stack([u, v], -1).to(points.dtype)

        meta = {"model": "ray_field", "zoo": name, "central": False,
                "description": "pinhole (HFOV 90 deg) behind a flat port: Snell refraction air-glass-water",
                "port_distance_m": d_port, "port_thickness_m": thick,
                "refractive_indices": [n_air, n_glass, n_water], "in_air": cam.to_meta()}
        return ZooCamera(name, H, W, rays, origins=origins, base=cam, meta=meta, init=init, medium=medium)

    # dashcam
    k = (0.02, -0.004, 0.0, 0.0)
    corner = math.radians(80.0)
    td = corner * (1 + k[0] * corner ** 2 + k[1] * corner ** 4)
    f = math.hypot(W / 2, H / 2) / td
    base = cameras.KannalaBrandt(f, f, (W - 1) / 2, (H - 1) / 2, *k, H, W)
    q = base.rays().double()
    rays = windshield(q).float()

    def init(points):
        uv, _ = base.project(points.detach().float().cpu())
        return uv.to(points)

    meta = {"model": "ray_field", "zoo": name, "central": True,
            "description": "Kannala-Brandt fisheye (160 deg diagonal) behind a tilted curved windshield",
            "behind_glass": base.to_meta()}
    return ZooCamera(name, H, W, rays, base=base, meta=meta, init=init, mount=_mount(_rot_x(-8.0)))


def windshield(q: torch.Tensor, strength: float = 1.0) -> torch.Tensor:
    """Bend unit rays q (B,3,H,W) by a tilted, curved windshield: a smooth deviation field.

    The glass is modelled as a thin prism whose wedge angle varies smoothly over the windshield
    (thicker and more inclined at the top, curved at the sides, slightly wavy): each ray turns by
    a small angle (up to ~2 deg) in the tangent plane. No parametric camera model has this form.
    """
    x, y = q[:, 0:1], q[:, 1:2]
    dev_y = 0.03 * (0.6 - y).clamp(min=0) ** 2 + 0.004 * torch.sin(3 * x + 1) * torch.cos(2 * y)
    dev_x = 0.02 * x * (0.6 - y) + 0.004 * torch.cos(4 * y + 0.5 * x)
    delta = strength * torch.cat([dev_x, dev_y, torch.zeros_like(x)], 1)
    delta = delta - (delta * q).sum(1, keepdim=True) * q  # tangent to the unit sphere
    return F.normalize(q + delta, dim=1)


# ----------------------------------------------------------------------------------------------
# rendering through a zoo camera
# ----------------------------------------------------------------------------------------------
def capture(scene, camera: ZooCamera, rig_to_world: torch.Tensor, supersample: int = 2,
            max_range: float = 100.0, seed: int = 0, medium: bool = True) -> dict:
    """Render frames of ``scene`` through ``camera`` on a car at poses rig_to_world (N,4,4).

    Returns :func:`nrs_lite.synth.render`'s dict with the camera's mask and medium applied
    (image black and range 0 outside the mask) plus ``cam_to_world`` (N,4,4) float64 =
    rig_to_world @ camera.mount. ``medium=False`` skips the medium (pure geometry).
    """
    from nrs_lite import synth

    cam_to_world = rig_to_world.double() @ camera.mount
    origins = None if camera.central else camera.origins()
    out = synth.render(scene, camera.rays(), cam_to_world, origins=origins, supersample=supersample,
                       max_range=max_range, seed=seed)
    mask = camera.valid_mask().to(out["valid"].device)
    if medium:
        out["image"] = camera.medium(out["image"], out["range"], out["valid"])
    out["image"] = torch.where(mask, out["image"], torch.zeros_like(out["image"]))
    out["valid"] = out["valid"] & mask
    for key in ("range", "z_depth", "normals"):
        out[key] = torch.where(out["valid"], out[key], torch.zeros_like(out[key]))
    out["cam_to_world"] = cam_to_world
    return out
