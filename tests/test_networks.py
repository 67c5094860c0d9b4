"""DepthRayNet, PoseNet and IntrinsicsHead: shapes, output ranges, gradients, clear errors."""

import math

import pytest
import torch

from nrs_lite import networks
from nrs_lite.networks import DepthRayNet, IntrinsicsHead, PoseNet, intrinsics_from_logits


@pytest.mark.parametrize("num_scales", [1, 4])
def test_depth_ray_net_shapes_and_ranges(num_scales):
    net = DepthRayNet(min_depth=0.5, max_depth=40.0, num_scales=num_scales, intrinsics=True)
    x = torch.rand(2, 3, 32, 64)
    out = net(x)
    assert len(out["depth"]) == num_scales == len(out["inv_depth"])
    for s, (d, inv) in enumerate(zip(out["depth"], out["inv_depth"])):
        assert d.shape == (2, 1, 32 // 2**s, 64 // 2**s)
        assert torch.allclose(d * inv, torch.ones_like(d))
        assert d.min() >= 0.5 - 1e-5 and d.max() <= 40.0 + 1e-3
    r = out["ray_residual"]
    assert r.shape == (2, 3, 32, 64) and r.abs().max() <= 1.0
    assert out["intrinsics"].shape == (2, 4)


def test_inverse_depth_scaling_hits_both_ends():
    net = DepthRayNet(min_depth=0.1, max_depth=100.0, num_scales=1, ray_surface=False)
    s = torch.tensor([0.0, 1.0])
    inv = net.sigmoid_to_inv_depth(s)
    assert torch.allclose(inv, torch.tensor([1 / 100.0, 1 / 0.1]))


def test_every_parameter_gets_a_gradient():
    net = DepthRayNet(num_scales=2, intrinsics=True)
    out = net(torch.rand(2, 3, 32, 32))
    loss = sum(d.mean() for d in out["inv_depth"]) + out["ray_residual"].mean() + out["intrinsics"].mean()
    loss.backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing[:5]


def test_no_ray_decoder_when_not_asked():
    net = DepthRayNet(num_scales=1, ray_surface=False)
    assert net.ray_decoder is None and net(torch.rand(2, 3, 32, 32))["ray_residual"] is None


def test_intrinsics_head_starts_at_dummy_calibration():
    head = IntrinsicsHead(512)
    k = head(torch.randn(3, 512, 2, 3), height=64, width=96)
    assert torch.allclose(k[:, 0], torch.full((3,), 48.0), atol=0.5)
    assert torch.allclose(k[:, 1], torch.full((3,), 32.0), atol=0.5)
    assert torch.allclose(k[:, 2], torch.full((3,), 47.5), atol=0.5)
    assert torch.allclose(k[:, 3], torch.full((3,), 31.5), atol=0.5)
    # the mapping by hand: softplus(0) = log 2, sigmoid(0) = 1/2
    zero = intrinsics_from_logits(torch.zeros(1, 4), height=64, width=96)[0]
    assert torch.allclose(zero, torch.tensor([96 * math.log(2), 64 * math.log(2), 47.5, 31.5]))
    with pytest.raises(ValueError, match=r"expected \(B,4\), got \(2, 3\)"):
        intrinsics_from_logits(torch.zeros(2, 3), height=64, width=96)


def test_pose_net_output_is_small_six_dof():
    net = PoseNet()
    t, c = torch.rand(2, 3, 32, 64), torch.rand(2, 3, 32, 64)
    v = net(t, c)
    assert v.shape == (2, 6)
    assert v.abs().max() < 0.1  # 0.01 scaling of the original keeps initial motion small
    v.sum().backward()
    assert all(p.grad is not None for p in net.parameters())


def test_pose_net_depends_on_order_of_inputs():
    net = PoseNet()
    t, c = torch.rand(1, 3, 32, 64), torch.rand(1, 3, 32, 64)
    assert not torch.allclose(net(t, c), net(c, t))


@pytest.mark.parametrize("bad, err", [(torch.rand(1, 3, 30, 64), ValueError),
                                      (torch.rand(3, 30, 64), ValueError),
                                      (torch.randint(0, 255, (1, 3, 32, 32)), TypeError)])
def test_bad_images_are_rejected_in_one_line(bad, err):
    with pytest.raises(err) as info:
        DepthRayNet(num_scales=1)(bad)
    assert "\n" not in str(info.value) and "expected" in str(info.value)


def test_pose_net_rejects_mismatched_pair():
    with pytest.raises(ValueError, match="same shape"):
        PoseNet()(torch.rand(1, 3, 32, 64), torch.rand(1, 3, 64, 64))


def test_pretrained_without_weights_is_one_clear_line(monkeypatch):
    def no_network(*args, **kwargs):
        raise OSError("could not reach download.pytorch.org\nsecond line")

    monkeypatch.setattr(networks.torchvision.models, "resnet18", no_network)
    with pytest.raises(RuntimeError) as info:
        DepthRayNet(pretrained=True)
    msg = str(info.value)
    assert "\n" not in msg and "pretrained" in msg and "ImageNet" in msg
