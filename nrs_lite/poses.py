"""Rigid poses: 6-DoF vectors <-> 4x4 matrices, inversion, composition, moving point maps.

Poses are (B,4,4) matrices named by what they map: ``T_ctx_from_tgt`` takes target-frame points
into the context frame (paper eq. 1: p_c = pi_c(R_{t->c} phi_t(p_t, d_t) + t_{t->c})).

A 6-DoF vector is (tx, ty, tz, r1, r2, r3): translation first, then rotation as either

* ``"euler"`` (the PoseNet convention of the paper's code base, SfMLearner / PackNet-SfM
  ``euler2mat``): angles (rx, ry, rz) in radians about the x, y and z axes, composed as
  R = R_x(rx) @ R_y(ry) @ R_z(rz) (so z is applied to a point first, then y, then x);
* ``"axis_angle"`` (monodepth2's PoseDecoder): the rotation vector, axis * angle in radians
  (kornia's ``axis_angle_to_rotation_matrix`` / ``rotation_matrix_to_axis_angle``).

The matrix is [[R, t], [0, 0, 0, 1]].
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, rotation_matrix_to_axis_angle

from nrs_lite.cameras import check_map

__all__ = [
    "euler_to_mat",
    "mat_to_euler",
    "pose_vec_to_mat",
    "mat_to_pose_vec",
    "invert",
    "compose",
    "transform_points",
    "check_pose",
]

ROTATIONS = ("euler", "axis_angle")


def _check(x, name: str, shape_tail: tuple, want: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"expected {name} to be a torch.Tensor of shape {want}, got {type(x).__name__}")
    if x.dim() != len(shape_tail) + 1 or tuple(x.shape[1:]) != shape_tail:
        raise ValueError(f"expected {name} of shape {want}, got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"expected {name} to be float32 or float64, got {x.dtype}")
    return x


def check_pose(T, name: str = "T") -> torch.Tensor:
    """Check that ``T`` is a (B,4,4) floating tensor; raise a one-line error otherwise."""
    return _check(T, name, (4, 4), "(B,4,4)")


def _check_rotation(rotation: str) -> None:
    if rotation not in ROTATIONS:
        raise ValueError(f"expected rotation one of {ROTATIONS}, got {rotation!r}")


def euler_to_mat(angles: torch.Tensor) -> torch.Tensor:
    """Angles (B,3) = (rx, ry, rz) radians -> R = R_x(rx) R_y(ry) R_z(rz) (B,3,3)."""
    _check(angles, "angles", (3,), "(B,3)")
    cos, sin = torch.cos(angles), torch.sin(angles)
    zero, one = torch.zeros_like(angles[:, 0]), torch.ones_like(angles[:, 0])

    def mat(rows):
        return torch.stack([torch.stack(r, -1) for r in rows], -2)

    cx, cy, cz = cos.unbind(1)
    sx, sy, sz = sin.unbind(1)
    rx = mat([[one, zero, zero], [zero, cx, -sx], [zero, sx, cx]])
    ry = mat([[cy, zero, sy], [zero, one, zero], [-sy, zero, cy]])
    rz = mat([[cz, -sz, zero], [sz, cz, zero], [zero, zero, one]])
    return rx @ ry @ rz


def mat_to_euler(R: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`euler_to_mat`: R (B,3,3) -> (rx, ry, rz) with ry in [-pi/2, pi/2].

    From R = R_x R_y R_z: R[0,2] = sin ry, R[0,1] / R[0,0] = -tan rz, R[1,2] / R[2,2] = -tan rx.
    At gimbal lock (|ry| = pi/2) rx and rz are not separable; the result is then one valid split.
    """
    _check(R, "R", (3, 3), "(B,3,3)")
    ry = torch.asin(R[:, 0, 2].clamp(-1.0, 1.0))
    rz = torch.atan2(-R[:, 0, 1], R[:, 0, 0])
    rx = torch.atan2(-R[:, 1, 2], R[:, 2, 2])
    return torch.stack([rx, ry, rz], dim=1)


def _from_rt(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    bottom = torch.zeros(R.shape[0], 1, 4, dtype=R.dtype, device=R.device)
    bottom[:, 0, 3] = 1
    return torch.cat([torch.cat([R, t.unsqueeze(-1)], dim=2), bottom], dim=1)


def pose_vec_to_mat(vec: torch.Tensor, rotation: str = "euler") -> torch.Tensor:
    """6-DoF vectors (B,6) = (t, r) -> poses (B,4,4); see the module docstring for ``rotation``."""
    _check(vec, "vec", (6,), "(B,6)")
    _check_rotation(rotation)
    t, r = vec[:, :3], vec[:, 3:]
    R = euler_to_mat(r) if rotation == "euler" else axis_angle_to_rotation_matrix(r)
    return _from_rt(R, t)


def mat_to_pose_vec(T: torch.Tensor, rotation: str = "euler") -> torch.Tensor:
    """Poses (B,4,4) -> 6-DoF vectors (B,6) = (t, r), inverse of :func:`pose_vec_to_mat`."""
    check_pose(T)
    _check_rotation(rotation)
    R = T[:, :3, :3]
    r = mat_to_euler(R) if rotation == "euler" else rotation_matrix_to_axis_angle(R.contiguous())
    return torch.cat([T[:, :3, 3], r], dim=1)


def invert(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid poses (B,4,4) in closed form: [R^T, -R^T t]. ``invert(T_a_from_b) = T_b_from_a``."""
    check_pose(T)
    Rt = T[:, :3, :3].transpose(1, 2)
    return _from_rt(Rt, -(Rt @ T[:, :3, 3:]).squeeze(-1))


def rotation_angle_deg(R: torch.Tensor) -> float:
    """Angle (degrees) of one 3x3 rotation: ``acos((trace R - 1) / 2)``."""
    if R.shape != (3, 3):
        raise ValueError(f"R: expected a (3, 3) rotation, got {tuple(R.shape)}")
    return float(torch.rad2deg(torch.acos(((torch.trace(R) - 1) / 2).clamp(-1, 1))))


def compose(T_a_from_b: torch.Tensor, T_b_from_c: torch.Tensor) -> torch.Tensor:
    """T_a_from_c = T_a_from_b @ T_b_from_c (batches of 1 broadcast)."""
    check_pose(T_a_from_b, "T_a_from_b")
    check_pose(T_b_from_c, "T_b_from_c")
    if T_a_from_b.dtype != T_b_from_c.dtype:
        raise TypeError(f"expected poses of one dtype, got {T_a_from_b.dtype} and {T_b_from_c.dtype}")
    a, b = T_a_from_b.shape[0], T_b_from_c.shape[0]
    if a != b and 1 not in (a, b):
        raise ValueError(f"expected poses with equal batch sizes (or 1), got {a} and {b}")
    return T_a_from_b @ T_b_from_c


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Move a point map (B,3,H,W) by poses (B,4,4): R P + t per pixel (the inside of eq. 1)."""
    check_pose(T)
    check_map(points, "points", 3, dtype=T.dtype)
    if T.shape[0] != points.shape[0] and 1 not in (T.shape[0], points.shape[0]):
        raise ValueError(f"expected T (B,4,4) and points (B,3,H,W) with one B, got {tuple(T.shape)} and {tuple(points.shape)}")
    R, t = T[:, :3, :3], T[:, :3, 3:]
    moved = R @ points.flatten(2) + t  # (B,3,3) @ (B,3,HW): batches of 1 broadcast
    return moved.view(moved.shape[0], 3, *points.shape[2:])
