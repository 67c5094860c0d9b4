"""Ray surface templates Q0 (paper sec. 3.3 and 4.2): generate, save, load, resample.

NRS learns a residual on top of a fixed template, Q = normalize(Q0 + lambda_r Q_r). Without
calibration the paper's template is a pinhole with dummy intrinsics fx = cx = W/2,
fy = cy = H/2: unproject a plane at a fixed distance (eq. 2) and normalise. With a (rough)
calibration any analytic camera gives its template through :func:`template_from`.

On disk a template is ``.npy`` float32 of shape (3,H,W) (unit rays, OpenCV frame), the same
layout as a sequence's ``rays.npy``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from nrs_lite import cameras
from nrs_lite.checks import is_int

__all__ = ["pinhole_template", "template_from", "resample_rays", "save_template", "load_template"]


def pinhole_template(height: int, width: int, batch: int = 1, dtype=torch.float32, device=None) -> torch.Tensor:
    """The paper's dummy pinhole template (B,3,H,W): fx = cx = W/2, fy = cy = H/2 (sec. 4.2).

    The rays are the normalised points of a plane at unit z-depth, d K^-1 p~ (eq. 2).
    """
    if not is_int(batch) or batch <= 0:
        raise ValueError(f"expected batch to be a positive int, got {batch!r}")
    cam = cameras.Pinhole(width / 2, height / 2, width / 2, height / 2, height, width, dtype=dtype, device=device)
    plane = cam.unproject(torch.ones(1, 1, height, width, dtype=dtype, device=device), z_depth=True)
    return F.normalize(plane, dim=1).expand(batch, -1, -1, -1).contiguous()


def template_from(camera: cameras.Camera) -> torch.Tensor:
    """The ray surface (B,3,H,W) of an analytic (or learned) camera: a template from calibration."""
    if not isinstance(camera, cameras.Camera):
        raise TypeError(f"expected a cameras.Camera, got {type(camera).__name__}")
    return camera.rays()


def resample_rays(rays: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Resample a ray field (B,3,H,W) to (B,3,height,width) and renormalise.

    Pixel centres map with ``align_corners=True``: old columns 0..W-1 span new columns
    0..width-1, so a camera with intrinsics (fx, cx) becomes fx * (width-1)/(W-1),
    cx * (width-1)/(W-1). The unit vectors are interpolated bilinearly and renormalised (a
    good approximation of interpolation on the sphere when neighbouring rays are close).
    """
    cameras.check_map(rays, "rays", 3)
    height, width = cameras._check_size(height, width)
    if tuple(rays.shape[-2:]) == (height, width):
        return F.normalize(rays, dim=1)
    out = F.interpolate(rays, size=(height, width), mode="bilinear", align_corners=True)
    return F.normalize(out, dim=1)


def save_template(path, rays: torch.Tensor) -> Path:
    """Write unit rays (3,H,W) or (1,3,H,W) to ``path`` as float32 ``.npy`` (3,H,W)."""
    if isinstance(rays, torch.Tensor) and rays.dim() == 4 and rays.shape[0] == 1:
        rays = rays[0]
    if not isinstance(rays, torch.Tensor) or rays.dim() != 3 or rays.shape[0] != 3:
        got = tuple(rays.shape) if isinstance(rays, torch.Tensor) else type(rays).__name__
        raise ValueError(f"expected rays of shape (3,H,W) or (1,3,H,W), got {got}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.save(path, F.normalize(rays.detach().float(), dim=0).cpu().numpy())
    return path


def load_template(path, height: int | None = None, width: int | None = None, dtype=torch.float32,
                  device=None) -> torch.Tensor:
    """Read a template ``.npy`` (3,H,W) -> (1,3,H,W), resampled to (height, width) when given."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"expected a ray template .npy file, not found: {path}")
    arr = np.load(path)
    if arr.ndim != 3 or arr.shape[0] != 3:
        raise ValueError(f"expected a (3,H,W) ray array in {path}, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"expected finite rays in {path}, got NaN/inf values")
    rays = torch.from_numpy(np.ascontiguousarray(arr)).to(dtype=dtype, device=device)[None]
    H, W = rays.shape[-2:]
    return resample_rays(rays, height or H, width or W)
