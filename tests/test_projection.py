"""Softmax / argmax projection onto ray surfaces (paper eq. 8/9/10), checked against analytic
cameras (Pinhole eq. 3, Kannala-Brandt = cv2.fisheye), a naive gather formulation, brute force
and float64 gradcheck."""

import math

import pytest
import torch
import torch.nn.functional as F

from nrs_lite import cameras, projection
from nrs_lite.projection import argmax_project, softmax_project

# ---------------------------------------------------------------------------------------------
# independent references written here
# ---------------------------------------------------------------------------------------------


def naive_window(points, rays, tau, k, center=None, mask=None):
    """Eq. 10 in a k x k window: materialise every candidate (gather), plain autograd.

    Cosines as plain dot products of the normalised point and ray directions.
    """
    B, _, H, W = points.shape
    r = F.normalize(points, dim=1)
    rays = F.normalize(rays, dim=1)
    rad = k // 2
    if center is None:
        ys, xs = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
        cx, cy = xs.expand(B, H, W), ys.expand(B, H, W)
    else:
        c = torch.round(center).long()
        cx, cy = c[..., 0], c[..., 1]
    off = torch.arange(-rad, rad + 1)
    x = (cx[..., None, None] + off.view(1, 1, 1, 1, -1)).expand(B, H, W, k, k).reshape(B, H, W, -1)
    y = (cy[..., None, None] + off.view(1, 1, 1, -1, 1)).expand(B, H, W, k, k).reshape(B, H, W, -1)
    inside = (x >= 0) & (x < W) & (y >= 0) & (y < H)
    idx = (y.clamp(0, H - 1) * W + x.clamp(0, W - 1)).view(B, 1, -1).expand(B, 3, -1)
    cand = torch.gather(rays.expand(B, 3, H, W).reshape(B, 3, -1), 2, idx).view(B, 3, H, W, k * k)
    cos = (cand * r[..., None]).sum(1)
    if mask is not None:
        inside = inside & torch.gather(mask.expand(B, 1, H, W).reshape(B, -1), 1, idx[:, 0]).view(B, H, W, -1)
    tau = torch.as_tensor(tau, dtype=points.dtype).reshape(-1, 1, 1, 1)
    p = (cos / tau).masked_fill(~inside, -math.inf).softmax(-1)
    return torch.stack([(p * x).sum(-1), (p * y).sum(-1)], -1)


def naive_full(points, rays, tau, mask=None):
    """Eq. 10 over all HW pixels with the (HW)^2 matrix M of the paper."""
    B, _, H, W = points.shape
    r = F.normalize(points, dim=1).flatten(2)
    rays = F.normalize(rays, dim=1)
    M = torch.einsum("bcj,bci->bji", r, rays.expand(B, 3, H, W).flatten(2))
    if mask is not None:
        M = M.masked_fill(~mask.expand(B, 1, H, W).reshape(B, 1, -1), -math.inf)
    p = (M / tau).softmax(-1)
    grid = cameras.pixel_grid(H, W, points.dtype).reshape(-1, 2)
    return (p @ grid).view(B, H, W, 2)


def rot(axis_angle, dtype):
    import kornia

    return kornia.geometry.conversions.axis_angle_to_rotation_matrix(torch.tensor([axis_angle], dtype=dtype))[0]


def moved_points(cam, B, dtype, motion=1.0, seed=0):
    """Points of a smooth random range map seen by ``cam``, moved into a context frame by a small pose."""
    g = torch.Generator().manual_seed(seed)
    H, W = cam.height, cam.width
    depth = 4 + torch.rand(B, 1, H, W, generator=g, dtype=dtype)
    depth = F.avg_pool2d(depth, 5, 1, 2, count_include_pad=False)
    pts = depth * cam.rays().expand(B, 3, H, W)
    R = rot([0.01 * motion, -0.015 * motion, 0.005 * motion], dtype)
    t = torch.tensor([0.05, -0.03, 0.1], dtype=dtype).view(1, 3, 1, 1) * motion
    return torch.einsum("ij,bjhw->bihw", R, pts) + t


def interior(H, W, margin):
    m = torch.zeros(H, W, dtype=torch.bool)
    m[margin:H - margin, margin:W - margin] = True
    return m


def random_rays(B, H, W, dtype, seed=0, spread=0.3):
    g = torch.Generator().manual_seed(seed)
    base = torch.tensor([0.0, 0.0, 1.0], dtype=dtype).view(1, 3, 1, 1)
    return F.normalize(base + spread * torch.randn(B, 3, H, W, generator=g, dtype=dtype), dim=1)


# ---------------------------------------------------------------------------------------------
# analytic cameras: the softmax at a temperature below one ray pitch reproduces their projection
# ---------------------------------------------------------------------------------------------
ANALYTIC = {
    "pinhole": lambda dt: cameras.Pinhole(torch.tensor([40.0, 44.0], dtype=dt), 40.0, 15.5, 11.5, 24, 32, dtype=dt),
    "kannala_brandt": lambda dt: cameras.KannalaBrandt(20.0, 21.0, 15.5, 11.5, 0.05, -0.01, 0.002, 0.0, 24, 32,
                                                       dtype=dt),
}


@pytest.mark.parametrize("model", sorted(ANALYTIC))
@pytest.mark.parametrize("search", ["full", "window", "centred"])
def test_reproduces_analytic_projection(model, search):
    dt = torch.float64
    cam = ANALYTIC[model](dt)
    B = 2
    rays = cam.rays().expand(B, 3, cam.height, cam.width)
    pc = moved_points(cam, B, dt)
    uv_ref, valid_ref = cam.project(pc)
    # kernel width 0.7 ray pitch, per batch element (B,) temperatures
    tau = projection.temperature_for_width(0.7 * projection.angular_pitch(rays))
    window, center = {"full": (None, None), "window": (11, None), "centred": (7, uv_ref)}[search]
    uv, valid = softmax_project(pc, rays, tau, window=window, center=center, return_valid=True)
    sel = interior(cam.height, cam.width, 4) & valid_ref
    err = (uv - uv_ref).norm(dim=-1)[sel]
    assert sel.sum() > 0.7 * sel[0].numel()
    assert err.max() < 0.05, f"max error {err.max():.4f} px"
    assert valid[sel].all()
    # float32 gives the same answer within float32 cosine resolution
    uv32 = softmax_project(pc.float(), rays.float(), tau.float(), window=window,
                           center=None if center is None else center.float())
    assert uv32.dtype == torch.float32
    assert (uv32.double() - uv_ref).norm(dim=-1)[sel].max() < 0.06


def test_ray_surface_project_uses_softmax():
    dt = torch.float64
    cam = ANALYTIC["pinhole"](dt)
    pc = moved_points(cam, 2, dt)
    rs = cameras.RaySurface(cam.rays())
    tau = float(projection.temperature_for_width(0.7 * projection.angular_pitch(cam.rays()).max()))
    uv, valid = rs.project(pc, temperature=tau, window=11)
    uv2, valid2 = softmax_project(pc, cam.rays(), tau, window=11, return_valid=True)
    assert torch.allclose(uv, uv2, atol=1e-9) and torch.equal(valid, valid2)
    uv_ref, _ = cam.project(pc)
    sel = interior(cam.height, cam.width, 4)
    assert (uv - uv_ref).norm(dim=-1)[:, sel].max() < 0.05


def test_coarse_association_close_to_full_resolution():
    dt = torch.float64
    cam = cameras.Pinhole(40.0, 40.0, 15.5, 11.5, 24, 32, dtype=dt)
    # a fronto-parallel plane: the flow is smooth, so half-resolution association + bilinear
    # upsampling must agree with the analytic projection
    pts = 5.0 * cam.unproject(torch.ones(1, 1, 24, 32, dtype=dt), z_depth=True)
    pc = pts + torch.tensor([0.05, 0.02, 0.0], dtype=dt).view(1, 3, 1, 1)
    uv_ref, _ = cam.project(pc)
    rays = cam.rays()
    tau = projection.temperature_for_width(0.7 * 2 * float(projection.angular_pitch(rays)))  # coarse pitch
    uv, valid = softmax_project(pc, rays, tau, window=5, coarse=True, return_valid=True)
    assert uv.shape == (1, 24, 32, 2) and valid.shape == (1, 24, 32)
    sel = interior(24, 32, 5)
    err = (uv - uv_ref).norm(dim=-1)[0][sel]
    assert err.max() < 0.1, f"coarse max error {err.max():.4f} px"
    assert valid[0][sel].all()


# ---------------------------------------------------------------------------------------------
# windowed / full == naive formulations (outputs and gradients)
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "B,H,W,k,centred,dtype",
    [
        (1, 6, 7, 3, False, torch.float64),
        (2, 8, 9, 5, False, torch.float32),
        (2, 9, 8, 7, False, torch.float64),
        (1, 7, 6, 5, True, torch.float32),
        (2, 8, 10, 3, True, torch.float64),
        (2, 9, 9, 7, True, torch.float32),
    ],
)
def test_windowed_equals_naive_gather(B, H, W, k, centred, dtype):
    g = torch.Generator().manual_seed(B * 100 + k)
    pts = torch.randn(B, 3, H, W, generator=g, dtype=dtype) + torch.tensor([0, 0, 3.0], dtype=dtype).view(1, 3, 1, 1)
    rays = random_rays(B, H, W, dtype, seed=k)
    center = torch.rand(B, H, W, 2, generator=g, dtype=dtype) * torch.tensor([W + 3.0, H + 3.0], dtype=dtype) - 2 \
        if centred else None
    mask = torch.rand(B, 1, H, W, generator=g) > 0.2
    tau = torch.tensor([0.05, 0.02][:B], dtype=dtype)
    pts.requires_grad_(True)
    rays.requires_grad_(True)
    out = softmax_project(pts, rays, tau, window=k, center=center, ray_mask=mask)
    ref = naive_window(pts, rays, tau, k, center=center, mask=mask)
    # pixels with no valid candidate: the naive softmax gives NaN, ours the window centre
    has = torch.isfinite(ref).all(-1)
    assert has.float().mean() > 0.8
    assert (out - ref)[has].abs().max() < 1e-4
    gw = torch.randn(out.shape, generator=g, dtype=dtype) * has[..., None]
    ga = torch.autograd.grad((out * gw).sum(), (pts, rays))
    gb = torch.autograd.grad((torch.where(has[..., None], ref, 0) * gw).sum(), (pts, rays))
    for a, b in zip(ga, gb):
        assert (a - b).abs().max() <= 1e-4 * b.abs().max()


@pytest.mark.parametrize("chunk", [None, 1, 5])
def test_full_search_equals_naive_and_chunking_is_invisible(chunk):
    dt = torch.float64
    pts = torch.randn(2, 3, 5, 6, dtype=dt) + torch.tensor([0, 0, 3.0], dtype=dt).view(1, 3, 1, 1)
    rays = random_rays(2, 5, 6, dt)
    mask = torch.rand(2, 1, 5, 6) > 0.2
    pts.requires_grad_(True)
    out = softmax_project(pts, rays, 0.03, ray_mask=mask, chunk=chunk)
    ref = naive_full(pts, rays, 0.03, mask=mask)
    assert (out - ref).abs().max() < 1e-10
    ga, = torch.autograd.grad(out.sum(), pts)
    gb, = torch.autograd.grad(ref.sum(), pts)
    assert (ga - gb).abs().max() < 1e-10 * max(1.0, gb.abs().max().item())


def test_window_row_chunks_are_invisible():
    dt = torch.float64
    pts = torch.randn(1, 3, 8, 9, dtype=dt) + torch.tensor([0, 0, 3.0], dtype=dt).view(1, 3, 1, 1)
    rays = random_rays(1, 8, 9, dt)
    a = softmax_project(pts, rays, 0.05, window=5, chunk=1)
    b = softmax_project(pts, rays, 0.05, window=5, chunk=3)
    c = softmax_project(pts, rays, 0.05, window=5)
    assert torch.allclose(a, c, atol=1e-12) and torch.allclose(b, c, atol=1e-12)


def test_float32_small_temperature_precision():
    """The windowed op evaluates cos - 1 as -|r - Q|^2 / 2: float32 stays close to float64 where a
    float32 dot product (naive) has lost the ~1e-7 angle differences that matter at tau ~ 1e-7."""
    cam = cameras.Pinhole(800.0, 800.0, 15.5, 11.5, 24, 32, dtype=torch.float64)
    rays = cam.rays()
    pc = moved_points(cam, 1, torch.float64, motion=0.1)
    tau = projection.temperature_for_width(0.5 * float(projection.angular_pitch(rays)))
    ref = softmax_project(pc, rays, tau, window=7)
    ours = softmax_project(pc.float(), rays.float(), tau, window=7).double()
    naive = naive_window(pc.float(), rays.float(), torch.tensor(tau, dtype=torch.float32), 7).double()
    sel = interior(24, 32, 4)
    assert (ours - ref)[0][sel].abs().max() < 1e-3
    assert (naive - ref)[0][sel].abs().max() > 10 * (ours - ref)[0][sel].abs().max()


def test_only_ray_directions_matter():
    dt = torch.float64
    pts = torch.randn(1, 3, 6, 7, dtype=dt) + torch.tensor([0, 0, 3.0], dtype=dt).view(1, 3, 1, 1)
    rays = random_rays(1, 6, 7, dt)
    scale = 0.5 + torch.rand(1, 1, 6, 7, dtype=dt)
    for window in (None, 3):
        a = softmax_project(pts, rays, 0.05, window=window)
        b = softmax_project(2.5 * pts, scale * rays, 0.05, window=window)
        assert torch.allclose(a, b, atol=1e-10)


def test_rays_broadcast_over_batch():
    dt = torch.float64
    rays = random_rays(1, 6, 7, dt)
    pts = torch.randn(3, 3, 6, 7, dtype=dt) + torch.tensor([0, 0, 3.0], dtype=dt).view(1, 3, 1, 1)
    out = softmax_project(pts, rays, 0.05, window=3)
    ref = softmax_project(pts, rays.expand(3, 3, 6, 7), 0.05, window=3)
    assert torch.allclose(out, ref, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# argmax reference (eq. 8/9)
# ---------------------------------------------------------------------------------------------
def test_argmax_brute_force_and_softmax_limit():
    dt = torch.float64
    B, H, W = 2, 6, 7
    pts = torch.randn(B, 3, H, W, dtype=dt) + torch.tensor([0, 0, 3.0], dtype=dt).view(1, 3, 1, 1)
    rays = random_rays(B, H, W, dt)
    uv = argmax_project(pts, rays)
    # brute force with python loops
    r = F.normalize(pts, dim=1)
    for b in range(B):
        for y in range(H):
            for x in range(W):
                dots = (rays[b] * r[b, :, y, x, None, None]).sum(0)
                i = int(dots.flatten().argmax())
                assert uv[b, y, x].tolist() == [i % W, i // W]
    # a window covering the whole image equals the full search
    assert torch.equal(argmax_project(pts, rays, window=2 * max(H, W) - 1), uv)
    # eq. 10 tends to eq. 9 as the temperature goes to 0
    soft = softmax_project(pts, rays, 1e-7)
    assert (soft - uv).abs().max() < 1e-3
    soft_w = softmax_project(pts, rays, 1e-7, window=5)
    assert (soft_w - argmax_project(pts, rays, window=5)).abs().max() < 1e-3


# ---------------------------------------------------------------------------------------------
# custom backward: float64 gradcheck; extreme temperatures
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["window", "centred", "full"])
def test_gradcheck_custom_backward(mode):
    dt = torch.float64
    B, H, W = 2, 5, 6
    pts = (torch.randn(B, 3, H, W, dtype=dt) + torch.tensor([0, 0, 3.0], dtype=dt).view(1, 3, 1, 1)).requires_grad_()
    rays = random_rays(B, H, W, dt).requires_grad_()
    mask = torch.rand(B, 1, H, W) > 0.15
    center = torch.rand(B, H, W, 2, dtype=dt) * torch.tensor([W - 1.0, H - 1.0], dtype=dt) if mode == "centred" else None
    window = None if mode == "full" else 3
    tau = torch.tensor([0.05, 0.1], dtype=dt)

    def f(p, q):
        return softmax_project(p, q, tau, window=window, center=center, ray_mask=mask)

    assert torch.autograd.gradcheck(f, (pts, rays), eps=1e-6, atol=1e-7, rtol=1e-5)


@pytest.mark.parametrize("window", [None, 5])
def test_tiny_temperature_is_finite(window):
    cam = cameras.Pinhole(10.0, 10.0, 5.5, 4.5, 10, 12)
    pts = moved_points(cam, 2, torch.float32, motion=2.0).requires_grad_()
    rays = cam.rays().expand(2, 3, 10, 12).clone().requires_grad_()
    uv, valid = softmax_project(pts, rays, 1e-8, window=window, return_valid=True)
    assert torch.isfinite(uv).all()
    gp, gq = torch.autograd.grad((uv * torch.randn_like(uv)).sum(), (pts, rays))
    assert torch.isfinite(gp).all() and torch.isfinite(gq).all()
    # and it is the hard argmax
    assert (uv - argmax_project(pts, rays, window=window)).abs().max() < 1e-3


def test_autocast_keeps_float32_logits():
    cam = cameras.Pinhole(10.0, 10.0, 5.5, 4.5, 10, 12)
    pts = moved_points(cam, 1, torch.float32)
    rays = cam.rays()
    ref = softmax_project(pts, rays, 1e-4, window=5)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = softmax_project(pts.bfloat16(), rays, 1e-4, window=5)
    assert out.dtype == torch.float32
    # bfloat16 *inputs* lose precision, the op itself runs in float32
    assert (out - softmax_project(pts.bfloat16().float(), rays, 1e-4, window=5)).abs().max() < 1e-4
    assert (out - ref).abs().max() < 0.5


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    cam = cameras.Pinhole(10.0, 10.0, 5.5, 4.5, 10, 12)
    pts = moved_points(cam, 2, torch.float32)
    rays = cam.rays().expand(2, 3, 10, 12)
    center = cam.project(pts)[0]
    for window, c in ((None, None), (5, None), (5, center)):
        a = softmax_project(pts, rays, 1e-3, window=window, center=c)
        b = softmax_project(pts.cuda(), rays.cuda(), 1e-3, window=window, center=None if c is None else c.cuda())
        assert (a - b.cpu()).abs().max() < 1e-4


# ---------------------------------------------------------------------------------------------
# validity flags
# ---------------------------------------------------------------------------------------------
def _pinhole_setup(H=16, W=20, f=20.0):
    cam = cameras.Pinhole(f, f, (W - 1) / 2, (H - 1) / 2, H, W, dtype=torch.float64)
    rays = cam.rays()
    tau = projection.temperature_for_width(0.7 * float(projection.angular_pitch(rays)))
    return cam, rays, tau


@pytest.mark.parametrize("window", [None, 7])
def test_behind_camera_and_outside_fov_are_invalid(window):
    cam, rays, tau = _pinhole_setup()
    pts = 3.0 * rays.clone()
    pts[:, :, :4] *= -1.0  # rows 0-3: behind the camera
    pts[:, 0, 6:9] += 30.0  # rows 6-8: far to the right, outside the field of view
    pts[:, :, 12, 10] = 0.0  # a zero-norm point
    uv, valid = softmax_project(pts, rays, tau, window=window, return_valid=True)
    assert not valid[0, :4].any()
    assert not valid[0, 6:9].any()
    assert not valid[0, 12, 10]
    inner = interior(16, 20, 1)
    ok = inner.clone()
    ok[:4] = False
    ok[6:9] = False
    ok[12, 10] = False
    assert valid[0][ok].all()
    assert torch.isfinite(uv).all()


def test_window_border_match_is_invalid():
    cam, rays, tau = _pinhole_setup()
    pts = 3.0 * rays
    pc = pts + torch.tensor([0.45, 0.0, 0.0], dtype=pts.dtype).view(1, 3, 1, 1)  # ~3 px flow to the right
    uv_ref, _ = cam.project(pc)
    flow = (uv_ref[..., 0] - cameras.pixel_grid(16, 20, pts.dtype)[..., 0])[0]
    assert flow[3:-3, 3:-3].min() > 2.5
    sel = interior(16, 20, 4) & (flow < 3.5)
    # a 5x5 window (radius 2) cannot reach: the best ray is on its border -> invalid
    _, valid5 = softmax_project(pc, rays, tau, window=5, return_valid=True)
    assert not valid5[0][sel].any()
    # a 9x9 window reaches: valid and correct
    uv9, valid9 = softmax_project(pc, rays, tau, window=9, return_valid=True)
    assert valid9[0][sel].all()
    assert (uv9 - uv_ref).norm(dim=-1)[0][sel].max() < 0.05
    # a small window centred on the analytic projection also reaches
    uvc, validc = softmax_project(pc, rays, tau, window=5, center=uv_ref, return_valid=True)
    assert validc[0][sel].all()
    assert (uvc - uv_ref).norm(dim=-1)[0][sel].max() < 0.05


@pytest.mark.parametrize("window", [None, 5])
def test_masked_rays_are_excluded(window):
    cam, rays, tau = _pinhole_setup()
    pts = 3.0 * rays
    mask = torch.ones(1, 1, 16, 20, dtype=torch.bool)
    mask[..., 4:12, 6:14] = False
    uv, valid = softmax_project(pts, rays, tau, window=window, ray_mask=mask, return_valid=True)
    # points whose rays are masked deep inside the hole have no valid ray near them
    assert not valid[0, 7:9, 9:11].any()
    # the matches never land on a masked ray
    if window is None:
        hard = argmax_project(pts, rays, ray_mask=mask)
        assert mask[0, 0][hard[0, ..., 1].long(), hard[0, ..., 0].long()].all()
    # far from the hole everything is as without a mask
    uv0 = softmax_project(pts, rays, tau, window=window)
    far = interior(16, 20, 1)
    far[1:15, 3:17] = False  # 3+ pixels from the hole
    assert valid[0][far].all()
    assert (uv - uv0)[0][far].abs().max() < 1e-3


def test_no_valid_candidate_falls_back_to_window_centre():
    cam, rays, tau = _pinhole_setup()
    pts = 3.0 * rays
    mask = torch.zeros(1, 1, 16, 20, dtype=torch.bool)
    uv, valid = softmax_project(pts, rays, tau, window=3, ray_mask=mask, return_valid=True)
    assert not valid.any()
    assert torch.equal(uv, cameras.pixel_grid(16, 20, uv.dtype))


# ---------------------------------------------------------------------------------------------
# temperature helpers
# ---------------------------------------------------------------------------------------------
def test_angular_width_is_the_kernel_width():
    assert projection.angular_width(projection.temperature_for_width(0.01)) == pytest.approx(0.01)
    # exp(cos(theta)/T) / exp(1/T) ~ exp(-theta^2 / (2T)) with theta = sqrt(T): e^-1/2
    T = 1e-4
    theta = projection.angular_width(T)
    assert math.exp((math.cos(theta) - 1) / T) == pytest.approx(math.exp(-0.5), rel=1e-3)


def test_angular_pitch_against_numpy():
    import numpy as np

    f, H, W = 50.0, 9, 11
    cam = cameras.Pinhole(f, f, (W - 1) / 2, (H - 1) / 2, H, W, dtype=torch.float64)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(u - (W - 1) / 2) / f, (v - (H - 1) / 2) / f, np.ones_like(u, dtype=float)])
    d /= np.linalg.norm(d, axis=0)
    ang = np.concatenate([np.arccos(np.clip((d[:, :, 1:] * d[:, :, :-1]).sum(0), -1, 1)).ravel(),
                          np.arccos(np.clip((d[:, 1:] * d[:, :-1]).sum(0), -1, 1)).ravel()])
    pitch = projection.angular_pitch(cam.rays())
    assert pitch.shape == (1,)
    # torch.median returns the lower middle value
    assert float(pitch) == pytest.approx(np.sort(ang)[(ang.size - 1) // 2], rel=1e-5)
    assert float(pitch) == pytest.approx(1 / f, rel=0.02)


@pytest.mark.parametrize("kind", ["geometric", "linear", "cosine"])
def test_temperature_schedule_anneals(kind):
    s = projection.TemperatureSchedule(1e-3, 1e-5, 100, kind=kind)
    vals = [s(i) for i in range(0, 101, 10)]
    assert vals[0] == pytest.approx(1e-3) and vals[-1] == pytest.approx(1e-5)
    assert all(a > b for a, b in zip(vals, vals[1:]))
    assert s(-5) == pytest.approx(1e-3) and s(500) == pytest.approx(1e-5)
    if kind == "geometric":
        assert s(50) == pytest.approx(1e-4)
    assert s.width_deg(0) == pytest.approx(math.degrees(math.sqrt(1e-3)))


def test_temperature_schedule_from_pitch():
    rays = cameras.Pinhole(100.0, 100.0, 15.5, 11.5, 24, 32).rays()
    s = projection.TemperatureSchedule.from_pitch(rays, steps=10, start_pitches=2.0, end_pitches=0.2)
    pitch = float(projection.angular_pitch(rays))
    assert projection.angular_width(s(0)) == pytest.approx(2 * pitch, rel=1e-5)
    assert projection.angular_width(s(10)) == pytest.approx(0.2 * pitch, rel=1e-5)
    assert "deg" in repr(s)


# ---------------------------------------------------------------------------------------------
# bad input -> one-line errors
# ---------------------------------------------------------------------------------------------
def _bad_cases():
    pts = torch.randn(2, 3, 6, 7)
    rays = random_rays(2, 6, 7, torch.float32)
    return [
        (ValueError, dict(points=pts[:, :2], rays=rays, temperature=0.1), "points must have shape"),
        (ValueError, dict(points=pts, rays=rays[..., :5], temperature=0.1), "rays must have shape"),
        (TypeError, dict(points=pts.long(), rays=rays, temperature=0.1), "floating point"),
        (TypeError, dict(points=pts.numpy(), rays=rays, temperature=0.1), "torch.Tensor"),
        (ValueError, dict(points=pts, rays=rays, temperature=0.1, window=4), "odd"),
        (ValueError, dict(points=pts, rays=rays, temperature=0.1, window=0), "odd"),
        (ValueError, dict(points=pts, rays=rays, temperature=0.1, window=15), "larger than the image"),
        (ValueError, dict(points=pts, rays=rays, temperature=0.0), "temperature"),
        (ValueError, dict(points=pts, rays=rays, temperature=torch.ones(3)), "temperature"),
        (ValueError, dict(points=pts, rays=rays, temperature=0.1, window=3, center=torch.zeros(2, 6, 7)), "center"),
        (ValueError, dict(points=pts, rays=rays, temperature=0.1, center=torch.zeros(2, 6, 7, 2)), "center"),
        (ValueError, dict(points=pts, rays=rays, temperature=0.1, ray_mask=torch.ones(2, 6, 7, dtype=torch.bool)),
         "ray_mask"),
        (ValueError, dict(points=pts, rays=rays, temperature=0.1, window=3, chunk=0), "chunk"),
        (ValueError, dict(points=pts[..., :2, :2], rays=rays[..., :2, :2], temperature=0.1, coarse=True), "coarse"),
    ]


@pytest.mark.parametrize("i", range(14))
def test_bad_input_one_line_errors(i):
    exc, kw, words = _bad_cases()[i]
    with pytest.raises(exc) as e:
        softmax_project(**kw)
    msg = str(e.value)
    assert words in msg and "\n" not in msg


def test_argmax_bad_input():
    with pytest.raises(ValueError, match="odd"):
        argmax_project(torch.randn(1, 3, 4, 4), random_rays(1, 4, 4, torch.float32), window=2)
    with pytest.raises(ValueError, match="temperatures must be > 0"):
        projection.TemperatureSchedule(0.0, 1e-3, 10)
    with pytest.raises(ValueError, match="kind"):
        projection.TemperatureSchedule(1e-2, 1e-3, 10, kind="step")


# ---------------------------------------------------------------------------------------------
# window centres from the surface itself (coarse full search + Gauss-Newton)
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("model", sorted(ANALYTIC))
def test_surface_center_finds_the_analytic_projection(model):
    """At an analytic camera's own rays the centre is its closed-form projection (sub-pixel), also
    for motions far larger than any window (the template-flow centre would be pixels off)."""
    dt = torch.float64
    cam = ANALYTIC[model](dt)
    B = 2
    rays = cam.rays().expand(B, 3, cam.height, cam.width)
    pc = moved_points(cam, B, dt, motion=12.0)
    uv_ref, valid_ref = cam.project(pc)
    sel = interior(cam.height, cam.width, 2) & valid_ref
    moved = (uv_ref - cameras.pixel_grid(cam.height, cam.width, dt)).norm(dim=-1)[sel]
    assert moved.max() > 6  # outside an 11 x 11 window centred on the target pixel
    c = projection.surface_center(pc, rays)
    assert c.shape == uv_ref.shape and c.dtype == dt
    err = (c - uv_ref).norm(dim=-1)[sel]
    assert sel.sum() > 0.5 * sel[0].numel()
    assert torch.quantile(err, 0.99) < 0.05 and err.max() < 1.0, (float(torch.quantile(err, 0.99)), float(err.max()))
    # a 7 x 7 softmax window there reproduces the projection (as when centred on the true match)
    tau = projection.temperature_for_width(0.7 * projection.angular_pitch(rays))
    uv = softmax_project(pc, rays, tau, window=7, center=c)
    u, v = uv_ref[..., 0], uv_ref[..., 1]
    away = sel & (u > 3) & (u < cam.width - 4) & (v > 3) & (v < cam.height - 4)  # kernel not cut by the edge
    assert torch.quantile((uv - uv_ref).norm(dim=-1)[away], 0.99) < 0.05


def test_surface_center_stays_on_valid_rays_and_in_the_image():
    cam, rays, tau = _pinhole_setup()
    pts = 3.0 * rays.roll(3, dims=-1)  # points seen 3 columns to the left
    mask = torch.ones(1, 1, 16, 20, dtype=torch.bool)
    mask[..., 4:12, 6:14] = False
    c = projection.surface_center(pts, rays, ray_mask=mask)
    u, v = c[0, ..., 0], c[0, ..., 1]
    assert (u >= 0).all() and (u <= 19).all() and (v >= 0).all() and (v <= 15).all()
    assert mask[0, 0][v.round().long(), u.round().long()].all()
    # where nothing is masked nearby it is the roll: column x - 3
    ref = cameras.pixel_grid(16, 20, c.dtype)[0, ..., 0] - 3
    assert (u - ref)[1:3, 4:18].abs().max() < 0.05


def test_surface_center_bad_input():
    rays = cameras.Pinhole(10.0, 10.0, 9.5, 7.5, 16, 20).rays()
    with pytest.raises(ValueError, match="iters"):
        projection.surface_center(3.0 * rays, rays, iters=-1)
    with pytest.raises(ValueError, match="rays must have shape"):
        projection.surface_center(3.0 * rays, rays[..., :10])
    with pytest.raises(ValueError, match="at least 2x2"):
        projection.surface_center(torch.ones(1, 3, 1, 5), torch.ones(1, 3, 1, 5))
