"""The reference renderer: the frames module's projection, splatted with a Gaussian PSF, in numpy.

Each star deposits its total flux ``10 ** (-0.4 (m - zero_point_mag))`` (linear,
1.0 = one pixel's saturation) over the pixels, as a Gaussian of ``psf_sigma`` px
integrated exactly over each pixel square, times its unit-luminance colour.
Pixels are clipped at 1.0 (bright stars saturate, as in a camera) and stored
sRGB-encoded in PNG, linear in EXR.  No noise: the image is a deterministic
function of the pose.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from starnav import __version__
from starnav.config import GenConfig
from starnav.dataset import atomic_file
from starnav.frames import project
from starnav.imaging import quantise, srgb_encode, write_exr
from starnav.pngio import write_png
from starnav.poses import Pose
from starnav.sky import Sky

_ERF_P = 0.3275911
_ERF_A = (0.254829592, -0.284496736, 1.421413741, -1.453152027, 1.061405429)


def erf(x: np.ndarray) -> np.ndarray:
    """Error function, vectorised (Abramowitz & Stegun 7.1.26, |error| < 1.5e-7)."""
    s = np.sign(x)
    a = np.abs(x)
    t = 1.0 / (1.0 + _ERF_P * a)
    poly = t * (_ERF_A[0] + t * (_ERF_A[1] + t * (_ERF_A[2] + t * (_ERF_A[3] + t * _ERF_A[4]))))
    return s * (1.0 - poly * np.exp(-a * a))


def pixel_weights(centre: np.ndarray, sigma: float, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """First pixel index and (N, 2r+1) fractions of a 1-D Gaussian falling in each pixel near ``centre``."""
    first = np.floor(centre).astype(np.int64) - radius
    edges = first[:, None] + np.arange(2 * radius + 2)[None, :]
    cdf = 0.5 * (1.0 + erf((edges - centre[:, None]) / (math.sqrt(2.0) * sigma)))
    return first, np.diff(cdf, axis=1)


def splat(
    col: np.ndarray, row: np.ndarray, flux: np.ndarray, rgb: np.ndarray, resolution: int, sigma: float
) -> np.ndarray:
    """Linear (W, W, 3) image of point sources at continuous (col, row) with Gaussian PSFs (unclipped)."""
    radius = int(math.ceil(4.0 * sigma))
    size = 2 * radius + 1
    c0, wc = pixel_weights(col, sigma, radius)
    r0, wr = pixel_weights(row, sigma, radius)
    cc = c0[:, None, None] + np.arange(size)[None, None, :]
    rr = r0[:, None, None] + np.arange(size)[None, :, None]
    weight = wr[:, :, None] * wc[:, None, :] * flux[:, None, None]
    ok = (cc >= 0) & (cc < resolution) & (rr >= 0) & (rr < resolution)
    flat = (rr * resolution + cc)[ok]
    weight = weight[ok]
    star = np.broadcast_to(np.arange(col.shape[0])[:, None, None], ok.shape)[ok]
    image = np.empty((resolution * resolution, 3))
    for ch in range(3):
        image[:, ch] = np.bincount(flat, weights=weight * rgb[star, ch], minlength=resolution * resolution)
    return image.reshape(resolution, resolution, 3)


class ReferenceRenderer:
    """Pure-numpy renderer of the probe's two cameras; the ground truth Blender is checked against."""

    name = "reference"
    version = __version__

    def __init__(self, config: GenConfig, sky: Sky):
        self.config = config
        self.sky = sky
        self.margin = 4.0 * config.psf_sigma + 1.0

    def render_linear(self, pose: Pose, camera: str) -> np.ndarray:
        """Linear-light (W, W, 3) image of one camera, clipped at saturation 1.0."""
        c = self.config
        dirs = self.sky.directions_from(pose.position)
        col, row, inside = project(dirs, pose.yaw_deg, camera, c.resolution, c.fov_deg, margin=self.margin)
        image = splat(col[inside], row[inside], self.sky.flux[inside], self.sky.rgb[inside], c.resolution, c.psf_sigma)
        return np.minimum(image, 1.0)

    def encode(self, linear: np.ndarray) -> np.ndarray:
        """The PNG pixels (uint8, or uint16 with --png16) of a linear image."""
        bits = 16 if self.config.png16 else 8
        out = np.zeros(linear.shape, dtype=np.uint8 if bits == 8 else np.uint16)
        lit = linear.max(axis=2) > 0
        out[lit] = quantise(srgb_encode(linear[lit]), bits)
        return out

    def render_pair(self, pose: Pose, paths: dict[tuple[str, str], Path]) -> None:
        """Render both cameras and write every requested file atomically.

        ``paths`` maps (camera, extension) with extension ``png`` or ``exr`` to final paths.
        """
        for camera in ("top", "bottom"):
            linear = self.render_linear(pose, camera)
            with atomic_file(paths[(camera, "png")]) as tmp:
                write_png(tmp, self.encode(linear))
            if (camera, "exr") in paths:
                with atomic_file(paths[(camera, "exr")]) as tmp:
                    write_exr(tmp, linear)
