"""View synthesis: sample a context image at projected pixel coordinates (paper eq. 1 + STN).

The target pixel p_t with range d_t becomes the 3D point D Q (eq. 7; eq. 2 for a pinhole), the
pose moves it into the context frame, the context camera projects it (eq. 3 for a pinhole,
eq. 8-10 for a ray surface) to p_c, and bilinear sampling of the context image at p_c
(a spatial transformer, Jaderberg et al. 2015) gives the synthesized target I_hat_t.

Pixel maps are (B,H,W,2) = (u, v) in pixels with pixel centres at integers 0..W-1, so sampling
is ``grid_sample(align_corners=True)`` after normalising by (W-1, H-1).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from nrs_lite import poses
from nrs_lite.cameras import PIXEL_SLACK, Camera, check_map

__all__ = ["normalize_uv", "inside_image", "warp", "on_mask", "reproject", "synthesize"]

PADDING = ("zeros", "border", "reflection")


def _check_uv(uv, name="uv") -> torch.Tensor:
    if not isinstance(uv, torch.Tensor):
        raise TypeError(f"expected {name} to be a torch.Tensor of shape (B,H,W,2), got {type(uv).__name__}")
    if uv.dim() != 4 or uv.shape[-1] != 2:
        raise ValueError(f"expected {name} of shape (B,H,W,2) (u, v in pixels), got {tuple(uv.shape)}")
    if not uv.is_floating_point():
        raise TypeError(f"expected {name} to be float32 or float64, got {uv.dtype}")
    return uv


def normalize_uv(uv: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Pixels (u, v) -> grid_sample coordinates in [-1, 1] for ``align_corners=True``."""
    _check_uv(uv)
    scale = uv.new_tensor([max(width - 1, 1), max(height - 1, 1)])
    return uv / scale * 2 - 1


def inside_image(uv: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(B,H,W) bool: finite coordinates within [0, W-1] x [0, H-1] (up to ``PIXEL_SLACK`` px)."""
    _check_uv(uv)
    u, v = uv[..., 0], uv[..., 1]
    s = PIXEL_SLACK
    return torch.isfinite(uv).all(-1) & (u >= -s) & (u <= width - 1 + s) & (v >= -s) & (v <= height - 1 + s)


def warp(image: torch.Tensor, uv: torch.Tensor, valid: torch.Tensor | None = None, padding: str = "zeros",
         mode: str = "bilinear"):
    """Sample ``image`` (B,C,H,W) at pixel coordinates ``uv`` (B,H',W',2) (the STN of eq. 1).

    Returns ``(synth (B,C,H',W'), mask (B,1,H',W') bool)``; the mask is True where uv is finite,
    inside the image and ``valid`` ((B,H',W') or (B,1,H',W') bool, e.g. from ``camera.project``).
    Non-finite coordinates are sampled as outside the image (zeros / padding), never as NaN.
    """
    check_map(image, "image")
    _check_uv(uv)
    if padding not in PADDING:
        raise ValueError(f"expected padding one of {PADDING}, got {padding!r}")
    if image.dtype != uv.dtype:
        raise TypeError(f"expected image and uv of one dtype, got {image.dtype} and {uv.dtype}")
    if image.shape[0] != uv.shape[0]:
        raise ValueError(f"expected image (B,C,H,W) and uv (B,H,W,2) with one B, got {tuple(image.shape)} and {tuple(uv.shape)}")
    H, W = image.shape[-2:]
    mask = inside_image(uv, H, W)
    if valid is not None:
        if not isinstance(valid, torch.Tensor) or valid.dtype != torch.bool:
            got = valid.dtype if isinstance(valid, torch.Tensor) else type(valid).__name__
            raise TypeError(f"expected valid to be a bool tensor (B,H,W), got {got}")
        if valid.dim() == 4 and valid.shape[1] == 1:
            valid = valid[:, 0]
        if tuple(valid.shape) != tuple(mask.shape):
            raise ValueError(f"expected valid of shape {tuple(mask.shape)} (B,H,W), got {tuple(valid.shape)}")
        mask = mask & valid
    finite = torch.isfinite(uv).all(-1, keepdim=True)
    uv = torch.where(finite, uv, torch.full_like(uv, -2.0))  # far outside: padding, never NaN
    grid = normalize_uv(uv, H, W)
    synth = F.grid_sample(image, grid, mode=mode, padding_mode=padding, align_corners=True)
    return synth, mask.unsqueeze(1)


def on_mask(mask: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """(B,H',W') bool: matches ``uv`` (B,H',W',2) inside the image whose bilinear footprint lies on
    ``mask`` (B or 1,1,H,W) pixels only (a fisheye's image circle, a mirror's ring), the mask sampled
    as :func:`warp` samples the image."""
    m = mask.to(uv.dtype).expand(uv.shape[0], 1, *mask.shape[-2:])
    footprint, inside = warp(m, uv.detach())
    return inside[:, 0] & (footprint[:, 0] > 1 - 1e-6)


def reproject(depth: torch.Tensor, rays_tgt: torch.Tensor, T_ctx_from_tgt: torch.Tensor, ctx_camera: Camera,
              **project_kwargs):
    """Target pixels -> context pixel coordinates (eq. 1): ``(uv (B,H,W,2), valid (B,H,W))``.

    ``depth`` (B,1,H,W) is range along the target's unit rays ``rays_tgt`` (B,3,H,W); points
    P = D Q (eq. 7) are moved by ``T_ctx_from_tgt`` (B,4,4) and projected by ``ctx_camera``
    (extra keywords such as ``temperature`` or ``window`` go to its ``project``).
    """
    check_map(depth, "depth", 1)
    check_map(rays_tgt, "rays_tgt", 3, size=depth.shape[-2:])
    points = poses.transform_points(T_ctx_from_tgt, depth * rays_tgt)
    return ctx_camera.project(points, **project_kwargs)


def synthesize(context: torch.Tensor, depth: torch.Tensor, rays_tgt: torch.Tensor, T_ctx_from_tgt: torch.Tensor,
               ctx_camera: Camera, padding: str = "zeros", **project_kwargs):
    """Synthesize the target from a context image: ``(synth (B,C,H,W), mask (B,1,H,W) bool)``.

    :func:`reproject` then :func:`warp`; the mask marks pixels whose point lands in the context
    image in front of the context camera.
    """
    uv, valid = reproject(depth, rays_tgt, T_ctx_from_tgt, ctx_camera, **project_kwargs)
    return warp(context, uv, valid, padding=padding)
