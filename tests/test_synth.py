"""Synthetic world: exact ranges, determinism, and ground truth consistent for every zoo camera."""

import math

import pytest
import torch
import torch.nn.functional as F

from nrs_lite import cameras, synth, warp, zoo


def _one_primitive_scene(boxes=(), cylinders=(), ellipsoids=(), ground_y=1.5):
    """A scene with only the given primitives (and the ground), one plain material."""
    def t(x, n):
        return torch.tensor(list(x), dtype=torch.float32).reshape(-1, n)
    nb, nc = len(boxes), len(cylinders)
    return synth.Scene(
        seed=0, length=1000.0, ground_y=ground_y, lane_x=0.0,
        boxes=t(boxes, 6), box_mat=torch.zeros(nb, dtype=torch.long),
        cylinders=t(cylinders, 5), cyl_mat=torch.zeros(nc, dtype=torch.long),
        ellipsoids=t(ellipsoids, 6), ell_mat=torch.zeros(len(ellipsoids), dtype=torch.long),
        mat_kind=torch.tensor([synth.SIDEWALK]), mat_color=torch.tensor([[0.5, 0.5, 0.5]]),
        mat_param=torch.tensor([[0.5, 0, 0, 0]]), mat_seed=torch.tensor([1]),
        box_small=torch.zeros(nb, dtype=torch.bool), cyl_small=torch.zeros(nc, dtype=torch.bool),
    )


def _random_rays(n, generator, down=None):
    q = torch.randn(1, 3, 1, n, generator=generator, dtype=torch.float64)
    if down is not None:
        q[:, 1] = q[:, 1].abs() + down
    return F.normalize(q, dim=1)


def _pose(x=0.0, y=0.0, z=0.0, yaw_deg=0.0):
    T = torch.eye(4, dtype=torch.float64)[None]
    T[0, :3, :3] = synth._rotation(torch.tensor([math.radians(yaw_deg)], dtype=torch.float64),
                                   torch.zeros(1, dtype=torch.float64), torch.zeros(1, dtype=torch.float64))
    T[0, :3, 3] = torch.tensor([x, y, z], dtype=torch.float64)
    return T


def test_range_to_a_plane_along_known_rays_is_exact():
    g = torch.Generator().manual_seed(1)
    scene = _one_primitive_scene(ground_y=1.5)
    q = _random_rays(500, g, down=0.3)  # all rays point down: they hit the ground plane
    T = _pose(0.3, -0.2, 5.0, yaw_deg=17.0)
    out = synth.render(scene, q, T, supersample=1, max_range=1e4)
    d_world = (T[0, :3, :3] @ q[0, :, 0]).T  # (N,3)
    expected = (1.5 - (-0.2)) / d_world[:, 1]  # plane y = 1.5, camera at y = -0.2
    assert out["valid"].all()
    torch.testing.assert_close(out["range"][0, 0, 0], expected, rtol=1e-12, atol=1e-9)
    torch.testing.assert_close(out["z_depth"][0, 0, 0], expected * q[0, 2, 0], rtol=1e-12, atol=1e-9)
    # normals: the ground's up vector (0,-1,0) seen from the camera frame
    up_cam = T[0, :3, :3].T @ torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    torch.testing.assert_close(out["normals"][0, :, 0].T, up_cam.expand(500, 3))


def test_range_to_box_sphere_and_cylinder_is_exact():
    # a wall x = 4 (box), a sphere centred at (0,0,10) r=1, a pole at (-3, z=0) r=0.5
    scene = _one_primitive_scene(boxes=[(4.0, -10.0, -50.0, 6.0, 1.0, 50.0)],
                                 ellipsoids=[(0.0, 0.0, 10.0, 1.0, 1.0, 1.0)],
                                 cylinders=[(-3.0, 0.0, 0.5, -5.0, 1.0)])
    g = torch.Generator().manual_seed(2)
    q = F.normalize(torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.1, 0.3], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0],
                                  [-1.0, -0.2, 0.05]], dtype=torch.float64), dim=1)
    q = torch.cat([q, _random_rays(3, g)[0, :, 0].T * 0 + q[:1]])  # repeat to check batching
    rays = q.T.reshape(1, 3, 1, -1)
    out = synth.render(scene, rays, _pose(), supersample=1, max_range=1e4)
    r = out["range"][0, 0, 0]
    torch.testing.assert_close(r[0], torch.tensor(4.0, dtype=torch.float64))
    torch.testing.assert_close(r[1], 4.0 / q[1, 0])
    torch.testing.assert_close(r[2], torch.tensor(9.0, dtype=torch.float64))  # sphere front at z = 9
    torch.testing.assert_close(r[3], torch.tensor(2.5, dtype=torch.float64))  # pole surface at x = -2.5
    # slanted ray to the pole: solve |(t d)_xz - c|^2 = r^2 by hand
    dx, dz = q[4, 0], q[4, 2]
    a, b, c = dx * dx + dz * dz, -2 * (-3.0 * dx), 9.0 - 0.25
    t = (-b - torch.sqrt(b * b - 4 * a * c)) / (2 * a)
    torch.testing.assert_close(r[4], t)
    assert out["normals"][0, :, 0, 0].tolist() == [-1.0, 0.0, 0.0]  # wall faces the camera


def test_same_seed_gives_bitwise_identical_frames_and_batches_match():
    cam = zoo.make_camera("pinhole", 24, 32)
    a, b = synth.urban_canyon(3), synth.urban_canyon(3)
    for name in ("boxes", "cylinders", "ellipsoids", "mat_color", "mat_param"):
        assert torch.equal(getattr(a, name), getattr(b, name))
    T = synth.drive(a, 6)
    assert torch.equal(T, synth.drive(b, 6))
    r1 = synth.render(a, cam.rays(), T[[2, 5]])
    r2 = synth.render(b, cam.rays(), T[[2, 5]])
    for k in r1:
        assert torch.equal(r1[k], r2[k]), k
    alone = synth.render(a, cam.rays(), T[5:6])
    assert torch.equal(alone["image"][0], r1["image"][1])  # a frame renders the same alone
    other = synth.render(synth.urban_canyon(4), cam.rays(), T[[2, 5]])
    assert not torch.equal(other["image"], r1["image"])


def test_drive_is_smooth_and_realistic():
    scene = synth.urban_canyon(0)
    T = synth.drive(scene, 300, fps=10.0)
    R = T[:, :3, :3]
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(300, 3, 3))
    step = (T[1:, :3, 3] - T[:-1, :3, 3]).norm(dim=1) * 10.0  # m/s
    assert 5.0 < step.min() and step.max() < 10.0
    assert (step[1:] - step[:-1]).abs().max() < 0.2  # no jerks (< 2 m/s^2)
    fwd = R[:, :, 2]
    heading = torch.rad2deg(torch.atan2(fwd[:, 0], fwd[:, 2]))
    assert 0.3 < heading.abs().max() < 8.0  # small turns
    with pytest.raises(ValueError, match="fits the"):
        synth.drive(scene, 10_000)


def test_looking_camera_adds_rotation_but_keeps_the_path():
    scene = synth.urban_canyon(0)
    straight = synth.drive(scene, 100, fps=10.0)
    looking = synth.drive(scene, 100, fps=10.0, pan_deg=8.0, nod_deg=3.0)
    torch.testing.assert_close(looking[:, :3, 3], straight[:, :3, 3])  # same positions, other gaze

    def per_frame_rotation_deg(T):
        R = T[1:, :3, :3].transpose(1, 2) @ T[:-1, :3, :3]
        cos = ((R.diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2).clamp(-1, 1)
        return torch.rad2deg(torch.acos(cos))

    calm, busy = per_frame_rotation_deg(straight), per_frame_rotation_deg(looking)
    assert calm.mean() < 0.6 and busy.mean() > 2 * calm.mean() and busy.max() < 3.0
    fwd = looking[:, :3, 2]
    pitch = torch.rad2deg(torch.asin(-fwd[:, 1].clamp(-1, 1)))
    assert 2.0 < pitch.abs().max() < 4.0  # nods by about nod_deg


def test_look_phase_shifts_the_look_around_and_keeps_the_path():
    # half a period later the pan and the nod are mirrored: yaw and pitch about the straight drive's
    # are negated, so the two drives pass the same places turning the other way
    scene = synth.urban_canyon(0)
    straight = synth.drive(scene, 60, fps=10.0)
    a = synth.drive(scene, 60, fps=10.0, pan_deg=8.0, nod_deg=3.0)
    b = synth.drive(scene, 60, fps=10.0, pan_deg=8.0, nod_deg=3.0, look_phase_deg=180.0)
    torch.testing.assert_close(b[:, :3, 3], a[:, :3, 3])

    def yaw_pitch(T):
        fwd = T[:, :3, 2]
        return torch.atan2(fwd[:, 0], fwd[:, 2]), torch.asin(-fwd[:, 1].clamp(-1, 1))

    (y0, p0), (ya, pa), (yb, pb) = yaw_pitch(straight), yaw_pitch(a), yaw_pitch(b)
    torch.testing.assert_close(yb - y0, -(ya - y0), atol=2e-3, rtol=0)  # roll couples the angles slightly
    torch.testing.assert_close(pb - p0, -(pa - p0), atol=2e-3, rtol=0)
    assert (ya - y0).abs().max() > math.radians(7.0)


def test_images_are_textured_and_supersampling_antialiases():
    scene = synth.urban_canyon(0)
    cam = zoo.make_camera("pinhole", 48, 64)
    T = synth.drive(scene, 3)
    one = synth.render(scene, cam.rays(), T[:1], supersample=1)
    four = synth.render(scene, cam.rays(), T[:1], supersample=3)
    img = one["image"]
    assert 0 <= img.min() and img.max() <= 1
    assert img.std() > 0.1 and one["valid"].float().mean() > 0.5
    # ground truth comes from the centre ray: identical with or without supersampling
    assert torch.equal(one["range"], four["range"])
    # anti-aliasing: the supersampled image is smoother (less high-frequency energy)
    def hf(x):
        return (x[..., 1:] - x[..., :-1]).abs().mean()
    assert hf(four["image"]) < hf(img)


def _warp_errors(name, size=(64, 96), k=2):
    """Median colour error of frame t+k warped into frame t with the true range, pose and
    projection, and with two wrong geometries (no motion; range x 0.7), on the pixels that the
    true geometry says are visible and not occluded in both frames. The water's haze is left out
    (it changes colours with range, i.e. between frames, by design)."""
    scene = synth.urban_canyon(0)
    cam = zoo.make_camera(name, *size)
    rig = synth.drive(scene, 30)
    out = zoo.capture(scene, cam, rig[[20, 20 + k]], supersample=2, medium=False)
    H, W = size
    T = out["cam_to_world"]
    true_pose = (torch.linalg.inv(T[1]) @ T[0]).float()

    def warp_with(T_c_t, depth_scale=1.0):
        P = cam.unproject(out["range"][:1] * depth_scale)  # eq. 7, target camera frame
        Pc = (T_c_t[:3, :3] @ P.reshape(3, -1) + T_c_t[:3, 3:]).reshape(1, 3, H, W)
        uv, ok = cam.project(Pc)
        synth_img, mask = warp.warp(out["image"][1:2], uv, ok)  # eq. 1
        return Pc, uv, synth_img, mask[0, 0]

    Pc, uv, synth_img, mask = warp_with(true_pose)
    # occlusion test: the context's own range at the nearest pixel must agree with the point
    ui = uv[0, ..., 0].round().long().clamp(0, W - 1)
    vi = uv[0, ..., 1].round().long().clamp(0, H - 1)
    expected = (Pc[0] - cam.origins()[0][:, vi, ui]).norm(dim=0)
    seen = out["range"][1, 0][vi, ui]
    visible = mask & out["valid"][0, 0] & out["valid"][1, 0][vi, ui]
    visible &= (seen - expected).abs() < 0.05 * expected + 0.1

    def err(img):
        return (img[0] - out["image"][0]).abs().mean(0)[visible].median().item()

    wrong = [err(warp_with(torch.eye(4))[2]), err(warp_with(true_pose, 0.7)[2])]
    return err(synth_img), wrong, visible.float().mean().item()


@pytest.mark.parametrize("name", zoo.CAMERAS)
def test_ground_truth_is_consistent_for_every_zoo_camera(name):
    """Warp frame t+1 into frame t with the true range, pose and projection: colours match."""
    err, wrong, frac = _warp_errors(name)
    assert frac > 0.15, frac
    assert err < 0.03, (err, wrong)
    assert err < 0.6 * min(wrong), (err, wrong)


def _closest_point_residual(origins, rays):
    """Least-squares point closest to all lines o + t q; returns the RMS line distance (m)."""
    o = origins.reshape(3, -1).T.double()
    q = F.normalize(rays.reshape(3, -1).T.double(), dim=1)
    proj = torch.eye(3, dtype=torch.float64) - q[:, :, None] * q[:, None, :]  # (N,3,3)
    x = torch.linalg.solve(proj.sum(0), (proj @ o[:, :, None]).sum(0))[:, 0]
    d = (proj @ (x - o)[:, :, None])[:, :, 0].norm(dim=1)
    return d.pow(2).mean().sqrt().item()


def test_underwater_camera_is_truly_non_central_and_obeys_snell():
    uw = zoo.make_camera("underwater", 24, 32)
    ph = zoo.make_camera("pinhole", 24, 32)
    res_uw = _closest_point_residual(uw.origins(), uw.rays())
    res_ph = _closest_point_residual(ph.origins(), ph.rays())
    assert res_ph < 1e-6 and res_uw > 3e-3, (res_ph, res_uw)  # metres
    # flat port with parallel faces: n_air sin(angle in air) = n_water sin(angle in water)
    air = uw.base.rays()
    s_air = air[:, :2].norm(dim=1)
    s_water = uw.rays()[:, :2].norm(dim=1)
    torch.testing.assert_close(1.0 * s_air, 1.333 * s_water, atol=1e-5, rtol=1e-5)
    # every ray starts on the outer port surface z = 0.112 m
    torch.testing.assert_close(uw.origins()[:, 2], torch.full((1, 24, 32), 0.112), atol=1e-6, rtol=0)


@pytest.mark.parametrize("name", zoo.CAMERAS)
def test_zoo_projection_inverts_unprojection(name):
    cam = zoo.make_camera(name, 24, 32)
    g = torch.Generator().manual_seed(5)
    depth = 1.0 + 30.0 * torch.rand(1, 1, 24, 32, generator=g)
    uv, ok = cam.project(cam.unproject(depth))
    m = cam.valid_mask()[:, 0]
    assert ok[m].all()
    err = (uv - cameras.pixel_grid(24, 32))[m].norm(dim=-1)
    assert err.max() < 0.02, err.max()
    if cam.model is not None:  # points outside the model's field of view do not project
        behind = {"pinhole": (0.0, 0.0, -1.0), "fisheye": (0.0, 0.0, -1.0), "catadioptric": (0.0, 0.0, 1.0)}[name]
        _, ok = cam.project(torch.tensor(behind).view(1, 3, 1, 1))
        assert not ok.any()


def test_zoo_fields_of_view_and_masks():
    fish = zoo.make_camera("fisheye", 48, 64)
    q, m = fish.rays(), fish.valid_mask()[0, 0]
    assert (q[0, 2][m] < 0).any()  # beyond 180 deg: rays looking backwards
    assert not m[0, 0] and m[24, 32]  # image circle: corners invalid
    cata = zoo.make_camera("catadioptric", 48, 64)
    m = cata.valid_mask()[0, 0]
    assert not m[24, 32] and not m[0, 0]  # centre (the car) and outside the mirror masked
    # the ring sees the street all around: every azimuth of the world's horizontal plane
    R = cata.mount[:3, :3].float()
    world = torch.einsum("ij,jhw->ihw", R, cata.rays()[0])[:, m]
    az = torch.atan2(world[0], world[2])
    hist = torch.histc(az, bins=12, min=-math.pi, max=math.pi)
    assert (hist > 0).all()
    elev = torch.rad2deg(torch.asin(-world[1]))
    assert elev.min() < -30 and elev.max() > 10  # from below to above the horizon
    dash = zoo.make_camera("dashcam", 24, 32)
    ang = torch.rad2deg(torch.acos((dash.rays() * dash.base.rays()).sum(1).clamp(max=1)))
    assert 0.5 < ang.max() < 4.0  # the windshield bends rays by a few degrees


def test_errors_are_one_line():
    scene = synth.urban_canyon(0)
    with pytest.raises(ValueError, match=r"expected rays of shape \(B,3,H,W\)"):
        synth.render(scene, torch.zeros(1, 2, 4, 4), torch.eye(4)[None])
    with pytest.raises(ValueError, match=r"expected cam_to_world of shape \(B,4,4\)"):
        synth.render(scene, torch.zeros(1, 3, 4, 4), torch.eye(4))
    with pytest.raises(ValueError, match="expected camera name"):
        zoo.make_camera("lidar", 24, 32)
    with pytest.raises(TypeError, match="expected seed"):
        synth.urban_canyon("0")


def test_tile_culling_is_conservative():
    """Per-tile cone culling only skips primitives no ray can reach: identical renders."""
    scene = synth.urban_canyon(0)
    T = synth.drive(scene, 40)[35:36]
    for name in ("catadioptric", "underwater"):
        cam = zoo.make_camera(name, 32, 40)
        o = None if cam.central else cam.origins()
        a = synth.render(scene, cam.rays(), T, origins=o, tile=8)
        b = synth.render(scene, cam.rays(), T, origins=o, tile=10_000)  # one tile: no culling
        for k in a:
            assert torch.equal(a[k], b[k]), (name, k)
