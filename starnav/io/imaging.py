"""Pixel encodings shared by every renderer and reader: sRGB transfer, quantisation, EXR files.

Renderers work in linear light where 1.0 is saturation.  PNGs store the sRGB
encoding (what Blender writes with the Standard view transform); EXR files store
linear float values.  Pure numpy; OpenEXR is imported only when an EXR is touched.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

LUMA = np.array([0.2126, 0.7152, 0.0722])
"""Rec.709 luminance weights of linear RGB (the star colours have unit luminance under them)."""


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """sRGB transfer function (IEC 61966-2-1) of linear values clipped to [0, 1]."""
    v = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1.0 / 2.4) - 0.055)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """Inverse sRGB transfer: encoded values in [0, 1] to linear light."""
    v = np.asarray(encoded, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))


def rounding_sigma(linear: np.ndarray | float, bits: int) -> np.ndarray:
    """Per-pixel 1-sigma, in linear light, of rounding the sRGB encoding of ``linear`` to ``bits`` bits.

    A uniform rounding error of one code has sigma ``1 / sqrt(12)`` code; in linear light it scales by the sRGB
    decoding's slope at the value (``1 / 12.92`` at black).
    """
    s = srgb_encode(np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0))
    slope = np.where(s <= 0.04045, 1.0 / 12.92, 2.4 / 1.055 * ((s + 0.055) / 1.055) ** 1.4)
    return slope / (((1 << bits) - 1) * np.sqrt(12.0))


def quantise(encoded: np.ndarray, bits: int) -> np.ndarray:
    """Round encoded [0, 1] values to unsigned integers of 8 or 16 bits."""
    top = (1 << bits) - 1
    dtype = np.uint8 if bits == 8 else np.uint16
    return np.clip(np.rint(np.asarray(encoded) * top), 0, top).astype(dtype)


_DECODE_TABLES: dict[int, np.ndarray] = {}


def _decode_table(bits: int) -> np.ndarray:
    """Linear value of every sRGB code of ``bits`` bits (computed once, by :func:`srgb_decode` itself)."""
    if bits not in _DECODE_TABLES:
        top = (1 << bits) - 1
        _DECODE_TABLES[bits] = srgb_decode(np.arange(top + 1, dtype=np.float64) / float(top))
    return _DECODE_TABLES[bits]


def linear_from_png_pixels(pixels: np.ndarray) -> np.ndarray:
    """Linear float64 RGB from sRGB-encoded uint8/uint16 PNG pixels (alpha dropped), by table lookup."""
    table = _decode_table(8 if pixels.dtype == np.uint8 else 16)
    if pixels.ndim == 3 and pixels.shape[2] < 3:  # grey (+ alpha) decoded as (H, W, 1 or 2)
        pixels = pixels[..., 0]
    rgb = pixels[..., :3] if pixels.ndim == 3 else pixels[..., None].repeat(3, axis=-1)
    return table[rgb]


def write_exr(path: str | Path, linear_rgb: np.ndarray) -> None:
    """Write an (H, W, 3) linear float image as a ZIP-compressed float32 OpenEXR file."""
    import OpenEXR  # optional dependency: the `render` extra

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    channels = {"RGB": np.ascontiguousarray(linear_rgb, dtype=np.float32)}
    with OpenEXR.File(header, channels) as exr:
        exr.write(str(path))


def read_exr(path: str | Path) -> np.ndarray:
    """Read the RGB channels of an OpenEXR file as an (H, W, 3) float32 array."""
    import OpenEXR

    with OpenEXR.File(str(path)) as exr:
        channels = exr.channels()
        if "RGB" in channels:
            return np.asarray(channels["RGB"].pixels, dtype=np.float32)[..., :3]
        if "RGBA" in channels:
            return np.asarray(channels["RGBA"].pixels, dtype=np.float32)[..., :3]
        planes = [channels[c].pixels for c in ("R", "G", "B")]
        return np.stack(planes, axis=-1).astype(np.float32)
