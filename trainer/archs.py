"""starnav's own networks (selected by --arch next to the torchvision classifiers).

``coord_resnet18`` / ``coord_resnet34`` / ``coord_resnet50``: a ResNet whose stem keeps sub-pixel
information.  The paper's stem (7x7 stride-2 convolution, then a stride-2 max-pool) reduces a star
of 2 px FWHM to less than a pixel of a quarter-resolution map before any layer has measured where
it sits.  This stem appends coordinate channels (CoordConv: x and y in [-1, 1] per camera and a
camera sign, so a filter knows *where* in the field it is), then a 3x3 stride-1 convolution at full
resolution, then one 3x3 stride-2 convolution, and no max-pool; the residual stages follow.

``stars_phase`` (trainer/starphase.py): ridge readouts of yaw- and shift-equivariant phase features
of the star lists, fitted in closed form; the seed rig only (its docstring says why it works).

``stars_pointnet``: a permutation-invariant network on detected star lists (trainer.stars):
each star's (u, v, log flux) plus Fourier features of (u, v) at 8 octaves (so a small MLP can
represent sharp functions of a centroid: a field shifted by 1e-3 of its width moves the highest
octave's phase by 0.8 rad), a per-camera embedding, a shared per-star MLP, then the masked mean
and max over each camera's stars, and an MLP head on both cameras' pooled features.  Mean pooling
of Fourier features is the star field's Fourier transform at those frequencies: a shift of the
whole field is a phase, which the head reads.
"""

from __future__ import annotations

import math
from typing import Callable

import torch
import torch.nn as nn
import torch.nn.functional as F

STAR_ARCHS = ("stars_pointnet", "stars_fourier", "stars_phase")
COORD_ARCHS = ("coord_resnet18", "coord_resnet34", "coord_resnet50")
OWN_ARCHS = STAR_ARCHS + COORD_ARCHS
NORMS = ("batch", "group")


def norm_layer(norm: str) -> Callable[[int], nn.Module]:
    """BatchNorm2d, or GroupNorm with 32 groups (8 where the width is not a multiple of 32)."""
    if norm == "group":
        return lambda c: nn.GroupNorm(32 if c % 32 == 0 else 8, c)
    return nn.BatchNorm2d


def coord_channels(x: torch.Tensor) -> torch.Tensor:
    """x, y in [-1, 1] per camera and the camera sign (+1 top, -1 bottom) for a (N, C, H, W) input.

    H == 2W is the paper's layout (top above bottom); otherwise one camera per image (6 channels).
    """
    n, _, h, w = x.shape
    stacked = h == 2 * w
    cam_h = h // 2 if stacked else h
    xs = (torch.arange(w, device=x.device, dtype=x.dtype) + 0.5) / w * 2 - 1
    ys = (torch.arange(cam_h, device=x.device, dtype=x.dtype) + 0.5) / cam_h * 2 - 1
    sign = torch.ones(h, device=x.device, dtype=x.dtype)
    if stacked:
        ys = torch.cat([ys, ys])
        sign[cam_h:] = -1
    grid = torch.stack([xs.expand(h, w), ys[:, None].expand(h, w), sign[:, None].expand(h, w)])
    return torch.cat([x, grid.expand(n, 3, h, w)], dim=1)


class CoordStem(nn.Module):
    """CoordConv, 3x3 stride 1 at full resolution (32 ch), 3x3 stride 2 (64 ch); no max-pool."""

    def __init__(self, channels: int, norm: str = "batch"):
        super().__init__()
        nl = norm_layer(norm)
        self.body = nn.Sequential(
            nn.Conv2d(channels + 3, 32, 3, 1, 1, bias=False), nl(32), nn.ReLU(inplace=True),
            nn.Conv2d(32, 64, 3, 2, 1, bias=False), nl(64), nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(coord_channels(x))


def coord_resnet(arch: str, channels: int, outputs: int, norm: str = "batch") -> nn.Module:
    """A torchvision ResNet (coord_resnetNN -> resnetNN) with :class:`CoordStem` and a pose head."""
    import torchvision

    model = torchvision.models.get_model(arch.removeprefix("coord_"), weights=None, norm_layer=norm_layer(norm))
    model.conv1 = CoordStem(channels, norm)
    model.bn1 = nn.Identity()
    model.relu = nn.Identity()  # the stem ends in its own ReLU
    model.maxpool = nn.Identity()
    model.fc = nn.Linear(model.fc.in_features, outputs)
    return model


class StarPointNet(nn.Module):
    """PointNet over detected stars: per-star MLP on Fourier features, masked mean + max per camera, MLP head."""

    def __init__(self, outputs: int, octaves: int = 8, width: int = 256, pooled: int = 512):
        super().__init__()
        self.register_buffer("freqs", math.pi * 2.0 ** torch.arange(octaves, dtype=torch.float32), persistent=False)
        d_in = 3 + 4 * octaves + 2
        self.point = nn.Sequential(
            nn.Linear(d_in, width), nn.ReLU(inplace=True),
            nn.Linear(width, width), nn.ReLU(inplace=True),
            nn.Linear(width, pooled),
        )
        self.head = nn.Sequential(
            nn.Linear(4 * pooled, 512), nn.ReLU(inplace=True),
            nn.Linear(512, 256), nn.ReLU(inplace=True),
            nn.Linear(256, outputs),
        )

    def encode(self, stars: torch.Tensor) -> torch.Tensor:
        """(N, 2, K, 4) star lists -> (N, 2, K, d_in) per-star features."""
        uv = stars[..., :2]
        ang = uv[..., None] * self.freqs  # (N, 2, K, 2, octaves)
        fourier = torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1).flatten(-2)
        cam = torch.zeros(stars.shape[:-1] + (2,), device=stars.device, dtype=stars.dtype)
        cam[:, 0, :, 0] = 1
        cam[:, 1, :, 1] = 1
        return torch.cat([uv, stars[..., 2:3], fourier, cam], dim=-1)

    def forward(self, stars: torch.Tensor) -> torch.Tensor:
        valid = stars[..., 3:4]  # (N, 2, K, 1)
        f = self.point(self.encode(stars))  # (N, 2, K, P)
        count = valid.sum(dim=2).clamp_min(1.0)
        mean = (f * valid).sum(dim=2) / count
        mx = f.masked_fill(valid == 0, float("-inf")).amax(dim=2)
        mx = torch.where(torch.isfinite(mx), mx, torch.zeros_like(mx))  # a camera with no stars
        return self.head(torch.cat([mean, mx], dim=-1).flatten(1))


class StarFourier(nn.Module):
    """Learned Fourier pooling of detected stars: the star field's Fourier transform at learned frequencies.

    Per camera c and learned 2-D frequency k_m (``frequencies`` of them, initialised N(0, scale)
    in units of the half-width), with a learned flux weight w_i = softplus(a_c log10 flux_i + b_c):
    F_cm = sum_i w_i exp(i k_m . (u_i, v_i)).  The head (LayerNorm, MLP) reads Re F, Im F and
    |F|^2.  Why it measures better than a PointNet: a shift s of the whole field multiplies each
    F_cm by exp(-i k_m . s), a phase linear in s; a rotation turns the power |F|^2 pattern;
    the head only has to read phases and power, not to resolve sub-pixel positions through ReLUs.
    """

    def __init__(self, outputs: int, frequencies: int = 256, scale: float = 8.0, hidden: int = 512):
        super().__init__()
        g = torch.Generator().manual_seed(0x5354)
        self.k = nn.Parameter(torch.randn(2, 2, frequencies, generator=g) * scale)
        self.wa = nn.Parameter(torch.zeros(2))
        self.wb = nn.Parameter(torch.zeros(2))
        d = 8 * frequencies
        self.head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, hidden), nn.ReLU(inplace=True),
                                  nn.Linear(hidden, 256), nn.ReLU(inplace=True), nn.Linear(256, outputs))

    def features(self, stars: torch.Tensor) -> torch.Tensor:
        """(N, 2, K, 4) star lists -> (N, 8 * frequencies) Fourier features."""
        valid = stars[..., 3]
        w = F.softplus(self.wa[None, :, None] * stars[..., 2] + self.wb[None, :, None]) * valid
        phase = torch.einsum("nckd,cdm->nckm", stars[..., :2], self.k)
        f = torch.cat([(w[..., None] * torch.cos(phase)).sum(2), (w[..., None] * torch.sin(phase)).sum(2)], -1) / 16.0
        return torch.cat([f, f * f], -1).flatten(1)

    def forward(self, stars: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(stars))


def build_own(arch: str, channels: int, outputs: int, norm: str = "batch") -> nn.Module:
    """One of :data:`OWN_ARCHS`."""
    if arch == "stars_pointnet":
        return StarPointNet(outputs)
    if arch == "stars_fourier":
        return StarFourier(outputs)
    if arch == "stars_phase":
        from trainer.starphase import StarPhase

        return StarPhase(outputs)
    return coord_resnet(arch, channels, outputs, norm)
