"""Star lists: detected stars of an image pair as a fixed-size tensor, and exact yaw augmentation.

A star model sees what :func:`starnav.solve.detect.detect_stars` finds in the full-resolution
image (never the catalogue's truth): per camera the ``k`` brightest detections, each as
``(u, v, log10 flux, 1)`` with ``u = (col - W/2) / (W/2)``, ``v = (row - W/2) / (W/2)``
(sub-pixel centroids, image centre 0, edges +-1), padded with zero rows (last column 0).
The tensor is ``(2, k, 4)``: camera 0 top, 1 bottom.

Yaw augmentation is exact for a square image: turning the probe by +90 degrees of yaw
turns the top image by a quarter turn counter-clockwise (``(u, v) -> (v, -u)``) and the
bottom image the other way (``(u, v) -> (-v, u)``), position unchanged; no star enters
or leaves the field.  Checked against the reference projection in tests/test_archs.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

FEATURES = 4
"""u, v, log10 flux, valid."""


def pixels_of(path: Path) -> np.ndarray:
    """The stored sRGB pixels (H, W, 3), uint8 or uint16, of a PNG file."""
    from starnav.io.png import read_png

    return read_png(path)


def star_table(pixels: np.ndarray, k: int) -> np.ndarray:
    """(k, 4) float32 star list of one camera from its sRGB PNG pixels (detection on linear light)."""
    from starnav.io.imaging import linear_from_png_pixels
    from starnav.solve.detect import detect_stars

    img = linear_from_png_pixels(pixels) if pixels.dtype in (np.uint8, np.uint16) else np.asarray(pixels, dtype=np.float64)
    return table_from_detections(*_detect(detect_stars, img), img.shape[1], k)


def _detect(detect_stars, img: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = detect_stars(img)
    return d.col, d.row, d.flux


def table_from_detections(col: np.ndarray, row: np.ndarray, flux: np.ndarray, width: int, k: int) -> np.ndarray:
    """(k, 4) float32: the k brightest of the given detections, normalised, zero-padded."""
    order = np.argsort(-np.asarray(flux), kind="stable")[:k]
    out = np.zeros((k, FEATURES), dtype=np.float32)
    half = width / 2.0
    n = len(order)
    out[:n, 0] = (np.asarray(col)[order] - half) / half
    out[:n, 1] = (np.asarray(row)[order] - half) / half
    out[:n, 2] = np.log10(np.maximum(np.asarray(flux)[order], 1e-6))
    out[:n, 3] = 1.0
    return out


def pair_tables(top: np.ndarray, bottom: np.ndarray, k: int) -> torch.Tensor:
    """(2, k, 4) star-list tensor of one pair from its two cameras' PNG pixels."""
    return torch.from_numpy(np.stack([star_table(top, k), star_table(bottom, k)]))


def load_star_pair(top: Path, bottom: Path, k: int) -> torch.Tensor:
    """(2, k, 4) star-list tensor of one pair of PNG files."""
    return pair_tables(pixels_of(top), pixels_of(bottom), k)


def rotate_stars(stars: torch.Tensor, quarter_turns: int) -> torch.Tensor:
    """Star lists (2, k, 4) as the probe sees them after ``quarter_turns`` x 90 degrees more yaw."""
    q = quarter_turns % 4
    out = stars.clone()
    for _ in range(q):
        u, v = out[0, :, 0].clone(), out[0, :, 1].clone()
        out[0, :, 0], out[0, :, 1] = v, -u  # top: counter-clockwise quarter turn
        u, v = out[1, :, 0].clone(), out[1, :, 1].clone()
        out[1, :, 0], out[1, :, 1] = -v, u  # bottom: clockwise
    out[..., :2] *= out[..., 3:4]  # padding rows stay zero
    return out


def rotate_images(top: torch.Tensor, bottom: torch.Tensor, quarter_turns: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Both cameras' (C, H, W) images after ``quarter_turns`` x 90 degrees more yaw (exact for square images)."""
    q = quarter_turns % 4
    return torch.rot90(top, q, dims=(-2, -1)), torch.rot90(bottom, -q, dims=(-2, -1))
