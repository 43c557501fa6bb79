"""Image pairs to network input tensors: decode, downsample keeping point sources, stack.

Pixels are the stored values scaled to [0, 1] (PNG: sRGB-encoded, as the seed fed
them; EXR: linear).  Downsampling by an integer factor k uses ``sum`` (area sum:
k x k blocks added, so a star's total signal is kept) or ``max`` (max pool: its
peak is kept); plain bilinear resampling would drop sub-pixel stars between taps.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Sequence

import torch
import torch.nn.functional as F

from trainer.errors import TrainerError

MIN_IMAGE_SIZE = 32


def read_image(path: Path, kind: str = "png") -> torch.Tensor:
    """(3, H, W) float32 in [0, 1] (EXR: linear values as stored)."""
    if kind == "exr":
        from starnav.io.imaging import read_exr

        return torch.from_numpy(read_exr(path)).permute(2, 0, 1).contiguous().float()
    from torchvision.io import ImageReadMode, decode_png

    data = torch.frombuffer(bytearray(Path(path).read_bytes()), dtype=torch.uint8)
    with warnings.catch_warnings():  # torchvision 0.29 warns on every call that decoders move to torchcodec
        warnings.simplefilter("ignore", DeprecationWarning)
        img = decode_png(data, mode=ImageReadMode.RGB)
    top = 65535.0 if img.dtype == torch.uint16 else 255.0
    return img.to(torch.float32) / top


def downsample_factor(resolution: int, image_size: int | None) -> int:
    """Integer pooling factor from the dataset resolution to --image-size (TrainerError if impossible)."""
    size = resolution if image_size is None else int(image_size)
    if size < MIN_IMAGE_SIZE:
        raise TrainerError(f"--image-size: {size} px per camera is below the {MIN_IMAGE_SIZE} px a ResNet needs")
    if size > resolution or resolution % size:
        raise TrainerError(f"--image-size: {size} px must divide the dataset's {resolution} px resolution")
    return resolution // size


def downsample(img: torch.Tensor, factor: int, method: str = "sum") -> torch.Tensor:
    """Pool (C, H, W) or (N, C, H, W) by an integer factor with area sum or max."""
    if factor == 1:
        return img
    if method == "sum":
        return F.avg_pool2d(img, factor) * float(factor * factor)
    if method == "max":
        return F.max_pool2d(img, factor)
    raise TrainerError(f"--downsample: unknown method {method!r}; choose sum or max")


def stack_pair(top: torch.Tensor, bottom: torch.Tensor, channels: int) -> torch.Tensor:
    """3 x 2H x W (top above bottom, as the seed) or 6 x H x W."""
    if channels == 3:
        return torch.cat([top, bottom], dim=-2)
    if channels == 6:
        return torch.cat([top, bottom], dim=-3)
    raise TrainerError(f"--channels must be 3 or 6, got {channels}")


def stack_cameras(images: list[torch.Tensor], channels: int) -> torch.Tensor:
    """Cameras tiled top to bottom (channels 3: 3 x sum(H) x W) or stacked as channels (3 x cameras: 3C x H x W)."""
    if channels == 3:
        return torch.cat(images, dim=-2)
    if channels == 3 * len(images):
        return torch.cat(images, dim=-3)
    raise TrainerError(f"--channels must be 3 or {3 * len(images)} for {len(images)} cameras, got {channels}")


def load_cameras(paths: Sequence[Path], kind: str, factor: int, method: str, channels: int) -> torch.Tensor:
    """One network input from one image file per camera (for the seed's two: :func:`stack_pair` of top, bottom)."""
    return stack_cameras([downsample(read_image(p, kind), factor, method) for p in paths], channels)


