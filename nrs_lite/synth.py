"""Procedural urban street ("urban canyon"), a smooth drive through it, and a ray-field renderer.

The renderer only needs rays: give it any ray field Q (B,3,H,W) in the camera frame (and, for a
non-central camera, per-pixel origins S (B,3,H,W)) plus camera poses, and it returns the image
and exact ground truth (range along the ray, z-depth, normals, a hit mask). So every camera of
the paper - pinhole, fisheye, catadioptric, a camera underwater or behind a windshield, or a
learned ray surface - renders the same world. A ray is P(t) = S + t Q (paper eq. 7), and the
returned ``range`` is t, the distance along the unit ray from its origin.

World frame (metres): x to the right of the street, y down, z forward along the street - the
OpenCV frame of a forward-looking car camera at identity rotation. The camera rides at y = 0,
the road surface is the plane y = ``scene.ground_y`` (= +1.5, the camera height). The street
centre line is x = 0; the car drives in the right lane (x ~ +1.7) towards +z.

Street layout (|x| in metres): driving lanes 0-3.2 (dashed centre line, solid edge lines),
parking strip 3.2-6 with parked cars, kerb at 6, sidewalk 6-10 (15 cm high) with poles, signs and
trees, building facades from 9-10.5 back to 25, with alleys between some buildings.

Everything is an analytic primitive - the ground plane, axis-aligned boxes, vertical cylinders
and axis-aligned ellipsoids - so ray casting is a few vectorised torch operations. Textures are
procedural (multi-octave value noise, bricks, panels, window grids, asphalt, paving, lane
markings) evaluated at the hit point, so they have detail at every scale; shading is Lambertian
with a fixed sun plus ambient light, distant surfaces fade into the horizon colour (fog), and the
sky is a gradient with clouds at infinity. Anti-aliasing: each pixel averages ``supersample**2``
stratified, jittered sub-pixel rays bilinearly interpolated from the ray field; ground truth
comes from the pixel's own (centre) ray.

Determinism: ``urban_canyon(seed)`` draws everything from a ``torch.Generator`` seeded with
``seed``; textures use an integer hash; the sub-pixel jitter is fixed by ``render(seed=)``
per pixel (not per frame), so a frame renders bit-identically alone or in a batch.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path

import torch
import torch.nn.functional as F

from nrs_lite.checks import is_int

__all__ = ["Scene", "urban_canyon", "drive", "render", "write_sequence", "write_preset", "value_noise", "fbm"]

# material kinds
GROUND, SIDEWALK, FACADE, POLE, TRUNK, CROWN, CAR, CABIN, SIGN = range(9)
KIND_NAMES = ("ground", "sidewalk", "facade", "pole", "trunk", "crown", "car", "cabin", "sign")

SKY_ZENITH = (0.28, 0.45, 0.78)
SKY_HORIZON = (0.78, 0.84, 0.90)


@dataclass
class Scene:
    """An urban street made of analytic primitives (world frame: x right, y down, z forward).

    Each primitive row indexes the material table (``mat_kind``, ``mat_color``, ``mat_param``,
    ``mat_seed``). Boxes are (lo xyz, hi xyz); cylinders are vertical: (cx, cz, radius, y_top,
    y_bottom) with y_top < y_bottom (y is down); ellipsoids are (centre xyz, radii xyz).
    ``small`` flags primitives culled beyond ``small_cull`` metres (cars, poles, trees).
    """

    seed: int
    length: float
    ground_y: float
    lane_x: float
    boxes: torch.Tensor  # (M,6)
    box_mat: torch.Tensor  # (M,) long
    cylinders: torch.Tensor  # (K,5)
    cyl_mat: torch.Tensor  # (K,)
    ellipsoids: torch.Tensor  # (E,6)
    ell_mat: torch.Tensor  # (E,)
    mat_kind: torch.Tensor  # (T,) long
    mat_color: torch.Tensor  # (T,3)
    mat_param: torch.Tensor  # (T,4)
    mat_seed: torch.Tensor  # (T,) long
    box_small: torch.Tensor  # (M,) bool
    cyl_small: torch.Tensor  # (K,) bool
    ground_mat: int = 0
    sun: torch.Tensor = field(default_factory=lambda: F.normalize(torch.tensor([-0.45, -1.0, -0.35]), dim=0))
    ambient: float = 0.42
    fog_start: float = 60.0
    fog_end: float = 180.0
    small_cull: float = 120.0

    def to(self, device=None, dtype=None) -> "Scene":
        """A copy with float tensors in ``dtype`` and all tensors on ``device``."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, torch.Tensor):
                v = v.to(device=device, dtype=dtype) if v.is_floating_point() and dtype else v.to(device=device)
            out[f.name] = v
        return Scene(**out)

    def __repr__(self) -> str:
        return (f"Scene(seed={self.seed}, length={self.length:.0f} m, boxes={len(self.boxes)}, "
                f"cylinders={len(self.cylinders)}, ellipsoids={len(self.ellipsoids)})")


# ----------------------------------------------------------------------------------------------
# procedural noise (integer hash -> lattice values -> smooth interpolation), any device
# ----------------------------------------------------------------------------------------------
def _hash(ints: torch.Tensor, seed) -> torch.Tensor:
    """Integer lattice coordinates (..., D) int64 (+ seed, int or tensor) -> uniform [0,1)."""
    primes = (73856093, 19349663, 83492791, 2654435761)
    h = torch.as_tensor(seed, dtype=torch.int64, device=ints.device) * 974634871 + 12345
    for i in range(ints.shape[-1]):
        h = h ^ (ints[..., i] * primes[i % 4])
        h = (h ^ (h >> 15)) * 2246822519
        h = h & 0xFFFFFFFF
    h = (h ^ (h >> 13)) * 3266489917
    h = (h ^ (h >> 16)) & 0xFFFFFF
    return h.to(torch.float32) / float(0xFFFFFF)


def value_noise(p: torch.Tensor, seed=0) -> torch.Tensor:
    """Smooth value noise in [0,1] at points p (..., D) (D = 2 or 3), lattice spacing 1."""
    base = torch.floor(p)
    f = p - base
    s = f * f * (3 - 2 * f)
    base = base.to(torch.int64)
    d = p.shape[-1]
    out = torch.zeros(p.shape[:-1], dtype=p.dtype, device=p.device)
    for corner in range(2 ** d):
        offs = torch.tensor([(corner >> i) & 1 for i in range(d)], dtype=torch.int64, device=p.device)
        w = torch.where(offs.bool(), s, 1 - s).prod(-1)
        out = out + w * _hash(base + offs, seed).to(p.dtype)
    return out


def fbm(p: torch.Tensor, octaves: int = 4, seed=0, lacunarity: float = 2.03, gain: float = 0.5,
        footprint: torch.Tensor | None = None) -> torch.Tensor:
    """Fractal (multi-octave) value noise in [0,1] at points p (..., D).

    ``footprint`` (...) is the pixel's footprint in the units of p: octaves finer than about
    two footprints fade to their mean (texture anti-aliasing, like mip-mapping).
    """
    total, amp, norm = 0.0, 1.0, 0.0
    for o in range(octaves):
        n = value_noise(p * (lacunarity ** o) + 17.17 * o, seed + 101 * o)
        if footprint is not None:
            w = (1.5 - 2.0 * footprint * lacunarity ** o).clamp(0, 1)
            n = w * n + (1 - w) * 0.5
        total = total + amp * n
        norm += amp
        amp *= gain
    return total / norm


def _fade(value, cell, footprint, mean=0.5):
    """Blend a per-cell pattern value towards its mean once cells shrink below the footprint."""
    if footprint is None:
        return value
    a = (footprint / cell - 0.5).clamp(0, 1)
    return (1 - a) * value + a * mean


# ----------------------------------------------------------------------------------------------
# scene generation
# ----------------------------------------------------------------------------------------------
def urban_canyon(seed: int = 0, length: float = 700.0) -> Scene:
    """A deterministic procedural street of ``length`` metres along +z (world frame in module doc).

    Contents: asphalt road with lane markings and zebra crossings, kerbs and paved sidewalks,
    building blocks of varied width/height/setback with brick, stone-panel or plaster facades,
    window grids, doors and shop fronts, alleys, street lamps and sign posts, trees (cylinder
    trunk + ellipsoid crown) and parked cars (body + cabin boxes). Enough street for a drive of
    ~700 frames at 10 fps (see :func:`drive`).
    """
    if not is_int(seed):
        raise TypeError(f"expected seed to be an int, got {type(seed).__name__}")
    if not length >= 100:
        raise ValueError(f"expected length >= 100 m, got {length!r}")
    g = torch.Generator().manual_seed(seed)

    def U(a=0.0, b=1.0):
        return a + (b - a) * torch.rand((), generator=g).item()

    ground_y = 1.5
    z_min, z_max = -60.0, length
    mats = []  # (kind, color, param, seed)

    def material(kind, color, param=(0, 0, 0, 0)):
        mats.append((kind, tuple(color), tuple(float(x) for x in param), len(mats) + 7919 * seed))
        return len(mats) - 1

    m_ground = material(GROUND, (0.30, 0.30, 0.31))
    boxes, box_mat, cyls, cyl_mat, ells, ell_mat = [], [], [], [], [], []
    small_box, small_cyl = [], []
    kerb_top = ground_y - 0.15
    for side in (-1, 1):
        m_side = material(SIDEWALK, (0.60 + U(-0.05, 0.05), 0.58, 0.55), (0.5 + 0.1 * U(), 0, 0, 0))
        lo, hi = sorted((side * 6.0, side * 11.0))
        boxes.append((lo, kerb_top, z_min, hi, ground_y + 0.5, z_max))
        box_mat.append(m_side)
        small_box.append(False)
        # building blocks with alleys
        z = z_min
        while z < z_max:
            width = U(8.0, 22.0)
            height = U(6.0, 26.0) if U() > 0.15 else U(28.0, 40.0)
            setback = 9.0 + (U(0.0, 1.5) if U() > 0.5 else 0.0)
            style = int(U() * 3)  # 0 brick, 1 stone panels, 2 plaster
            hue = U()
            if style == 0:
                color = (0.55 + 0.15 * hue, 0.28 + 0.08 * U(), 0.20 + 0.05 * U())
            elif style == 1:
                color = (0.62 + 0.2 * hue,) * 1 + (0.60 + 0.15 * hue, 0.55 + 0.12 * hue)
            else:
                color = (0.75 + 0.2 * U(), 0.70 + 0.2 * U(), 0.55 + 0.3 * U())
            floor_h = U(2.9, 3.6)
            win_spacing = U(2.2, 3.4)
            m = material(FACADE, color, (style, floor_h, win_spacing, U(0.2, 0.6)))
            lo, hi = sorted((side * setback, side * 25.0))
            boxes.append((lo, ground_y - height, z, hi, ground_y, min(z + width, z_max + 30)))
            box_mat.append(m)
            small_box.append(False)
            z += width + (U(2.0, 5.0) if U() < 0.25 else 0.0)
        # street furniture along the sidewalk
        z = z_min + U(0, 10)
        while z < z_max:
            kind = U()
            if kind < 0.45:  # tree
                m_trunk = material(TRUNK, (0.32 + 0.05 * U(), 0.22, 0.14))
                m_crown = material(CROWN, (0.18 + 0.1 * U(), 0.38 + 0.15 * U(), 0.12 + 0.06 * U()))
                x = side * U(7.2, 8.0)
                r = U(0.12, 0.2)
                crown_r = (U(1.3, 2.0), U(1.1, 1.8), U(1.3, 2.0))
                cy = ground_y - 0.15 - U(2.6, 3.4) - crown_r[1] * 0.6
                cyls.append((x, z, r, cy, kerb_top))
                cyl_mat.append(m_trunk)
                small_cyl.append(True)
                ells.append((x, cy, z, *crown_r))
                ell_mat.append(m_crown)
            elif kind < 0.8:  # street lamp / sign post
                m_pole = material(POLE, (0.35 + 0.2 * U(),) * 3)
                x = side * 6.5
                top = kerb_top - U(3.0, 6.0)
                cyls.append((x, z, 0.07, top, kerb_top))
                cyl_mat.append(m_pole)
                small_cyl.append(True)
                if U() < 0.6:  # a sign facing the traffic
                    col = [(0.75, 0.12, 0.1), (0.1, 0.25, 0.7), (0.85, 0.7, 0.1)][int(U() * 3)]
                    m_sign = material(SIGN, col, (U(), 0, 0, 0))
                    s = U(0.5, 0.8)
                    boxes.append((x - s / 2, top, z - 0.1, x + s / 2, top + s, z - 0.06))
                    box_mat.append(m_sign)
                    small_box.append(True)
            z += U(7.0, 20.0)
        # parked cars
        z = z_min + U(0, 8)
        while z < z_max:
            if U() < 0.6:
                length_c, width_c = U(3.8, 4.9), U(1.65, 1.9)
                x = side * U(4.4, 4.8)
                hb = U(0.65, 0.85)
                color = [(U(0.1, 0.9), U(0.1, 0.9), U(0.1, 0.9)), (0.9, 0.9, 0.92), (0.08, 0.08, 0.09),
                         (0.55, 0.56, 0.6)][int(U() * 4)]
                m_car = material(CAR, color)
                m_cab = material(CABIN, color, (U(0.2, 0.35), 0, 0, 0))
                bottom = ground_y - 0.18
                boxes.append((x - width_c / 2, bottom - hb, z, x + width_c / 2, bottom, z + length_c))
                box_mat.append(m_car)
                small_box.append(True)
                cab_len = length_c * U(0.5, 0.62)
                cz = z + length_c * U(0.18, 0.3)
                boxes.append((x - width_c / 2 + 0.08, bottom - hb - U(0.45, 0.6), cz,
                              x + width_c / 2 - 0.08, bottom - hb, cz + cab_len))
                box_mat.append(m_cab)
                small_box.append(True)
                z += length_c + U(0.8, 3.0)
            else:
                z += U(4.0, 12.0)

    def t(x, dtype=torch.float32):
        return torch.tensor(x, dtype=dtype)

    scene = Scene(
        seed=seed, length=float(length), ground_y=ground_y, lane_x=1.7,
        boxes=t(boxes).reshape(-1, 6), box_mat=t(box_mat, torch.int64),
        cylinders=t(cyls).reshape(-1, 5), cyl_mat=t(cyl_mat, torch.int64),
        ellipsoids=t(ells).reshape(-1, 6), ell_mat=t(ell_mat, torch.int64),
        mat_kind=t([m[0] for m in mats], torch.int64), mat_color=t([m[1] for m in mats]),
        mat_param=t([m[2] for m in mats]), mat_seed=t([m[3] for m in mats], torch.int64),
        box_small=t(small_box, torch.bool), cyl_small=t(small_cyl, torch.bool), ground_mat=m_ground,
    )
    return scene


# ----------------------------------------------------------------------------------------------
# trajectory
# ----------------------------------------------------------------------------------------------
def _rotation(yaw, pitch, roll):
    """R = R_y(yaw) R_x(pitch) R_z(roll) (OpenCV frame: yaw about the down axis), (N,3,3)."""
    cy, sy, cp, sp, cr, sr = (torch.cos(yaw), torch.sin(yaw), torch.cos(pitch), torch.sin(pitch),
                              torch.cos(roll), torch.sin(roll))
    o, z = torch.ones_like(yaw), torch.zeros_like(yaw)
    Ry = torch.stack([cy, z, sy, z, o, z, -sy, z, cy], -1).view(-1, 3, 3)
    Rx = torch.stack([o, z, z, z, cp, -sp, z, sp, cp], -1).view(-1, 3, 3)
    Rz = torch.stack([cr, -sr, z, sr, cr, z, z, z, o], -1).view(-1, 3, 3)
    return Ry @ Rx @ Rz


def drive(scene: Scene, n_frames: int, fps: float = 10.0, start: float = 0.0, pan_deg: float = 0.0,
          nod_deg: float = 0.0, look_phase_deg: float = 0.0) -> torch.Tensor:
    """Camera poses cam_to_world (N,4,4) float64 of a smooth drive along the street's right lane.

    Speed varies smoothly between ~5.5 and ~9 m/s; the car weaves gently inside its lane (two
    sinusoids in x(z)), so heading changes by up to a few degrees; pitch and roll oscillate by
    < 1 degree (suspension) and the camera bobs by ~1 cm. Deterministic from ``scene.seed``.
    ``start`` (m) shifts the starting point along the street.

    ``pan_deg`` / ``nod_deg`` add a camera that looks around: yaw oscillating by +-pan_deg (period
    3.1 s) and pitch by +-nod_deg (period 2.3 s). Rotation is what makes the camera model observable
    from video: under pure forward translation every point moves along its epipolar line through
    the focus of expansion by an amount set by its unknown depth, so any monotone radial profile of
    the rays explains the flow with a suitably distorted depth; rotational flow does not depend on
    depth and pins the profile down. ``look_phase_deg`` shifts both oscillations' phase: drives with
    the same seed and start then pass the same places with another look-around (another turn where
    the street looks the same).
    """
    if not is_int(n_frames) or n_frames < 1:
        raise ValueError(f"expected n_frames to be a positive int, got {n_frames!r}")
    if not fps > 0:
        raise ValueError(f"expected fps > 0, got {fps!r}")
    if not start >= 0:  # (NaN fails too) the street begins at z = 0 for the car
        raise ValueError(f"expected start >= 0 m along the street, got {start!r}")
    g = torch.Generator().manual_seed(scene.seed + 1)
    ph = (torch.rand(8, generator=g, dtype=torch.float64) * 2 * math.pi).tolist()
    t = torch.arange(n_frames, dtype=torch.float64) / fps
    w = 2 * math.pi / 19.0
    # z(t) = integral of speed v(t) = 7.25 + 1.75 sin(w t + ph0)
    z = 5.0 + start + 7.25 * t - 1.75 / w * (torch.cos(w * t + ph[0]) - math.cos(ph[0]))
    if float(z[-1]) > scene.length - 100.0:
        raise ValueError(f"expected a drive that fits the {scene.length:.0f} m street, got {n_frames} frames "
                         f"at {fps} fps ending at z = {float(z[-1]):.0f} m (use fewer frames or a longer scene)")

    def x_of(z):
        return scene.lane_x + 0.45 * torch.sin(2 * math.pi * z / 70.0 + ph[1]) + 0.2 * torch.sin(
            2 * math.pi * z / 27.0 + ph[2])

    dz = 1e-3
    yaw = torch.atan2(x_of(z + dz) - x_of(z - dz), torch.full_like(z, 2 * dz))
    yaw = yaw + 0.01 * torch.sin(2 * math.pi * t / 5.3 + ph[3])
    look = math.radians(look_phase_deg)
    yaw = yaw + math.radians(pan_deg) * torch.sin(2 * math.pi * t / 3.1 + ph[3] + look)
    pitch = 0.008 * torch.sin(2 * math.pi * t / 2.3 + ph[4]) + 0.004 * torch.sin(2 * math.pi * t / 0.9 + ph[5])
    pitch = pitch + math.radians(nod_deg) * torch.sin(2 * math.pi * t / 2.3 + ph[5] + look)
    roll = 0.006 * torch.sin(2 * math.pi * t / 3.1 + ph[6])
    y = 0.01 * torch.sin(2 * math.pi * t / 1.3 + ph[7])
    T = torch.eye(4, dtype=torch.float64).repeat(n_frames, 1, 1)
    T[:, :3, :3] = _rotation(yaw, pitch, roll)
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = x_of(z), y, z
    return T


# ----------------------------------------------------------------------------------------------
# ray casting
# ----------------------------------------------------------------------------------------------
_EPS = 1e-4


def _safe(d):
    return torch.where(d.abs() < 1e-12, torch.full_like(d, 1e-12), d)


def _cast_boxes(o, d, boxes):
    """Slab test. o, d (N,3); boxes (M,6) -> t (N,) (inf = miss), index (N,), axis (N,)."""
    inv = 1.0 / _safe(d)
    tnear = tfar = None
    for a in range(3):  # (N,M) per axis: cheaper than (N,M,3) tensors
        oa, ia = o[:, a:a + 1], inv[:, a:a + 1]
        t1 = (boxes[None, :, a] - oa) * ia
        t2 = (boxes[None, :, a + 3] - oa) * ia
        lo, hi = torch.minimum(t1, t2), torch.maximum(t1, t2)
        tnear = lo if tnear is None else torch.maximum(tnear, lo)
        tfar = hi if tfar is None else torch.minimum(tfar, hi)
    tnear = torch.where((tnear <= tfar) & (tnear > _EPS), tnear, torch.full_like(tnear, math.inf))
    t, idx = tnear.min(1)
    # the entry face of the winning box: the axis whose slab entry equals t
    b = boxes[idx]
    t1 = (b[:, :3] - o) * inv
    t2 = (b[:, 3:] - o) * inv
    axis = torch.minimum(t1, t2).argmax(1)
    return t, idx, axis


def _cast_cylinders(o, d, cyl):
    """Vertical finite cylinders (cx, cz, r, y_top, y_bottom), side surface only."""
    ox = o[:, None, 0] - cyl[None, :, 0]
    oz = o[:, None, 2] - cyl[None, :, 1]
    dx, dz = d[:, None, 0], d[:, None, 2]
    a = (dx * dx + dz * dz).clamp(min=1e-12)
    b = ox * dx + oz * dz
    c = ox * ox + oz * oz - cyl[None, :, 2] ** 2
    disc = b * b - a * c
    t = (-b - torch.sqrt(disc.clamp(min=0))) / a
    y = o[:, None, 1] + t * d[:, None, 1]
    hit = (disc > 0) & (t > _EPS) & (y >= cyl[None, :, 3]) & (y <= cyl[None, :, 4])
    t = torch.where(hit, t, torch.full_like(t, math.inf))
    return t.min(1)


def _cast_ellipsoids(o, d, ell):
    """Axis-aligned ellipsoids (centre xyz, radii xyz)."""
    r = ell[None, :, 3:]
    oo = (o[:, None] - ell[None, :, :3]) / r
    dd = d[:, None] / r
    a = (dd * dd).sum(-1)
    b = (oo * dd).sum(-1)
    c = (oo * oo).sum(-1) - 1
    disc = b * b - a * c
    t = (-b - torch.sqrt(disc.clamp(min=0))) / a
    hit = (disc > 0) & (t > _EPS)
    t = torch.where(hit, t, torch.full_like(t, math.inf))
    return t.min(1)


def _cast(scene, o, d, near_idx):
    """Nearest hit of world rays o, d (N,3) -> t (N,), material (N,) long, normal (N,3)."""
    boxes, cyls, ells = near_idx
    N = o.shape[0]
    dev, dt = o.device, o.dtype
    # ground plane y = ground_y (y down: rays going down hit it)
    tg = (scene.ground_y - o[:, 1]) / _safe(d[:, 1])
    tg = torch.where((d[:, 1] > 1e-9) & (tg > _EPS), tg, torch.full_like(tg, math.inf))
    t, mat = tg, torch.full((N,), scene.ground_mat, dtype=torch.long, device=dev)
    normal = torch.zeros(N, 3, dtype=dt, device=dev)
    normal[:, 1] = -1
    if len(boxes):
        tb, ib, axis = _cast_boxes(o, d, scene.boxes[boxes])
        closer = tb < t
        n = torch.zeros(N, 3, dtype=dt, device=dev)
        n.scatter_(1, axis[:, None], -torch.sign(d.gather(1, axis[:, None])))
        t = torch.where(closer, tb, t)
        mat = torch.where(closer, scene.box_mat[boxes][ib], mat)
        normal = torch.where(closer[:, None], n, normal)
    if len(cyls):
        tc, ic = _cast_cylinders(o, d, scene.cylinders[cyls])
        closer = tc < t
        c = scene.cylinders[cyls][ic]
        p = o + tc.clamp(max=1e6)[:, None] * d
        n = torch.stack([p[:, 0] - c[:, 0], torch.zeros_like(tc), p[:, 2] - c[:, 1]], -1)
        t = torch.where(closer, tc, t)
        mat = torch.where(closer, scene.cyl_mat[cyls][ic], mat)
        normal = torch.where(closer[:, None], F.normalize(n, dim=1), normal)
    if len(ells):
        te, ie = _cast_ellipsoids(o, d, scene.ellipsoids[ells])
        closer = te < t
        e = scene.ellipsoids[ells][ie]
        p = o + te.clamp(max=1e6)[:, None] * d
        n = (p - e[:, :3]) / e[:, 3:] ** 2
        t = torch.where(closer, te, t)
        mat = torch.where(closer, scene.ell_mat[ells][ie], mat)
        normal = torch.where(closer[:, None], F.normalize(n, dim=1), normal)
    return t, mat, normal


def _bounding_spheres(scene):
    """Centres (.,3) and radii (.) of spheres around every box, cylinder and ellipsoid."""
    b, c, e = scene.boxes, scene.cylinders, scene.ellipsoids
    box = ((b[:, :3] + b[:, 3:]) / 2, (b[:, 3:] - b[:, :3]).norm(dim=1) / 2)
    cyl = (torch.stack([c[:, 0], (c[:, 3] + c[:, 4]) / 2, c[:, 1]], -1),
           torch.sqrt(c[:, 2] ** 2 + ((c[:, 4] - c[:, 3]) / 2) ** 2))
    ell = (e[:, :3], e[:, 3:].max(dim=1).values if len(e) else e[:, 0])
    return box, cyl, ell


def _cone_candidates(o, d, near, spheres):
    """Primitives (subsets of ``near``) that some ray of a bundle o, d (n,3) can hit.

    The bundle is bounded by a cone (apex: mean origin, axis: mean direction, half-angle: the
    widest ray); a primitive is kept when its bounding sphere, grown by the spread of the
    origins, meets the cone. Conservative: no hit is ever lost, only far-off primitives skipped.
    """
    apex = o.mean(0)
    spread = (o - apex).norm(dim=1).max()
    axis = F.normalize(d.sum(0), dim=0)
    half = torch.acos((d @ axis).clamp(-1, 1)).max() + 1e-3
    if float(half) > 1.4:  # a very wide bundle: keep everything
        return near
    out = []
    for idx, (centre, radius) in zip(near, spheres):
        v = centre[idx] - apex
        dist = v.norm(dim=1).clamp(min=1e-9)
        r = radius[idx] + spread
        ang = torch.acos(((v @ axis) / dist).clamp(-1, 1))
        slack = torch.asin((r / dist).clamp(max=1.0))
        out.append(idx[(dist <= r) | (ang - slack <= half)])
    return tuple(out)


def _tiles(height, width, tile, device):
    """Flat pixel indices of square tiles (row-major) covering an H x W image."""
    flat = torch.arange(height * width, device=device).view(height, width)
    return [flat[i:i + tile, j:j + tile].reshape(-1) for i in range(0, height, tile) for j in range(0, width, tile)]


def _cast_tiled(scene, o, d, near, tiles, spheres):
    """:func:`_cast` over pixel tiles, each against the primitives its ray cone can reach."""
    N = o.shape[0]
    t = torch.empty(N, dtype=o.dtype, device=o.device)
    mat = torch.empty(N, dtype=torch.long, device=o.device)
    nrm = torch.empty(N, 3, dtype=o.dtype, device=o.device)
    for idx in tiles:
        oi, di = o[idx], d[idx]
        good = di.norm(dim=1) > 0.5
        cand = _cone_candidates(oi[good], di[good], near, spheres) if bool(good.any()) else near
        t[idx], mat[idx], nrm[idx] = _cast(scene, oi, di, cand)
    return t, mat, nrm


def _near_primitives(scene, center, far):
    """Indices of primitives whose bounding box lies within ``far`` m of ``center`` (3,)."""
    def dist_box(lo, hi):
        gap = torch.maximum(lo - center, center - hi).clamp(min=0)
        return gap.norm(dim=-1)

    cb = dist_box(scene.boxes[:, :3], scene.boxes[:, 3:])
    cyl = scene.cylinders
    cc = dist_box(torch.stack([cyl[:, 0] - cyl[:, 2], cyl[:, 3], cyl[:, 1] - cyl[:, 2]], -1),
                  torch.stack([cyl[:, 0] + cyl[:, 2], cyl[:, 4], cyl[:, 1] + cyl[:, 2]], -1))
    e = scene.ellipsoids
    ce = dist_box(e[:, :3] - e[:, 3:], e[:, :3] + e[:, 3:])
    small = min(far, scene.small_cull)
    keep_b = torch.where(scene.box_small, cb < small, cb < far)
    keep_c = torch.where(scene.cyl_small, cc < small, cc < far)
    return (keep_b.nonzero()[:, 0], keep_c.nonzero()[:, 0], (ce < small).nonzero()[:, 0])


# ----------------------------------------------------------------------------------------------
# shading
# ----------------------------------------------------------------------------------------------
def _lines(x, period, width, footprint=None):
    """Stripes of ``width`` every ``period`` (centred on multiples of period): 1 on, 0 off.

    With ``footprint`` the stripe pattern is box-filtered over the footprint (exact coverage),
    so thin lines fade to their mean grey instead of aliasing.
    """
    y = x + width / 2
    if footprint is None:
        return (torch.remainder(y, period) < width).to(x.dtype)
    fp = footprint.clamp(min=1e-6)

    def integral(z):  # integral of the 0/1 stripe function from 0 to z
        return torch.floor(z / period) * width + torch.remainder(z, period).clamp(max=width)

    return ((integral(y + fp / 2) - integral(y - fp / 2)) / fp).clamp(0, 1)


def _facade_coords(p, normal):
    """In-plane coordinates (s along the wall, h) of a wall point; s follows z or x."""
    along_z = normal[:, 0].abs() > 0.5
    return torch.where(along_z, p[:, 2], p[:, 0])


def _albedo(scene, p, normal, mat, fp=None):
    """Procedural albedo (N,3) at world points p with normals, material indices and pixel
    footprints fp (N,) in metres (None: no texture filtering)."""
    dt, dev = p.dtype, p.device
    kind = scene.mat_kind[mat]
    base = scene.mat_color[mat].to(dt)
    param = scene.mat_param[mat].to(dt)
    seed = scene.mat_seed[mat]
    out = base.clone()
    h = scene.ground_y - p[:, 1]  # height above the road

    def pick(sel):
        return None if fp is None else fp[sel]

    def scaled(f, k):
        return None if f is None else f * k

    sel = (kind == GROUND).nonzero()[:, 0]
    if len(sel):
        q, f = p[sel], pick(sel)
        x, z = q[:, 0], q[:, 2]
        xz = torch.stack([x, z], -1)
        n = fbm(xz * 3.0, 4, seed=11, footprint=scaled(f, 3.0)) * 0.6 + fbm(xz * 0.25, 3, seed=12) * 0.4
        n = n + 0.25 * (fbm(xz * 0.07, 2, seed=13) - 0.5)  # repaired patches
        asphalt = (0.17 + 0.24 * n)[:, None] * torch.tensor([1.0, 1.0, 1.04], dtype=dt, device=dev)
        ax = x.abs()
        dash = torch.remainder(z, 9.0) < 3.0
        white = _lines(x, 1e4, 0.16, f) * dash
        white = torch.maximum(white, _lines(ax - 3.2, 1e4, 0.16, f))
        zc = torch.remainder(z, 120.0)
        zebra = ((zc > 60) & (zc < 63.5) & (ax < 3.2)).to(dt) * _lines(x, 1.0, 0.5, f)
        white = torch.maximum(white, zebra) * (0.75 + 0.25 * n)
        col = asphalt * (1 - white[:, None]) + 0.85 * white[:, None]
        dirt = torch.tensor([0.33, 0.30, 0.22], dtype=dt, device=dev) * (0.6 + 0.6 * n)[:, None]
        out[sel] = torch.where((ax > 6.0)[:, None], dirt, col)

    sel = (kind == SIDEWALK).nonzero()[:, 0]
    if len(sel):
        q, nn, f = p[sel], normal[sel], pick(sel)
        tile = param[sel, 0]
        top = nn[:, 1] < -0.5
        xz = torch.stack([q[:, 0], q[:, 2]], -1)
        cell = torch.floor(xz / tile[:, None]).to(torch.int64)
        var = _fade(_hash(cell, seed[sel]), tile, f)
        grout = torch.maximum(_lines(q[:, 0], tile, 0.03, f), _lines(q[:, 2], tile, 0.03, f))
        n = fbm(xz * 6.0, 3, seed=21, footprint=scaled(f, 6.0))
        shade = (0.8 + 0.25 * var + 0.15 * n) * (1 - 0.45 * grout)
        kerb = 0.8 + 0.2 * fbm(torch.stack([q[:, 2] * 2.0, q[:, 1] * 8.0], -1), 3, seed=22,
                               footprint=scaled(f, 8.0))
        out[sel] = base[sel] * torch.where(top, shade, kerb)[:, None]

    sel = (kind == FACADE).nonzero()[:, 0]
    if len(sel):
        q, nn, pr, sd, f = p[sel], normal[sel], param[sel], seed[sel], pick(sel)
        style, floor_h, spacing, win_w = pr[:, 0], pr[:, 1], pr[:, 2], pr[:, 3]
        s = _facade_coords(q, nn)
        hh = h[sel]
        # wall material: bricks (0.42 x 0.2 m), stone panels (1.2 x 0.8 m) or plaster
        brick_row = torch.floor(hh / 0.2)
        brick_s = s + 0.21 * torch.remainder(brick_row, 2)
        brick_id = torch.stack([torch.floor(brick_s / 0.42), brick_row], -1).to(torch.int64)
        mortar = torch.maximum(_lines(brick_s, 0.42, 0.035, f), _lines(hh, 0.2, 0.03, f))
        brick = (0.78 + 0.3 * _fade(_hash(brick_id, sd), 0.2, f)) * (1 - 0.5 * mortar)
        panel_id = torch.stack([torch.floor(s / 1.2), torch.floor(hh / 0.8)], -1).to(torch.int64)
        joints = torch.maximum(_lines(s, 1.2, 0.04, f), _lines(hh, 0.8, 0.04, f))
        panel = (0.85 + 0.2 * _fade(_hash(panel_id, sd), 0.8, f)) * (1 - 0.35 * joints)
        sh = torch.stack([s, hh], -1)
        plaster = 0.8 + 0.35 * fbm(sh * 1.5, 4, seed=31, footprint=scaled(f, 1.5))
        wall = torch.where(style == 0, brick, torch.where(style == 1, panel, plaster))
        stains = 0.8 + 0.35 * fbm(sh * torch.tensor([0.3, 0.15], dtype=dt, device=dev), 3, seed=32)
        ao = 0.75 + 0.25 * (hh / 1.5).clamp(max=1)
        col = base[sel] * (wall * stains * ao)[:, None]
        # windows: one per (floor, bay); ground floor: shop windows and doors
        fl = torch.floor(hh / floor_h)
        fy = hh - fl * floor_h
        bay = torch.floor(s / spacing)
        fx = s - bay * spacing
        inset_x = (spacing - 1.6 * win_w * spacing) / 2
        win = (fx > inset_x) & (fx < spacing - inset_x) & (fy > 0.9) & (fy < floor_h - 0.5) & (fl >= 1)
        frame = win & ~((fx > inset_x + 0.08) & (fx < spacing - inset_x - 0.08) & (fy > 0.98)
                        & (fy < floor_h - 0.58))
        win_id = torch.stack([bay, fl], -1).to(torch.int64)
        glass_v = _hash(win_id, sd + 5)
        glass = torch.stack([0.10 + 0.25 * glass_v, 0.13 + 0.25 * glass_v, 0.18 + 0.3 * glass_v], -1)
        lit = (glass_v > 0.9)[:, None]
        glass = torch.where(lit, torch.tensor([0.85, 0.75, 0.45], dtype=dt, device=dev).expand_as(glass), glass)
        glass = glass * (0.85 + 0.3 * fbm(sh * 4.0, 2, seed=33, footprint=scaled(f, 4.0)))[:, None]
        shop = (fl < 1) & (fy > 0.6) & (fy < 2.4) & (fx > 0.2) & (fx < spacing - 0.2) & (
            _hash(win_id, sd + 9) > 0.45)
        door = (fl < 1) & (fy < 2.2) & (fx > spacing / 2 - 0.6) & (fx < spacing / 2 + 0.6) & (
            _hash(win_id, sd + 13) > 0.75)
        col = torch.where((win | shop)[:, None], glass, col)
        col = torch.where(frame[:, None], torch.full_like(col, 0.82), col)
        door_col = torch.tensor([0.30, 0.18, 0.10], dtype=dt, device=dev) * (0.8 + 0.4 * glass_v[:, None])
        col = torch.where(door[:, None], door_col, col)
        roof = nn[:, 1] < -0.5
        roof_col = 0.35 * (0.7 + 0.6 * fbm(sh, 3, seed=34))[:, None].expand_as(col)
        out[sel] = torch.where(roof[:, None], roof_col, col)

    for k, scale, sd0 in ((POLE, (8.0, 0.5), 41), (TRUNK, (12.0, 1.5), 42)):
        sel = (kind == k).nonzero()[:, 0]
        if len(sel):
            q = p[sel]
            ang = torch.atan2(q[:, 0] - torch.round(q[:, 0]), q[:, 2] - torch.round(q[:, 2]))
            uvn = torch.stack([ang * scale[0] / math.pi, h[sel] * scale[1] * 4], -1)
            out[sel] = base[sel] * (0.7 + 0.5 * fbm(uvn, 3, seed=sd0, footprint=scaled(pick(sel), scale[1] * 4)))[:, None]

    sel = (kind == CROWN).nonzero()[:, 0]
    if len(sel):
        f = pick(sel)
        n3 = fbm(p[sel] * 2.5, 4, seed=51, footprint=scaled(f, 2.5))
        n3b = fbm(p[sel] * 9.0, 1, seed=52, footprint=scaled(f, 9.0))
        leaf = (0.45 + 0.9 * n3 * (0.7 + 0.3 * n3b))[:, None]
        out[sel] = base[sel] * leaf * torch.stack([0.9 + 0.3 * n3b, torch.ones_like(n3b), 0.8 + 0.2 * n3], -1)

    sel = (kind == CAR).nonzero()[:, 0]
    if len(sel):
        q, hh = p[sel], h[sel]
        stripe = _lines(hh - 0.475, 1e4, 0.05, pick(sel))
        n = fbm(torch.stack([q[:, 2] * 3, hh * 3], -1), 2, seed=61)
        col = base[sel] * (0.85 + 0.2 * n)[:, None] * (1 - 0.4 * stripe[:, None])
        low = (hh < 0.35)[:, None]
        out[sel] = torch.where(low, 0.08 + 0.05 * n[:, None].expand_as(col), col)

    sel = (kind == CABIN).nonzero()[:, 0]
    if len(sel):
        q, nn = p[sel], normal[sel]
        s = _facade_coords(q, nn)
        pillar = _lines(s, 1.1, 0.12, pick(sel))[:, None]
        glass = (0.12 + 0.2 * fbm(torch.stack([s * 2, h[sel] * 2], -1), 2, seed=71))[:, None].expand(-1, 3)
        col = pillar * base[sel] + (1 - pillar) * glass
        out[sel] = torch.where((nn[:, 1] < -0.5)[:, None], base[sel], col)

    sel = (kind == SIGN).nonzero()[:, 0]
    if len(sel):
        c = torch.stack([p[sel, 0] * 6, h[sel] * 6], -1)
        out[sel] = base[sel] * (0.8 + 0.3 * fbm(c, 2, seed=81, footprint=scaled(pick(sel), 6.0)))[:, None]
    return out.clamp(0, 1)


def _sky(d):
    """Sky colour (N,3) for world directions d (N,3): gradient + clouds at infinity."""
    up = (-d[:, 1]).clamp(-1, 1)
    zen = torch.tensor(SKY_ZENITH, dtype=d.dtype, device=d.device)
    hor = torch.tensor(SKY_HORIZON, dtype=d.dtype, device=d.device)
    w = up.clamp(min=0) ** 0.6
    col = hor + (zen - hor) * w[:, None]
    # clouds: noise on the plane at "infinite" height, projected along the direction
    sp = d[:, [0, 2]] / (up.clamp(min=0.05)[:, None]) * 1.5
    c = fbm(sp, 5, seed=91)
    cover = ((c - 0.5) * 3).clamp(0, 1) * (up > 0).to(d.dtype) * (up * 4).clamp(max=1)
    return col * (1 - cover[:, None]) + 0.96 * cover[:, None]


def _shade(scene, o, d, t, mat, normal, pitch=None):
    """Shaded colours (N,3) of rays with hits t (inf = sky); fog towards the horizon colour.

    ``pitch`` (N,) is the angular size of the ray's pixel (radians): the footprint
    t * pitch / |cos(incidence)| filters the textures."""
    hit = torch.isfinite(t)
    sky = _sky(d)
    if not bool(hit.any()):
        return sky
    col = sky.clone()
    idx = hit.nonzero()[:, 0]
    th = t[idx]
    p = o[idx] + th[:, None] * d[idx]
    n = normal[idx]
    fp = None
    if pitch is not None:
        cos_i = (n * d[idx]).sum(-1).abs().clamp(min=0.2)
        fp = th * pitch[idx] / cos_i
    alb = _albedo(scene, p, n, mat[idx], fp)
    sun = scene.sun.to(device=d.device, dtype=d.dtype)
    lam = (n @ sun).clamp(min=0)
    lit = alb * (scene.ambient + (1 - scene.ambient) * 1.15 * lam)[:, None]
    fog = ((th - scene.fog_start) / (scene.fog_end - scene.fog_start)).clamp(0, 1)[:, None]
    hor = torch.tensor(SKY_HORIZON, dtype=d.dtype, device=d.device)
    col[idx] = lit * (1 - fog) + hor * fog
    return col.clamp(0, 1)


# ----------------------------------------------------------------------------------------------
# render
# ----------------------------------------------------------------------------------------------
def _check(x, name, channels):
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"expected {name} to be a torch.Tensor (B,{channels},H,W), got {type(x).__name__}")
    if x.dim() != 4 or x.shape[1] != channels:
        raise ValueError(f"expected {name} of shape (B,{channels},H,W), got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"expected {name} to be float32 or float64, got {x.dtype}")


def subpixel_offsets(height, width, supersample, seed=0, dtype=torch.float32, device=None):
    """Stratified jittered sub-pixel offsets (S,H,W,2) in [-0.5, 0.5] px, S = supersample**2."""
    g = torch.Generator().manual_seed(int(seed) + 7)
    s = supersample
    jitter = torch.rand(s * s, height, width, 2, generator=g, dtype=torch.float64)
    i = torch.arange(s * s)
    strata = torch.stack([i % s, i // s], -1).double()[:, None, None]
    return ((strata + jitter) / s - 0.5).to(device=device, dtype=dtype)


def ray_pitch(q: torch.Tensor) -> torch.Tensor:
    """Angular size (H,W) in radians of each pixel of a unit-ray field q (3,H,W): the larger of
    the angles to its horizontal and vertical neighbours (one-sided at the border)."""
    def step(a, b):
        return torch.acos((a * b).sum(0).clamp(-1, 1))
    du = step(q[:, :, 1:], q[:, :, :-1]) if q.shape[2] > 1 else torch.zeros_like(q[0, :, :0])
    dv = step(q[:, 1:], q[:, :-1]) if q.shape[1] > 1 else torch.zeros_like(q[0, :0])
    pu = torch.cat([du[:, :1], torch.maximum(du[:, 1:], du[:, :-1]), du[:, -1:]], 1) if du.numel() else torch.zeros_like(q[0])
    pv = torch.cat([dv[:1], torch.maximum(dv[1:], dv[:-1]), dv[-1:]], 0) if dv.numel() else torch.zeros_like(q[0])
    return torch.maximum(pu, pv)


def _sample_field(field_map, offsets):
    """Bilinear samples of a (3,H,W) field at pixel centres + offsets (S,H,W,2) -> (S,3,H,W)."""
    _, H, W = field_map.shape
    S = offsets.shape[0]
    dev, dt = field_map.device, field_map.dtype
    v, u = torch.meshgrid(torch.arange(H, dtype=dt, device=dev), torch.arange(W, dtype=dt, device=dev),
                          indexing="ij")
    uu = u + offsets[..., 0]
    vv = v + offsets[..., 1]
    grid = torch.stack([2 * uu / max(W - 1, 1) - 1, 2 * vv / max(H - 1, 1) - 1], -1)
    src = field_map[None].expand(S, -1, -1, -1)
    return F.grid_sample(src, grid, mode="bilinear", padding_mode="border", align_corners=True)


@torch.no_grad()
def render(scene: Scene, rays: torch.Tensor, cam_to_world: torch.Tensor, origins: torch.Tensor | None = None,
           supersample: int = 2, max_range: float = 100.0, seed: int = 0, chunk: int = 32768,
           tile: int = 32) -> dict:
    """Render the scene through a ray field.

    rays (B,3,H,W) unit rays Q in the camera frame (OpenCV: x right, y down, z forward);
    cam_to_world (B,4,4); origins (B,3,H,W) ray origins S in the camera frame (non-central
    cameras) or None (all rays start at the camera centre). B broadcasts: rays of one camera
    (B = 1) render a whole trajectory. A ray is P = S + t Q (paper eq. 7).

    Returns a dict of (B,C,H,W) tensors in the rays' dtype/device:
    ``image`` (3 channels, [0,1], the mean of ``supersample**2`` jittered sub-pixel rays),
    ``range`` t of the pixel's centre ray (0 where invalid), ``z_depth`` (camera-frame z of the
    hit, 0 where invalid), ``normals`` (camera frame, 0 where invalid) and ``valid`` (bool:
    the centre ray hits a surface within ``max_range`` m). Sky is coloured but invalid. Rays
    that are zero or non-finite are invalid and black.

    Speed: primitives beyond the fog (or ``scene.small_cull`` for small ones) are skipped, and
    each ``tile`` x ``tile`` pixel block is only tested against the primitives its bundle of rays
    can reach (a conservative cone test), so the result does not depend on ``tile`` or ``chunk``.
    """
    _check(rays, "rays", 3)
    if not isinstance(cam_to_world, torch.Tensor) or cam_to_world.dim() != 3 or cam_to_world.shape[1:] != (4, 4):
        got = tuple(cam_to_world.shape) if isinstance(cam_to_world, torch.Tensor) else type(cam_to_world).__name__
        raise ValueError(f"expected cam_to_world of shape (B,4,4), got {got}")
    if origins is not None:
        _check(origins, "origins", 3)
        if origins.shape[2:] != rays.shape[2:]:
            raise ValueError(f"expected origins of spatial size {tuple(rays.shape[2:])}, got {tuple(origins.shape)}")
    if not is_int(supersample) or supersample < 1:
        raise ValueError(f"expected supersample to be a positive int, got {supersample!r}")
    sizes = {rays.shape[0], cam_to_world.shape[0]} | ({origins.shape[0]} if origins is not None else set())
    B = max(sizes)
    if sizes - {1, B}:
        raise ValueError(f"expected batch sizes of 1 or one common B, got {sorted(sizes)}")
    dt, dev = rays.dtype, rays.device
    _, _, H, W = rays.shape
    sc = scene.to(device=dev, dtype=dt)
    poses = cam_to_world.to(device=dev, dtype=dt)
    offsets = subpixel_offsets(H, W, supersample, seed, dt, dev) if supersample > 1 else None
    out = {k: [] for k in ("image", "range", "z_depth", "normals", "valid")}
    far = sc.fog_end + 10.0
    tiles = _tiles(H, W, tile, dev)
    spheres = _bounding_spheres(sc)
    for b in range(B):
        q = rays[b if rays.shape[0] > 1 else 0]
        ok = torch.isfinite(q).all(0) & (q.norm(dim=0) > 0.5)
        q = torch.where(ok[None], F.normalize(torch.nan_to_num(q), dim=0), torch.zeros_like(q))
        s = None if origins is None else torch.nan_to_num(origins[b if origins.shape[0] > 1 else 0])
        R, tr = poses[b, :3, :3], poses[b, :3, 3]
        near = _near_primitives(sc, tr, far)
        # centre rays: ground truth
        qc = q.reshape(3, -1).T
        sc_o = torch.zeros_like(qc) if s is None else s.reshape(3, -1).T
        o_w = sc_o @ R.T + tr
        d_w = qc @ R.T
        t, mat, nrm = _cast_tiled(sc, o_w, d_w, near, tiles, spheres)
        ok_flat = ok.reshape(-1)
        pitch = ray_pitch(q).reshape(-1) / supersample  # each sub-ray covers 1/supersample of a pixel
        if offsets is None:
            img = torch.cat([_shade(sc, o_w[i:i + chunk], d_w[i:i + chunk], t[i:i + chunk], mat[i:i + chunk],
                                    nrm[i:i + chunk], pitch[i:i + chunk]) for i in range(0, qc.shape[0], chunk)])
        else:
            sub_q = _sample_field(q, offsets)  # (S,3,H,W)
            nq = sub_q.norm(dim=1, keepdim=True)
            sub_q = torch.where(nq > 1e-6, sub_q / nq.clamp(min=1e-12), q[None])
            sub_o = None if s is None else _sample_field(s, offsets)
            S = offsets.shape[0]
            acc = torch.zeros(H * W, 3, dtype=dt, device=dev)
            for k in range(S):
                dk = sub_q[k].reshape(3, -1).T @ R.T
                ok_k = sub_o[k].reshape(3, -1).T @ R.T + tr if sub_o is not None else tr.expand_as(dk)
                tk, mk, nk = _cast_tiled(sc, ok_k, dk, near, tiles, spheres)
                for i in range(0, dk.shape[0], chunk):
                    j = slice(i, i + chunk)
                    acc[j] += _shade(sc, ok_k[j], dk[j], tk[j], mk[j], nk[j], pitch[j])
            img = acc / S
        valid = torch.isfinite(t) & (t <= max_range) & ok_flat
        rng = torch.where(valid, t, torch.zeros_like(t))
        p_cam = sc_o + rng[:, None] * qc
        zd = torch.where(valid, p_cam[:, 2], torch.zeros_like(t))
        n_cam = torch.where(valid[:, None], nrm @ R, torch.zeros_like(nrm))
        img = torch.where(ok_flat[:, None], img, torch.zeros_like(img))
        out["image"].append(img.T.reshape(3, H, W))
        out["range"].append(rng.reshape(1, H, W))
        out["z_depth"].append(zd.reshape(1, H, W))
        out["normals"].append(n_cam.T.reshape(3, H, W))
        out["valid"].append(valid.reshape(1, H, W))
    return {k: torch.stack(v) for k, v in out.items()}


# ----------------------------------------------------------------------------------------------
# writing sequences to disk (the on-disk format of DESIGN.md), resumable
# ----------------------------------------------------------------------------------------------
LICENCE = "Procedurally generated by nrs_lite (MIT licence); free to use, no third-party content."
PRESETS = {"multifov-lite": ("pinhole", "fisheye", "catadioptric")}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _atomic_write(path: Path, write) -> str:
    """Write via ``write(tmp_path)`` to a temporary name, then os.replace; return the sha256."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return _sha256(path)


def _save_npy(array):
    import numpy as np

    def write(tmp):
        with open(tmp, "wb") as f:
            np.save(f, array)
    return write


def _save_text(text):
    def write(tmp):
        tmp.write_text(text)
    return write


def _save_png(image):
    import numpy as np
    from PIL import Image

    arr = (image.clamp(0, 1).permute(1, 2, 0).cpu().double().numpy() * 255.0 + 0.5).astype(np.uint8)

    def write(tmp):
        Image.fromarray(arr).save(tmp, format="PNG")
    return write


def parse_size(size) -> tuple[int, int]:
    """"HxW" or (H, W) -> (H, W) ints."""
    if isinstance(size, str):
        parts = size.lower().split("x")
        if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
            raise ValueError(f"expected size as 'HxW' (e.g. '96x128'), got {size!r}")
        size = tuple(int(p) for p in parts)
    if (not isinstance(size, (tuple, list)) or len(size) != 2
            or not all(is_int(v) and v >= 8 for v in size)):
        raise ValueError(f"expected size (H, W) of ints >= 8, got {size!r}")
    return int(size[0]), int(size[1])


def write_sequence(out, camera: str = "pinhole", frames: int = 100, size=(96, 128), seed: int = 0,
                   fps: float = 10.0, supersample: int = 2, start: float = 0.0, progress: bool = True,
                   stop_after: int | None = None, pan_deg: float = 0.0, nod_deg: float = 0.0,
                   look_phase_deg: float = 0.0) -> Path:
    """Render a drive through the street with a zoo camera into the on-disk sequence format.

    Writes ``out``/meta.json, rgb/NNNNNN.png, depth/NNNNNN.npy (float32 (H,W) range along the
    ray from its origin, 0 where there is no ground truth), poses.txt (12 floats per line,
    row-major 3x4 cam_to_world), rays.npy (float32 (3,H,W)), valid.npy (uint8 (H,W): 1 = the
    pixel sees the world; an addition to the common format), origins.npy (float32 (3,H,W)) for
    non-central cameras, and manifest.json (sha256 of every file). Every file is written to a
    temporary name and moved in place with os.replace, and the manifest is updated after each
    frame, so an interrupted run leaves no half-written file; a rerun keeps every frame whose
    checksum matches the manifest and renders the rest (also when ``frames`` grows: the drive's
    first frames do not depend on its length). ``pan_deg``/``nod_deg``/``look_phase_deg``: the camera
    looks around (see :func:`drive`). ``stop_after`` renders at most that
    many new frames and returns (to simulate an interruption in tests).
    Deterministic from ``seed`` (scene and drive) - bit-identical reruns on the same machine.
    """
    from nrs_lite import zoo

    height, width = parse_size(size)
    if not is_int(frames) or frames < 1:
        raise ValueError(f"expected frames to be a positive int, got {frames!r}")
    root = Path(out)
    cam = zoo.make_camera(camera, height, width)
    scene = urban_canyon(seed)
    rig = drive(scene, frames, fps=fps, start=start, pan_deg=pan_deg, nod_deg=nod_deg, look_phase_deg=look_phase_deg)
    meta = {
        "height": height, "width": width, "fps": float(fps), "frames": frames,
        "source": f"nrs_lite.synth.urban_canyon(seed={seed}) through zoo camera {camera!r}",
        "licence": LICENCE, "depth": "range", "camera": cam.to_meta(),
        "zoo_camera": camera, "central": cam.central, "seed": seed, "supersample": supersample,
        "start_m": float(start), "valid": "valid.npy", "origins": None if cam.central else "origins.npy",
        "mount_T_rig_from_cam": cam.mount.tolist(),
        "notes": "depth/*.npy is the range along each unit ray from its origin (origins.npy, zero "
                 "for central cameras); valid.npy marks pixels that see the world.",
    }
    if pan_deg or nod_deg:  # (absent for a straight-looking camera: older sequences stay valid)
        meta.update(pan_deg=float(pan_deg), nod_deg=float(nod_deg))
    if look_phase_deg:
        meta.update(look_phase_deg=float(look_phase_deg))
    meta = json.loads(json.dumps(meta))  # exactly what meta.json will hold (lists, floats)
    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    # one writer at a time per sequence (e.g. two notebooks or test workers asking for the same
    # data): a second caller waits here, then finds every frame done and returns. The lock file
    # sits beside the sequence, so the sequence folder holds exactly what its manifest lists.
    with open(root.parent / f".{root.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        _write_frames(root, cam, scene, rig, meta, frames, supersample, seed, progress, stop_after)
    return root


def _write_frames(root, cam, scene, rig, meta, frames, supersample, seed, progress, stop_after):
    """The body of :func:`write_sequence`, run under its lock."""
    import numpy as np
    from tqdm.auto import tqdm

    from nrs_lite import zoo

    camera, height, width = meta["zoo_camera"], meta["height"], meta["width"]
    cam_to_world = rig @ cam.mount
    for stale in [*root.glob(".*.tmp*"), *root.glob("*/.*.tmp*")]:  # left by a killed run
        stale.unlink()
    manifest_path = root / "manifest.json"
    manifest = {"files": {}}
    if manifest_path.exists():
        manifest = json.loads(manifest_path.read_text())
        old = dict(manifest.get("meta") or {}, frames=frames)
        if manifest.get("meta") is not None and old != meta:
            changed = sorted(k for k in set(old) | set(meta) if old.get(k) != meta.get(k))
            raise ValueError(f"expected {root} to hold the same sequence, got different {changed}; "
                             f"use another --out or delete {root}")
    manifest["meta"] = meta
    files = manifest.setdefault("files", {})
    for rel in [r for r in files if r.startswith(("rgb/", "depth/")) and int(Path(r).stem) >= frames]:
        (root / rel).unlink(missing_ok=True)  # a shorter drive than before: drop the extra frames
        del files[rel]

    def done(rel):
        p = root / rel
        return rel in files and p.exists() and _sha256(p) == files[rel]

    def save_manifest():
        _atomic_write(manifest_path, _save_text(json.dumps(manifest, indent=1, sort_keys=True)))

    poses_txt = "".join(" ".join(f"{v:.9g}" for v in T[:3].reshape(-1).tolist()) + "\n" for T in cam_to_world)
    static = {"meta.json": _save_text(json.dumps(meta, indent=2)), "poses.txt": _save_text(poses_txt),
              "rays.npy": _save_npy(cam.rays()[0].numpy().astype(np.float32)),
              "valid.npy": _save_npy(cam.valid_mask()[0, 0].numpy().astype(np.uint8))}
    if not cam.central:
        static["origins.npy"] = _save_npy(cam.origins()[0].numpy().astype(np.float32))
    for rel, writer in static.items():  # small: always (re)written, e.g. when --frames grows
        files[rel] = _atomic_write(root / rel, writer)
    save_manifest()
    todo = [i for i in range(frames) if not (done(f"rgb/{i:06d}.png") and done(f"depth/{i:06d}.npy"))]
    if stop_after is not None:
        todo = todo[:stop_after]
    for i in tqdm(todo, desc=f"{camera} {height}x{width}", disable=not progress or not todo, unit="frame"):
        frame = zoo.capture(scene, cam, rig[i:i + 1], supersample=supersample, seed=seed)
        files[f"rgb/{i:06d}.png"] = _atomic_write(root / f"rgb/{i:06d}.png", _save_png(frame["image"][0]))
        depth = frame["range"][0, 0].numpy().astype(np.float32)
        files[f"depth/{i:06d}.npy"] = _atomic_write(root / f"depth/{i:06d}.npy", _save_npy(depth))
        save_manifest()


def write_preset(out, preset: str = "multifov-lite", frames: int = 100, size=(96, 128), seed: int = 0,
                 **kwargs) -> list[Path]:
    """Render one drive through each camera of a preset into ``out``/<camera> (Multi-FOV-lite:
    pinhole, fisheye and catadioptric on the same car, same street, same poses of the car)."""
    if preset not in PRESETS:
        raise ValueError(f"expected preset one of {sorted(PRESETS)}, got {preset!r}")
    return [write_sequence(Path(out) / cam, cam, frames, size, seed, **kwargs) for cam in PRESETS[preset]]
