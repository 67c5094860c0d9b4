"""Calibration from a ray surface: fit a parametric camera to a (learned) per-pixel ray field.

The paper leaves "self-supervised learning as a *calibration* tool for general cameras" to future
work (sec. 2). A learned ray surface Q (paper eq. 7, centre S = 0) is a complete central camera,
but downstream tools want a handful of parameters. This module fits them:

* :func:`fit_pinhole`, :func:`fit_kannala_brandt`, :func:`fit_unified` take a unit ray field
  (1|B,3,H,W) in the OpenCV camera frame (x right, y down, z forward) and return the camera of
  that family whose projection (paper eq. 3 for the pinhole, ``cv2.fisheye`` / ``cv2.omnidir``
  for the others) best maps each pixel's ray back onto that pixel, plus a report;
* :func:`fit_correspondences` does the same for scattered (pixel, ray) pairs;
* :func:`central_fit` measures how central a (possibly non-central) ray field is: the single
  centre closest to all ray lines, and the angular error of the best central surface.

Objective. Like a classical calibration, the fit minimises the *reprojection error* in pixels,
``sum_i || project(Q_i) - p_i ||^2`` over the valid pixels p_i (eq. 3 with the model's
distortion), with Levenberg-Marquardt in float64; the Jacobian comes from autograd through
:mod:`nrs_lite.cameras` (one backward pass per parameter), so the fitted models are exactly the
library's (and OpenCV's) models. The report gives both natural errors: reprojection (``rms_px``,
``p95_px``) and the angle between the fitted camera's rays and the target rays (``median_deg``,
``p95_deg``, ``mean_deg``, over all given pixels, including those the model cannot see).
``objective="angle"`` minimises the ray angle instead (every pixel weighs the same; the better
choice for a model that cannot see all rays, e.g. a pinhole fitted to a fisheye).

Robust initialisation (no guess needed): the principal point is where the ray closest to the
optical axis +z sits, refined with a local pinhole fit of (x/z, y/z) against (u, v) in the pixels
around it, whose slope is the inverse focal length (the angular pitch at the centre: every model
here is a pinhole of focal f / (1 + xi) (unified) or f (others) at its centre); then the
distortion is initialised in closed form (Kannala-Brandt: linear least squares for k1..k4) or by
a 1-D search (unified xi, with the focal lengths solved linearly for each xi).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from nrs_lite import cameras
from nrs_lite.checks import is_int, is_number

__all__ = [
    "MODELS",
    "fit_pinhole",
    "fit_kannala_brandt",
    "fit_unified",
    "fit_correspondences",
    "central_fit",
]

_CLASSES = {"pinhole": cameras.Pinhole, "kannala_brandt": cameras.KannalaBrandt, "unified": cameras.Unified}
#: the parametric families :func:`fit_correspondences` knows, and their parameter order
MODELS = {name: cls.param_names for name, cls in _CLASSES.items()}


# ----------------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------------
def _check_field(rays, mask):
    """(B,3,H,W) float rays and (B,1,H,W) bool mask (finite, non-zero rays only) in float64."""
    cameras.check_map(rays, "rays", 3)
    B, _, H, W = rays.shape
    if mask is None:
        mask = torch.ones(B, 1, H, W, dtype=torch.bool, device=rays.device)
    else:
        if not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool:
            got = mask.dtype if isinstance(mask, torch.Tensor) else type(mask).__name__
            raise TypeError(f"expected mask to be a bool tensor (B,1,H,W), got {got}")
        if mask.dim() != 4 or mask.shape[1] != 1 or tuple(mask.shape[2:]) != (H, W) or mask.shape[0] not in (1, B):
            raise ValueError(f"expected mask of shape ({B},1,{H},{W}) or (1,1,{H},{W}), got {tuple(mask.shape)}")
        mask = mask.to(rays.device).expand(B, 1, H, W)
    q = rays.detach().double()
    norm = q.norm(dim=1, keepdim=True)
    mask = mask & torch.isfinite(q).all(1, keepdim=True) & (norm > 1e-12)
    q = torch.where(mask, q / norm.clamp_min(1e-12), torch.zeros_like(q))
    return q, mask


def _check_pairs(pixels, rays):
    for name, x, c in (("pixels", pixels, 2), ("rays", rays, 3)):
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"expected {name} to be a torch.Tensor of shape (N,{c}), got {type(x).__name__}")
        if x.dim() != 2 or x.shape[1] != c:
            raise ValueError(f"expected {name} of shape (N,{c}), got {tuple(x.shape)}")
        if not x.is_floating_point():
            raise TypeError(f"expected {name} to be float32 or float64, got {x.dtype}")
    if pixels.shape[0] != rays.shape[0]:
        raise ValueError(f"expected as many pixels as rays, got {pixels.shape[0]} and {rays.shape[0]}")
    uv, q = pixels.detach().double().cpu(), rays.detach().double().cpu()
    keep = torch.isfinite(uv).all(1) & torch.isfinite(q).all(1) & (q.norm(dim=1) > 1e-12)
    uv, q = uv[keep], F.normalize(q[keep], dim=1)
    if uv.shape[0] < 12:
        raise ValueError(f"expected at least 12 finite (pixel, ray) pairs to calibrate, got {uv.shape[0]}")
    return uv, q


# ----------------------------------------------------------------------------------------------
# the model-specific pieces
# ----------------------------------------------------------------------------------------------
def _camera(model, x, height, width):
    """The nrs_lite camera of ``model`` with parameter vector ``x`` (P,), or None if x is illegal."""
    try:
        return _CLASSES[model](*x.unbind(), height=height, width=width)
    except ValueError:  # fx <= 0, xi < 0, ...
        return None


def _project(cam, q):
    """Model projection of unit rays q (N,3) -> uv (N,2), in-domain (N,) (image borders ignored)."""
    u, v, ok = cam._project(q[:, 0].view(1, 1, -1), q[:, 1].view(1, 1, -1), q[:, 2].view(1, 1, -1))
    return torch.stack([u.view(-1), v.view(-1)], 1), ok.view(-1)


def _lift(cam, uv):
    """The camera's unit rays (N,3) at pixels uv (N,2) and whether they exist (N,)."""
    x, y, z, ok = cam._lift(uv[:, 0].view(1, 1, -1), uv[:, 1].view(1, 1, -1))
    x, y, z, ok = torch.broadcast_tensors(x, y, z, ok)
    return F.normalize(torch.stack([x.reshape(-1), y.reshape(-1), z.reshape(-1)], 1), dim=1), ok.reshape(-1)


def _residuals(model, x, q, uv, height, width, objective):
    """Residuals and whether they are all defined.

    ``reprojection``: project(Q_i) - p_i (2N,) in px; ``angle``: lift(p_i) - Q_i (3N,), the chord
    between fitted and target unit rays (~ the angle in radians for small errors).
    """
    cam = _camera(model, x, height, width)
    if cam is None:
        return None, False
    if objective == "reprojection":
        proj, ok = _project(cam, q)
        r = (proj - uv).reshape(-1)
    else:
        rays, ok = _lift(cam, uv)
        r = (rays - q).reshape(-1)
    return r, bool(ok.all()) and bool(torch.isfinite(r.detach()).all())


def _jacobian(model, x, q, uv, height, width, objective):
    """d residuals / d x (M,P) with reverse mode only: the double-backward trick.

    ``g(w) = J^T w`` is linear in a dummy ``w``; differentiating it w.r.t. ``w`` along the unit
    vector e_p gives the column ``J e_p`` (P backward passes through one graph).
    """
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        r, _ = _residuals(model, x, q, uv, height, width, objective)
        w = torch.zeros_like(r, requires_grad=True)
        (g,) = torch.autograd.grad(r, x, w, create_graph=True)
        eye = torch.eye(x.numel(), dtype=x.dtype)
        cols = []
        for p in range(x.numel()):
            (c,) = torch.autograd.grad(g, w, eye[p], retain_graph=p < x.numel() - 1, allow_unused=True)
            cols.append(torch.zeros_like(r) if c is None else c)
    return torch.stack(cols, 1).detach()


def _levenberg_marquardt(model, x, q, uv, height, width, iters, objective):
    """Minimise 0.5 ||r(x)||^2 (Marquardt's diagonal scaling); steps leaving the domain are refused."""
    r, ok = _residuals(model, x, q, uv, height, width, objective)
    if not ok:
        what = "project every ray" if objective == "reprojection" else "lift every pixel"
        raise ValueError(f"{model}: expected start parameters that {what}, got {x.tolist()}; pass init=")
    cost, lam, it, converged = 0.5 * float(r @ r), 1e-3, 0, False
    for it in range(1, iters + 1):
        J = _jacobian(model, x, q, uv, height, width, objective)
        A, g = J.T @ J, J.T @ r
        scale = A.diagonal().clamp_min(1e-12)
        improved = False
        while lam < 1e12:
            step = torch.linalg.solve(A + lam * torch.diag(scale), -g)
            x_new = x + step
            r_new, ok = _residuals(model, x_new, q, uv, height, width, objective)
            if ok and 0.5 * float(r_new @ r_new) <= cost:
                improved = True
                break
            lam *= 4.0
        if not improved:
            converged = True  # no descent direction left at machine precision
            break
        new_cost = 0.5 * float(r_new @ r_new)
        small_step = float(step.abs().max()) <= 1e-12 * (1.0 + float(x.abs().max()))
        small_gain = cost - new_cost <= 1e-15 * (1.0 + cost)
        x, r, cost, lam = x_new, r_new, new_cost, max(lam / 3.0, 1e-12)
        if small_step or small_gain:
            converged = True
            break
    return x, {"iterations": it, "converged": converged}


def _local_pinhole(uv, q, radius=2.5, min_points=9):
    """(fx, fy, cx, cy) of the pinhole that matches the rays around the one closest to +z.

    Fits x/z = (u - cx) / fx and y/z = (v - cy) / fy by linear least squares over the pairs within
    ``radius`` px of the most axial ray (at least ``min_points`` nearest pairs).
    """
    front = q[:, 2] > 0
    if int(front.sum()) < min_points:
        raise ValueError(f"expected at least {min_points} rays in front of the camera (z > 0) to find its "
                         f"principal point, got {int(front.sum())}")
    uv, q = uv[front], q[front]
    centre = uv[q[:, 2].argmax()]
    dist = (uv - centre).norm(dim=1)
    near = dist <= radius
    if int(near.sum()) < min_points:
        near = dist <= dist.kthvalue(min_points).values
    m = q[near, :2] / q[near, 2:3]
    out = []
    for axis in (0, 1):
        a = torch.stack([uv[near, axis], torch.ones_like(m[:, axis])], 1)
        slope, offset = torch.linalg.lstsq(a, m[:, axis:axis + 1]).solution.view(-1).tolist()
        if not slope > 0:
            raise ValueError("rays: expected image coordinates to grow with the ray's x (right) and y (down) "
                             f"near the principal point (OpenCV frame), got slope {slope:.3g} on axis {'uv'[axis]}")
        out.append((1.0 / slope, -offset / slope))
    (fx, cx), (fy, cy) = out
    return fx, fy, cx, cy


def _theta(q):
    return torch.atan2(q[:, :2].norm(dim=1), q[:, 2])


def _init(model, uv, q):
    """Robust start parameters (P,) float64 for ``model`` from (pixel, ray) pairs."""
    fx, fy, cx, cy = _local_pinhole(uv, q)
    if model == "pinhole":
        return torch.tensor([fx, fy, cx, cy], dtype=torch.float64)
    if model == "kannala_brandt":
        # theta_d = theta (1 + k1 t^2 + ... + k4 t^8) is linear in k once fx, fy, cx, cy are fixed
        theta = _theta(q)
        theta_d = torch.sqrt(((uv[:, 0] - cx) / fx) ** 2 + ((uv[:, 1] - cy) / fy) ** 2)
        a = torch.stack([theta ** (2 * j + 3) for j in range(4)], 1)
        s = a.norm(dim=0).clamp_min(1e-12)  # column scaling: theta^9 is tiny near the centre
        k = torch.linalg.lstsq(a / s, (theta_d - theta)[:, None]).solution.view(-1) / s
        return torch.tensor([fx, fy, cx, cy, *k.tolist()], dtype=torch.float64)
    # unified: at the centre m = theta / (1 + xi), so the local focal is f / (1 + xi); search xi and
    # solve (u - cx) = fx * x_s / (z_s + xi), (v - cy) = fy * y_s / (z_s + xi) linearly for each
    best = None
    for xi in torch.linspace(0.0, 4.0, 81, dtype=torch.float64).tolist():
        denom = q[:, 2] + xi
        if not bool((denom > 1e-6).all()) or not bool((xi * q[:, 2] >= -1).all()):
            continue
        mx, my = q[:, 0] / denom, q[:, 1] / denom
        du, dv = uv[:, 0] - cx, uv[:, 1] - cy
        fxi = float((mx * du).sum() / (mx * mx).sum().clamp_min(1e-12))
        fyi = float((my * dv).sum() / (my * my).sum().clamp_min(1e-12))
        cost = float(((fxi * mx - du) ** 2 + (fyi * my - dv) ** 2).sum())
        if fxi > 0 and fyi > 0 and (best is None or cost < best[0]):
            best = (cost, fxi, fyi, xi)
    if best is None:
        raise ValueError("unified: expected rays within the sphere a unified model can see (z > -1/xi), "
                         f"got rays down to z = {float(q[:, 2].min()):.3f}")
    _, fxi, fyi, xi = best
    return torch.tensor([fxi, fyi, cx, cy, xi], dtype=torch.float64)


def _init_vector(model, init, item):
    """Parameters (P,) float64 from an init camera / dict (batch item ``item``)."""
    names = MODELS[model]
    if isinstance(init, cameras.Camera):
        if init.model != model:
            raise ValueError(f"expected init to be a {model} camera, got {init.model}")
        init = {n: getattr(init, n) for n in names}
    if not isinstance(init, dict) or any(n not in init for n in names):
        got = sorted(init) if isinstance(init, dict) else type(init).__name__
        raise ValueError(f"expected init to be a {model} camera or a dict with {list(names)}, got {got}")
    vals = []
    for n in names:
        v = torch.as_tensor(init[n], dtype=torch.float64).reshape(-1).cpu()
        vals.append(float(v[item if v.numel() > 1 else 0]))
    return torch.tensor(vals, dtype=torch.float64)


# ----------------------------------------------------------------------------------------------
# the fit and its report
# ----------------------------------------------------------------------------------------------
def _angles_deg(cam, uv, q):
    """Angle (deg) between the camera's rays at pixels uv (N,2) and the target rays q (N,3)."""
    p, _ = _lift(cam, uv)
    return torch.rad2deg(torch.atan2(torch.linalg.cross(p, q, dim=1).norm(dim=1), (p * q).sum(1)))


def _report(cam, uv, q, info):
    proj, ok = _project(cam, q)
    err = (proj - uv).norm(dim=1)[ok]
    ang = _angles_deg(cam, uv, q)
    return {
        "rms_px": float(err.square().mean().sqrt()) if err.numel() else math.nan,
        "p95_px": float(torch.quantile(err, 0.95)) if err.numel() else math.nan,
        "mean_deg": float(ang.mean()),
        "median_deg": float(ang.median()),
        "p95_deg": float(torch.quantile(ang, 0.95)),
        "coverage": float(ok.double().mean()),
        "n_pixels": int(q.shape[0]),
        **info,
        "params": cam.to_meta(),
    }


def fit_correspondences(model, pixels, rays, height, width, init=None, iters=100, objective="reprojection"):
    """Fit a parametric camera to (pixel, ray) pairs (Levenberg-Marquardt, float64).

    Args:
        model: "pinhole", "kannala_brandt" or "unified" (:data:`MODELS`).
        pixels: (N,2) pixel coordinates (u, v) = (column, row), pixel centres at integers.
        rays: (N,3) rays seen at those pixels (OpenCV frame, any length > 0; normalised here).
        height, width: the image size of the returned camera.
        init: None (robust initialisation, see the module docstring), a camera of the same model
            or a dict of its parameters.
        iters: maximum Levenberg-Marquardt iterations.
        objective: "reprojection" minimises ``||project(Q_i) - p_i||^2`` in px (the classical
            calibration error; for a pinhole only rays with z > 0 take part), "angle" minimises
            ``||lift(p_i) - Q_i||^2`` (chord ~ angle between unit rays: every pixel counts the same,
            which suits a model that cannot see all rays, e.g. a pinhole on a fisheye).
    Returns:
        (camera (B = 1, float64, CPU), report) - report: rms_px, p95_px (reprojection error of the
        rays the fitted model can see, paper eq. 3 / the cv2 projection), mean_deg, median_deg,
        p95_deg (angle between the fitted camera's rays and the given rays at every pixel),
        coverage (fraction of rays in the model's domain, e.g. in front of a pinhole), n_pixels,
        iterations, converged, objective, params (``camera.to_meta()``).
    """
    if model not in MODELS:
        raise ValueError(f"expected model one of {sorted(MODELS)}, got {model!r}")
    if objective not in ("reprojection", "angle"):
        raise ValueError(f"expected objective 'reprojection' or 'angle', got {objective!r}")
    if not is_int(iters) or iters < 1:
        raise ValueError(f"expected iters to be a positive int, got {iters!r}")
    uv, q = _check_pairs(pixels, rays)
    cameras._check_size(height, width)
    use = torch.ones(q.shape[0], dtype=torch.bool)
    if model == "pinhole" and objective == "reprojection":  # no pinhole pixel at or behind 90 deg
        use = q[:, 2] > 1e-6
    x = _init(model, uv[use], q[use]) if init is None else _init_vector(model, init, 0)
    if init is None and model == "kannala_brandt" and not _residuals(model, x, q, uv, height, width, objective)[1]:
        x[4:] = 0.0  # the linear k1..k4 fold back before the widest ray: start equidistant instead
    x, info = _levenberg_marquardt(model, x, q[use], uv[use], height, width, iters, objective)
    cam = _camera(model, x, height, width)
    return cam, _report(cam, uv, q, {**info, "objective": objective})


def _fit_field(model, rays, mask, init, iters, objective):
    q, mask = _check_field(rays, mask)
    B, _, H, W = q.shape
    grid = cameras.pixel_grid(H, W, torch.float64)[0].reshape(-1, 2)
    xs, reports = [], []
    for b in range(B):
        sel = mask[b, 0].reshape(-1).cpu()
        if int(sel.sum()) < 12:
            raise ValueError(f"mask: expected at least 12 valid rays in batch item {b}, got {int(sel.sum())}")
        qb = q[b].reshape(3, -1).T.cpu()[sel]
        start = None if init is None else dict(zip(MODELS[model], _init_vector(model, init, b).tolist()))
        cam, rep = fit_correspondences(model, grid[sel], qb, H, W, init=start, iters=iters, objective=objective)
        xs.append(torch.stack([getattr(cam, n)[0] for n in MODELS[model]]))
        reports.append(rep)
    x = torch.stack(xs, 1).to(device=rays.device, dtype=rays.dtype)  # (P,B)
    cam = _CLASSES[model](*x.unbind(0), height=H, width=W)
    if B == 1:
        return cam, reports[0]
    report = {k: [r[k] for r in reports] for k in reports[0] if k not in ("params", "objective")}
    report.update(objective=objective, params=cam.to_meta())
    return cam, report


_FIELD_DOC = """
    Args:
        rays: (1|B,3,H,W) ray field (OpenCV frame, e.g. a learned ray surface, paper eq. 7 with
            S = 0); each batch item is fitted on its own.
        mask: optional (1|B,1,H,W) bool of the pixels to use (e.g. the image circle).
        init: None (robust initialisation), a camera of the same model or a dict of its parameters.
        iters: maximum Levenberg-Marquardt iterations (each: one Jacobian, P backward passes).
        objective: "reprojection" (px, default) or "angle" (see :func:`fit_correspondences`).
    Returns:
        (camera with (B,) parameters in the dtype/device of ``rays``, report) - report (floats for
        B = 1, lists over the batch otherwise): rms_px, p95_px (reprojection error of each valid
        pixel's ray through the fitted model, px), mean_deg, median_deg, p95_deg (angle between the
        fitted camera's rays and the given rays, deg), coverage (fraction of the pixels whose ray the
        model can project), n_pixels, iterations, converged, objective, params (``camera.to_meta()``).
"""


def fit_pinhole(rays, mask=None, init=None, iters=100, objective="reprojection"):
    return _fit_field("pinhole", rays, mask, init, iters, objective)


def fit_kannala_brandt(rays, mask=None, init=None, iters=100, objective="reprojection"):
    return _fit_field("kannala_brandt", rays, mask, init, iters, objective)


def fit_unified(rays, mask=None, init=None, iters=100, objective="reprojection"):
    return _fit_field("unified", rays, mask, init, iters, objective)


fit_pinhole.__doc__ = """Fit a pinhole (fx, fy, cx, cy; paper eq. 2/3) to a ray field.

    Rays at or beyond 90 deg from the optical axis have no pinhole pixel: they lower
    ``report["coverage"]``, count with their (large) angle in the angular errors and, with the
    default objective, take no part in the fit (the fit then shrinks the focal length to pull the
    rays near 90 deg in; ``objective="angle"`` gives the pinhole closest in angle instead).
""" + _FIELD_DOC
fit_kannala_brandt.__doc__ = (
    "Fit a Kannala-Brandt fisheye (cv2.fisheye: fx, fy, cx, cy, k1..k4) to a ray field.\n" + _FIELD_DOC)
fit_unified.__doc__ = (
    "Fit a unified (Mei) camera (cv2.omnidir with D = 0: fx, fy, cx, cy, xi) to a ray field.\n" + _FIELD_DOC)


# ----------------------------------------------------------------------------------------------
# how central is a ray field?
# ----------------------------------------------------------------------------------------------
def central_fit(origins, directions, mask=None, depth=10.0):
    """The best single centre of a (possibly non-central) ray field, and what a central model loses.

    A pixel of a non-central camera sees the points P = S + D Q of its ray line (paper eq. 7 with
    origins S). The centre ``c`` closest to all lines in the least-squares sense minimises
    ``sum_i ||(I - Q_i Q_i^T)(c - S_i)||^2``, i.e. solves the 3x3 system
    ``sum (I - Q Q^T) c = sum (I - Q Q^T) S``. The best central ray surface through ``c`` that sees
    the same points at range ``depth`` has rays ``Q_c = normalize(S + depth Q - c)``; the angle
    between ``Q_c`` and ``Q`` is what a central model (any central ray surface) gets wrong. It
    shrinks like (distance of the line from c) / depth: non-centrality matters up close.

    Args:
        origins: (1|B,3,H,W) ray origins S (camera frame, metres).
        directions: (B,3,H,W) ray directions Q (normalised here).
        mask: optional (1|B,1,H,W) bool of the pixels to use.
        depth: range D along the rays (float, or a (1|B,1,H,W) range map, > 0).
    Returns:
        dict: ``center`` (B,3); ``distance`` (B,1,H,W) distance of each ray line from the centre;
        ``rms_distance`` (B,); ``rays`` (B,3,H,W) the central rays Q_c (from ``center``);
        ``angle_deg`` (B,1,H,W) angle between Q_c and Q (NaN outside the mask); and the floats
        (lists for B > 1) ``mean_deg``, ``median_deg``, ``p95_deg``, ``max_deg`` over the mask.
        Tensors are float64 on the input's device.
    """
    cameras.check_map(directions, "directions", 3)
    B, _, H, W = directions.shape
    cameras.check_map(origins, "origins", 3, batch=B, size=(H, W))
    d, mask = _check_field(directions, mask)
    o = origins.detach().double().to(d.device).expand(B, 3, H, W)
    mask = mask & torch.isfinite(o).all(1, keepdim=True)
    if isinstance(depth, torch.Tensor):
        cameras.check_map(depth, "depth", 1, batch=B, size=(H, W))
        rng = depth.detach().double().to(d.device).expand(B, 1, H, W)
    elif is_number(depth):
        rng = torch.full((B, 1, H, W), float(depth), dtype=torch.float64, device=d.device)
    else:
        raise TypeError(f"expected depth to be a float or a (B,1,H,W) range map, got {type(depth).__name__}")
    if not bool((rng[mask] > 0).all()):
        raise ValueError(f"expected depth > 0 on the masked pixels, got min {float(rng[mask].min()):.3g}")
    eye = torch.eye(3, dtype=torch.float64, device=d.device)
    centers, stats = [], []
    for b in range(B):
        sel = mask[b, 0]
        if int(sel.sum()) < 2:
            raise ValueError(f"mask: expected at least 2 rays in batch item {b}, got {int(sel.sum())}")
        qb, ob = d[b][:, sel].T, o[b][:, sel].T  # (N,3)
        proj = eye - qb[:, :, None] * qb[:, None, :]  # (N,3,3) projectors orthogonal to each ray
        A, rhs = proj.sum(0), (proj @ ob[:, :, None]).sum(0)
        ev = torch.linalg.eigvalsh(A)
        if float(ev[0]) <= 1e-9 * float(ev[-1]):
            raise ValueError(f"directions: expected rays that are not all parallel (the centre is undefined), "
                             f"got eigenvalues {ev.tolist()} in batch item {b}")
        centers.append(torch.linalg.solve(A, rhs).view(3))
    center = torch.stack(centers)  # (B,3)
    c = center.view(B, 3, 1, 1)
    off = c - o
    dist = (off - (off * d).sum(1, keepdim=True) * d).norm(dim=1, keepdim=True)
    qc = F.normalize(o + rng * d - c, dim=1)
    ang = torch.rad2deg(torch.atan2(torch.linalg.cross(qc, d, dim=1).norm(dim=1, keepdim=True),
                                    (qc * d).sum(1, keepdim=True)))
    ang = torch.where(mask, ang, torch.full_like(ang, math.nan))
    rms = torch.stack([dist[b][mask[b]].square().mean().sqrt() for b in range(B)])
    for b in range(B):
        a = ang[b][mask[b]]
        stats.append({"mean_deg": float(a.mean()), "median_deg": float(a.median()),
                      "p95_deg": float(torch.quantile(a, 0.95)), "max_deg": float(a.max())})
    out = {"center": center, "distance": torch.where(mask, dist, torch.full_like(dist, math.nan)),
           "rms_distance": rms, "rays": qc, "angle_deg": ang}
    for k in stats[0]:
        out[k] = stats[0][k] if B == 1 else [s[k] for s in stats]
    return out
