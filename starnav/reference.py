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
from starnav.frames import apparent_directions, camera_axes, focal_length_px, project
from starnav.imaging import quantise, srgb_encode, write_exr
from starnav.pngio import encode_png, png_from_scanlines
from starnav.poses import Pose, position_bounds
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


def stamp_radius(sigma: float) -> int:
    """Half-width in px of the stamp a star is splatted over (>= 3.5 sigma: >99.9% of the flux)."""
    return int(math.ceil(3.5 * sigma))


def splat(
    col: np.ndarray, row: np.ndarray, flux: np.ndarray, rgb: np.ndarray, resolution: int, sigma: float
) -> np.ndarray:
    """Linear colour planes (3, W * W) of point sources at continuous (col, row) with Gaussian PSFs.

    Unclipped; row-major pixel order.  Stamp pixels outside the image are dropped.
    """
    return splat_with_support(col, row, flux, rgb, resolution, sigma)[0]


def splat_with_support(
    col: np.ndarray, row: np.ndarray, flux: np.ndarray, rgb: np.ndarray, resolution: int, sigma: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`splat`, plus the sorted flat indices of every pixel a stamp covers (all others are 0)."""
    radius = stamp_radius(sigma)
    size = 2 * radius + 1
    c0, wc = pixel_weights(col, sigma, radius)
    r0, wr = pixel_weights(row, sigma, radius)
    cc = c0[:, None] + np.arange(size)[None, :]
    rr = r0[:, None] + np.arange(size)[None, :]
    wc = np.where((cc >= 0) & (cc < resolution), wc, 0.0)
    wr = np.where((rr >= 0) & (rr < resolution), wr, 0.0) * flux[:, None]
    np.clip(cc, 0, resolution - 1, out=cc)
    np.clip(rr, 0, resolution - 1, out=rr)
    flat = (rr[:, :, None] * resolution + cc[:, None, :]).ravel()
    weight = wr[:, :, None] * wc[:, None, :]
    planes = np.empty((3, resolution * resolution))
    for ch in range(3):
        planes[ch] = np.bincount(flat, weights=(weight * rgb[:, ch, None, None]).ravel(), minlength=resolution * resolution)
    covered = np.zeros(resolution * resolution, dtype=bool)
    covered[flat] = True
    return planes, np.flatnonzero(covered)


def _srgb_lut(bits: int) -> np.ndarray:
    """Quantised sRGB code for each linear level k / (LUT_LEVELS - 1), sampled at bin centres."""
    levels = np.arange(LUT_LEVELS, dtype=np.float64)
    return quantise(srgb_encode(np.minimum((levels + 0.5) / (LUT_LEVELS - 1), 1.0)), bits)


LUT_LEVELS = 1 << 20
"""Linear levels of the encoding table: 1e-6 steps, far below one code step of 8 or 16 bits."""


class ReferenceRenderer:
    """Pure-numpy renderer of the probe's two cameras; the ground truth Blender is checked against."""

    name = "reference"
    version = __version__

    def __init__(self, config: GenConfig, sky: Sky):
        self.config = config
        self.sky = sky
        self.margin = stamp_radius(config.psf_sigma) + 1.0
        self.lut = _srgb_lut(16 if config.png16 else 8)
        self.candidates = {camera: self._cone(camera) for camera in ("top", "bottom")}

    def _cone(self, camera: str) -> np.ndarray:
        """Indices of the stars that can reach this camera's image from any pose the sampler draws.

        A camera's boresight is +-Z whatever the yaw, so a star is a candidate when its
        angle to the boresight seen from the Sun is within the image's half-diagonal
        (plus the PSF margin) plus the largest parallactic shift the probe's reach allows.
        """
        c = self.config
        bounds = position_bounds(c.sampler, c.position_range)
        reach = math.sqrt(sum(max(abs(lo), abs(hi)) ** 2 for key, (lo, hi) in bounds.items() if key != "yaw_deg"))
        half_diagonal = math.atan(math.sqrt(2.0) * (c.resolution / 2.0 + self.margin) / focal_length_px(c.resolution, c.fov_deg))
        shift = np.arcsin(np.minimum(1.0, reach / self.sky.distance))
        _, _, forward = camera_axes(0.0, camera)
        angle = np.arccos(np.clip(self.sky.unit @ forward, -1.0, 1.0))
        return np.flatnonzero(angle <= half_diagonal + shift + 1e-6)

    def render_planes(self, pose: Pose, camera: str) -> np.ndarray:
        """Linear-light colour planes (3, W * W) of one camera, before clipping at saturation."""
        return self.render_sparse(pose, camera)[0]

    def render_sparse(self, pose: Pose, camera: str) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`render_planes` and the flat indices of the pixels any star reaches."""
        c = self.config
        near = self.candidates[camera]
        dirs = apparent_directions(self.sky.unit[near], self.sky.distance[near], pose.position)
        col, row, inside = project(dirs, pose.yaw_deg, camera, c.resolution, c.fov_deg, margin=self.margin)
        lit = near[inside]
        return splat_with_support(col[inside], row[inside], self.sky.flux[lit], self.sky.rgb[lit], c.resolution, c.psf_sigma)

    def render_linear(self, pose: Pose, camera: str) -> np.ndarray:
        """Linear-light (W, W, 3) float image of one camera, clipped at 1.0."""
        w = self.config.resolution
        return np.minimum(self.render_planes(pose, camera), 1.0).T.reshape(w, w, 3)

    def encode(self, planes: np.ndarray) -> np.ndarray:
        """The sRGB PNG pixels (W, W, 3), uint8 or uint16 with --png16, of linear planes (clipped here)."""
        w = self.config.resolution
        idx = (np.minimum(planes, 1.0) * (LUT_LEVELS - 1)).astype(np.int32)
        return self.lut[idx].T.reshape(w, w, 3)

    def png_bytes(self, planes: np.ndarray, lit: np.ndarray | None = None) -> bytes:
        """The PNG file of linear planes; the 8-bit path encodes only ``lit`` pixels, straight into scanlines.

        ``lit``: flat indices of all pixels that may be non-zero (default: found from the planes).
        """
        w = self.config.resolution
        if self.config.png16:
            return encode_png(self.encode(planes))
        if lit is None:
            lit = np.flatnonzero(planes[0] + planes[1] + planes[2])
        codes = self.lut[(np.minimum(planes[:, lit], 1.0) * (LUT_LEVELS - 1)).astype(np.int32)]
        scan = np.zeros((w, 1 + 3 * w), dtype=np.uint8)  # filter byte 0 (None) on every row
        r, c = np.divmod(lit, w)
        at = r * (1 + 3 * w) + 1 + 3 * c
        flat = scan.reshape(-1)
        for ch in range(3):
            flat[at + ch] = codes[ch]
        return png_from_scanlines(scan, w)

    def render_pair(self, pose: Pose, paths: dict[tuple[str, str], Path]) -> None:
        """Render both cameras and write every requested file atomically.

        ``paths`` maps (camera, extension) with extension ``png`` or ``exr`` to final paths.
        """
        for camera in ("top", "bottom"):
            planes, lit = self.render_sparse(pose, camera)
            with atomic_file(paths[(camera, "png")]) as tmp:
                tmp.write_bytes(self.png_bytes(planes, lit))
            if (camera, "exr") in paths:
                w = self.config.resolution
                with atomic_file(paths[(camera, "exr")]) as tmp:
                    write_exr(tmp, np.minimum(planes, 1.0).T.reshape(w, w, 3))
