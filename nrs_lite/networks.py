"""Networks of the NRS pipeline (paper sec. 4.2 and appendix, table "Network architectures").

* :class:`DepthRayNet` -- one ResNet18 encoder (``torchvision.models.resnet18``) shared by two
  monodepth2-style decoders (Godard et al. 2019): a depth decoder (sigmoid -> inverse depth in
  ``[1/max_depth, 1/min_depth]``) and a ray-surface decoder (tanh -> the 3-channel residual
  ``Qr`` of ``Q = normalize(Q0 + lambda_r * Qr)``, sec. 4.3 "Residual Ray Surface Template").
* :class:`PoseNet` -- the conv stack of Zhou et al. 2017 with GroupNorm, 6-DoF output
  (translation + Euler angles) scaled by 0.01, one (target, context) pair at a time.
* :class:`IntrinsicsHead` -- learned pinhole intrinsics from the encoder bottleneck
  (Gordon et al. 2019 style) for the ``pinhole_learned`` camera mode.

Inputs are images (B,3,H,W) in [0,1] with H and W multiples of 32 (e.g. 64x96 or 96x128).
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision

__all__ = ["ResNetEncoder", "Decoder", "DepthRayNet", "PoseNet", "IntrinsicsHead", "intrinsics_from_logits",
           "dummy_intrinsics_logits", "check_image"]

# ImageNet-like normalisation used by monodepth2 for its ResNet encoder.
_MEAN, _STD = 0.45, 0.225


def check_image(image: torch.Tensor, name: str = "image", multiple: int = 32) -> None:
    """Raise one clear line unless ``image`` is a float (B,3,H,W) tensor with H, W % multiple == 0."""
    if not isinstance(image, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor (B,3,H,W), got {type(image).__name__}")
    if image.dim() != 4 or image.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (B,3,H,W), got {tuple(image.shape)}")
    if not image.is_floating_point():
        raise TypeError(f"{name}: expected a floating point tensor in [0,1], got {image.dtype}")
    h, w = image.shape[-2:]
    if h % multiple or w % multiple:
        raise ValueError(f"{name}: expected H and W multiples of {multiple}, got {h}x{w}")


class ResNetEncoder(nn.Module):
    """ResNet18 feature pyramid: channels (64, 64, 128, 256, 512) at strides (2, 4, 8, 16, 32).

    ``pretrained=True`` loads torchvision's ImageNet weights (needs them cached or a network);
    if they cannot be loaded a RuntimeError says so in one line. The default is random init.
    ``in_channels != 3`` replaces the first convolution (weights are then re-initialised).
    """

    channels = (64, 64, 128, 256, 512)

    def __init__(self, pretrained: bool = False, in_channels: int = 3):
        super().__init__()
        weights = None
        if pretrained:
            weights = torchvision.models.ResNet18_Weights.IMAGENET1K_V1
        try:
            net = torchvision.models.resnet18(weights=weights)
        except Exception as exc:  # no cache and no network, corrupted file, ...
            raise RuntimeError(
                f"pretrained=True: could not load torchvision ResNet18 ImageNet weights "
                f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
                f"use pretrained=False or place the weights in the torch hub cache"
            ) from None
        if in_channels != 3:
            net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu)
        self.pool = net.maxpool
        self.layers = nn.ModuleList([net.layer1, net.layer2, net.layer3, net.layer4])

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem((image - _MEAN) / _STD)
        feats = [x]
        x = self.pool(x)
        for layer in self.layers:
            x = layer(x)
            feats.append(x)
        return feats


class _ConvBlock(nn.Module):
    """3x3 convolution + ELU (monodepth2's ConvBlock; replicate padding instead of reflection so 1-pixel bottlenecks work)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, padding=1, padding_mode="replicate")
        self.act = nn.ELU(inplace=True)

    def forward(self, x):
        return self.act(self.conv(x))


class Decoder(nn.Module):
    """monodepth2 U-Net decoder: 5 upsampling stages with skip connections.

    Returns a list of ``num_scales`` raw (pre-activation) maps with ``out_channels`` channels,
    finest first: index s has resolution (H / 2**s, W / 2**s).
    """

    def __init__(self, enc_channels=ResNetEncoder.channels, out_channels: int = 1,
                 num_scales: int = 4, dec_channels=(16, 32, 64, 128, 256)):
        super().__init__()
        if not 1 <= num_scales <= 4:
            raise ValueError(f"num_scales: expected 1..4, got {num_scales}")
        self.num_scales = num_scales
        self.up0 = nn.ModuleList()
        self.up1 = nn.ModuleList()
        for i in range(4, -1, -1):
            cin = enc_channels[-1] if i == 4 else dec_channels[i + 1]
            self.up0.append(_ConvBlock(cin, dec_channels[i]))
            skip = enc_channels[i - 1] if i > 0 else 0
            self.up1.append(_ConvBlock(dec_channels[i] + skip, dec_channels[i]))
        self.heads = nn.ModuleList(
            nn.Conv2d(dec_channels[s], out_channels, 3, padding=1, padding_mode="replicate")
            for s in range(num_scales)
        )

    def forward(self, feats: list[torch.Tensor]) -> list[torch.Tensor]:
        x = feats[-1]
        outs: dict[int, torch.Tensor] = {}
        for k, i in enumerate(range(4, -1, -1)):
            x = self.up0[k](x)
            x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            if i > 0:
                x = torch.cat([x, feats[i - 1]], dim=1)
            x = self.up1[k](x)
            if i < self.num_scales:
                outs[i] = self.heads[i](x)
        return [outs[s] for s in range(self.num_scales)]


class IntrinsicsHead(nn.Module):
    """Learned pinhole intrinsics from the encoder bottleneck (Gordon et al. 2019 style).

    Global average pool -> 1x1 conv -> 4 numbers: ``fx = softplus(a) * W``, ``fy = softplus(b) * H``
    (pixels), ``cx = sigmoid(c) * (W-1)``, ``cy = sigmoid(d) * (H-1)``. Biases are initialised
    so that the head starts at the dummy calibration f = (W/2, H/2), c = image centre.
    Returns (B,4) = (fx, fy, cx, cy) in pixels (eq. 2/3 then use them).
    """

    def __init__(self, in_channels: int = 512):
        super().__init__()
        self.fc = nn.Conv2d(in_channels, 4, kernel_size=1)
        with torch.no_grad():
            self.fc.bias.copy_(dummy_intrinsics_logits())
        # A small random weight keeps the head image-dependent without moving its start point.
        nn.init.normal_(self.fc.weight, std=1e-4)

    def forward(self, bottleneck: torch.Tensor, height: int, width: int) -> torch.Tensor:
        return intrinsics_from_logits(self.fc(bottleneck.mean(dim=(2, 3), keepdim=True)).flatten(1), height, width)


def dummy_intrinsics_logits() -> torch.Tensor:
    """The 4 logits that :func:`intrinsics_from_logits` maps to f = (W/2, H/2), c = image centre."""
    inv_softplus_half = math.log(math.expm1(0.5))
    return torch.tensor([inv_softplus_half, inv_softplus_half, 0.0, 0.0])


def intrinsics_from_logits(x: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(B,4) logits -> (B,4) pinhole (fx, fy, cx, cy) in pixels: ``fx = softplus(a) W``, ``fy = softplus(b) H``,
    ``cx = sigmoid(c) (W-1)``, ``cy = sigmoid(d) (H-1)`` (:class:`IntrinsicsHead`; the one learned camera of
    ``model.intrinsics: global``)."""
    if x.dim() != 2 or x.shape[1] != 4:
        raise ValueError(f"intrinsics logits: expected (B,4), got {tuple(x.shape)}")
    fx = F.softplus(x[:, 0]) * width
    fy = F.softplus(x[:, 1]) * height
    cx = torch.sigmoid(x[:, 2]) * (width - 1)
    cy = torch.sigmoid(x[:, 3]) * (height - 1)
    return torch.stack([fx, fy, cx, cy], dim=1)


class DepthRayNet(nn.Module):
    """Depth + ray-surface network (appendix table, "Depth/Ray Surface Network (ResNet)").

    Args:
        min_depth, max_depth: range of the predicted depth; the depth decoder's sigmoid ``s``
            maps to inverse depth ``1/max + (1/min - 1/max) * s``.
        num_scales: number of multi-scale depth outputs (1..4, monodepth2 uses 4).
        ray_surface: build the ray-surface decoder (tanh residual ``Qr``, full resolution).
        intrinsics: build an :class:`IntrinsicsHead` (``pinhole_learned``).
        pretrained: ImageNet weights for the encoder (see :class:`ResNetEncoder`).
        init_depth: metres; the depth heads' biases are set so that the untrained network predicts
            about this depth (the logit of its sigmoid value). None = bias 0, the sigmoid's midpoint
            ``2 / (1/min + 1/max)`` (monodepth2: 0.2 m for 0.1-100 m, a factor 2 above ``min_depth``).

    ``forward(image)`` returns a dict:
        ``inv_depth``: list of (B,1,H/2**s,W/2**s), ``depth``: the same as depth (1/inv_depth),
        ``ray_residual``: (B,3,H,W) in [-1,1] or None, ``intrinsics``: (B,4) or None.
    The depth is whatever the camera model unprojects with: range along the ray for ray
    surfaces (eq. 7), z-depth for the pinhole model (eq. 2).
    """

    def __init__(self, min_depth: float = 0.1, max_depth: float = 100.0, num_scales: int = 4,
                 ray_surface: bool = True, intrinsics: bool = False, pretrained: bool = False,
                 init_depth: float | None = None):
        super().__init__()
        if not 0 < min_depth < max_depth:
            raise ValueError(f"depth range: expected 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
        self.min_depth, self.max_depth = float(min_depth), float(max_depth)
        self.encoder = ResNetEncoder(pretrained=pretrained)
        self.depth_decoder = Decoder(out_channels=1, num_scales=num_scales)
        if init_depth is not None:
            if not min_depth < init_depth < max_depth:
                raise ValueError(f"init_depth: expected a depth between min_depth {min_depth} and max_depth "
                                 f"{max_depth}, got {init_depth}")
            lo, hi = 1.0 / self.max_depth, 1.0 / self.min_depth
            s = (1.0 / init_depth - lo) / (hi - lo)
            for head in self.depth_decoder.heads:
                nn.init.constant_(head.bias, math.log(s / (1.0 - s)))
        self.ray_decoder = Decoder(out_channels=3, num_scales=1) if ray_surface else None
        if self.ray_decoder is not None:
            # zero-initialised head: Qr = 0 at the start, so Q = Q0 whatever lambda_r is; the
            # head's weights get gradients from the first step on (lambda_r > 0).
            nn.init.zeros_(self.ray_decoder.heads[0].weight)
            nn.init.zeros_(self.ray_decoder.heads[0].bias)
        self.intrinsics_head = IntrinsicsHead(ResNetEncoder.channels[-1]) if intrinsics else None

    def sigmoid_to_inv_depth(self, s: torch.Tensor) -> torch.Tensor:
        """Scale a sigmoid output to inverse depth in [1/max_depth, 1/min_depth]."""
        lo, hi = 1.0 / self.max_depth, 1.0 / self.min_depth
        return lo + (hi - lo) * s

    def forward(self, image: torch.Tensor) -> dict:
        check_image(image)
        feats = self.encoder(image)
        inv = [self.sigmoid_to_inv_depth(torch.sigmoid(x)) for x in self.depth_decoder(feats)]
        out = {"inv_depth": inv, "depth": [1.0 / d for d in inv], "ray_residual": None, "intrinsics": None}
        if self.ray_decoder is not None:
            out["ray_residual"] = torch.tanh(self.ray_decoder(feats)[0])
        if self.intrinsics_head is not None:
            out["intrinsics"] = self.intrinsics_head(feats[-1], image.shape[-2], image.shape[-1])
        return out


class PoseNet(nn.Module):
    """Pose network of Zhou et al. 2017 (appendix table "Pose Network"), GroupNorm variant.

    Input: target and one context image (B,3,H,W) each, concatenated to 6 channels; 7 stride-2
    Conv -> GroupNorm -> ReLU blocks (16, 32, 64, 128, 256, 256, 256 channels; kernels 7, 5,
    3, ...), a 1x1 conv to 6 channels and a global average, scaled by 0.01 as in the original.
    Output (B,6) = (tx, ty, tz, rx, ry, rz): translation and Euler angles (radians) of the
    transform ``T_ctx_from_tgt`` (target-frame points into the context frame, eq. 1).

    ``zero_init=True`` starts the output conv at zero (weights and bias): the untrained network
    predicts no motion, as a spatial transformer's localisation net starts at the identity, so the
    translation's direction comes from the loss's first gradients instead of the random initial
    output (which can point backwards, docs/learning_the_ray_surface.md).

    ``rotation_scale`` (default: ``scale``) scales the three angles on their own. With Adam each weight
    moves by about the learning rate a step whatever the size of its gradient, so an output's scale also
    sets how fast that part of the pose can change. The angles' output weights start divided by
    ``rotation_scale / scale``, so the untrained network predicts the same turn as at the shared scale
    (a random initial turn x10 larger is one that depth at infinity explains: the first version
    collapsed depth). Experimental:
    at x10 the decoder row's rays come closer to the fisheye (22-25 against 26-35 degrees) and the
    turn learned on the training drive is not carried to a held-out one (docs, "The rotation's
    output scale").
    """

    def __init__(self, scale: float = 0.01, zero_init: bool = False, rotation_scale: float | None = None):
        super().__init__()
        planes = (16, 32, 64, 128, 256, 256, 256)
        kernels = (7, 5, 3, 3, 3, 3, 3)
        layers, cin = [], 6
        for cout, k in zip(planes, kernels):
            layers += [nn.Conv2d(cin, cout, k, stride=2, padding=k // 2),
                       nn.GroupNorm(min(16, cout // 4), cout), nn.ReLU(inplace=True)]
            cin = cout
        self.convs = nn.Sequential(*layers)
        self.pred = nn.Conv2d(cin, 6, kernel_size=1)
        self.scale = scale
        self.rotation_scale = scale if rotation_scale is None else rotation_scale
        with torch.no_grad():
            if zero_init:
                nn.init.zeros_(self.pred.weight)
                nn.init.zeros_(self.pred.bias)
            else:  # the same initial angles as at the shared scale: only how fast they learn changes
                self.pred.weight[3:] *= scale / self.rotation_scale
                self.pred.bias[3:] *= scale / self.rotation_scale

    def forward(self, target: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        check_image(target, "target", multiple=1)
        check_image(context, "context", multiple=1)
        if target.shape != context.shape:
            raise ValueError(f"PoseNet: target and context must have the same shape, got "
                             f"{tuple(target.shape)} and {tuple(context.shape)}")
        x = torch.cat([target, context], dim=1) - _MEAN
        out = self.pred(self.convs(x)).mean(dim=(2, 3))
        return torch.cat([self.scale * out[:, :3], self.rotation_scale * out[:, 3:]], dim=1)
