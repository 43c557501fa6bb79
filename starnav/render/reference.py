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

from starnav.config import GenConfig
from starnav.geometry.frames import aberrate, apparent_directions, project
from starnav.geometry.rigs import Rig, load_rig
from starnav.io.atomic import atomic_file
from starnav.io.imaging import LUMA, quantise, srgb_encode, write_exr
from starnav.io.png import png_from_scanlines
from starnav.probe.poses import Pose, position_bounds
from starnav.render.psf import splat_sparse, stamp_radius
from starnav.sky.stars import Sky
from starnav.version import __version__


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

    def __init__(self, config: GenConfig, sky: Sky, rig: Rig | None = None):
        self.config = config
        self.sky = sky
        self.rig = load_rig(config.rig, config.resolution, config.fov_deg) if rig is None else rig
        self.cameras = self.rig.names
        self.seed_geometry = config.seed_geometry
        """The seed rig with a yaw attitude renders through frames.project (the golden fixtures pin its pixels)."""
        self.margin = stamp_radius(config.psf_sigma) + 1.0
        self.lut = _srgb_lut(16 if config.png16 else 8)
        self.candidates = {camera: self._cone(camera) for camera in self.cameras}
        self._slot: np.ndarray | None = None  # scratch pixel -> lit-slot map for splat_sparse
        self._scanlines: dict[tuple[int, int, int], np.ndarray] = {}  # all-zero scanline buffers, reused
        self._star_luminance: np.ndarray | None = None

    def sigma(self, camera: str) -> float:
        """PSF sigma in px of one camera (its own, or --psf-sigma)."""
        own = self.rig.camera(camera).psf_sigma
        return self.config.psf_sigma if own is None else own

    def size(self, camera: str) -> tuple[int, int]:
        """(width, height) in px of one camera's images."""
        cam = self.rig.camera(camera)
        return cam.width, cam.height

    def _cone(self, camera: str) -> np.ndarray:
        """Indices of the stars that can reach this camera's image from any pose the sampler draws.

        A camera's boresight is +-Z whatever the yaw, so a star is a candidate when its
        angle to the boresight seen from the Sun is within the image's half-diagonal
        (plus the PSF margin) plus the largest parallactic shift the probe's reach allows.
        """
        c = self.config
        cam = self.rig.camera(camera)
        forward = cam.mount[2]
        if c.attitude != "yaw" or abs(abs(forward[2]) - 1.0) > 1e-12 or cam.distorted:
            return np.arange(len(self.sky))  # the boresight sweeps the sky: no culling
        bounds = position_bounds(c.sampler, c.position_range, c.y_range)
        reach = math.sqrt(sum(max(abs(lo), abs(hi)) ** 2 for key, (lo, hi) in bounds.items() if key != "yaw_deg"))
        margin = stamp_radius(self.sigma(camera)) + 1.0
        half_diagonal = math.atan(math.hypot((cam.width / 2.0 + margin) / cam.fx, (cam.height / 2.0 + margin) / cam.fy))
        shift = np.arcsin(np.minimum(1.0, reach / self.sky.distance))
        if c.aberration and c.velocity != "none":
            shift = shift + 2e-3  # aberration moves stars by up to v/c (2e-3 rad = 600 km/s)
        if not self.seed_geometry:
            forward = np.array([0.0, 0.0, float(np.sign(forward[2]))])
        angle = np.arccos(np.clip(self.sky.unit @ forward, -1.0, 1.0))
        return np.flatnonzero(angle <= half_diagonal + shift + 1e-6)

    def render_planes(self, pose: Pose, camera: str) -> np.ndarray:
        """Linear-light colour planes (3, W * H) of one camera, before clipping at saturation."""
        lit, values = self.render_lit(pose, camera)
        w, h = self.size(camera)
        planes = np.zeros((3, w * h))
        planes[:, lit] = values
        return planes

    def project(self, pose: Pose, camera: str, stars: np.ndarray, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(col, row, inside) of Sky stars in one camera: apparent directions (with aberration when on), the camera model."""
        c = self.config
        dirs = apparent_directions(self.sky.unit[stars], self.sky.distance[stars], pose.position)
        if c.aberration and pose.velocity is not None:
            dirs = aberrate(dirs, pose.velocity_kms)
        if self.seed_geometry:
            return project(dirs, pose.yaw_deg, camera, c.resolution, c.fov_deg, margin=margin)
        return self.rig.camera(camera).project(dirs, pose.attitude, margin)

    def render_lit(self, pose: Pose, camera: str, luminance: bool = False,
                   leave_out: np.ndarray | None = None, body_floor: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The distinct flat indices (unsorted) of the pixels any star reaches, and their unclipped linear values (3, n).

        The same numbers as :meth:`render_planes` at those pixels; every other pixel is 0.
        ``luminance``: one plane (1, n) instead, the Rec.709 luminance (``imaging.LUMA``) of
        the RGB values, splatted as each star's luminance (equal up to float64 rounding; a
        third of the work, for monochrome sensors).  ``leave_out``: sky indices of stars not
        rendered (a sensor's missing stars, :func:`starnav.sensor.render.missing_stars`).
        ``body_floor``: the linear signal per pixel below which a body's PSF wing may be cut (its
        grown stamp, :func:`starnav.render.bodies.render_bodies`; default: the ideal outputs' floor,
        :func:`starnav.render.bodies.ideal_body_floor`; the sensor path passes its 1 DN).
        """
        near = self.candidates[camera] if leave_out is None else self._candidates_without(camera, leave_out)
        sigma = self.sigma(camera)
        w, h = self.size(camera)
        col, row, inside = self.project(pose, camera, near, margin=stamp_radius(sigma) + 1.0)
        lit = near[inside]
        if self._slot is None or self._slot.shape[0] < w * h:
            self._slot = np.empty(w * h, dtype=np.int32)
        colour = self.star_luminance()[lit, None] if luminance else self.sky.rgb[lit]
        stars = splat_sparse(col[inside], row[inside], self.sky.flux[lit], colour, w, sigma, self._slot, height=h)
        if self.config.bodies == "none":
            return stars
        from starnav.render.bodies import merge_lit, render_bodies  # the Sun, Moon and planets (starnav/sky/bodies.py)

        body_lit, body_values = render_bodies(self, pose, camera, body_floor)
        return merge_lit(*stars, body_lit, (LUMA @ body_values)[None, :] if luminance else body_values)

    def _candidates_without(self, camera: str, leave_out: np.ndarray) -> np.ndarray:
        """The camera's candidate stars less ``leave_out`` (cached for the last few arrays given)."""
        cache = self.__dict__.setdefault("_without", {})
        key = (camera, id(leave_out))
        hit = cache.get(key)
        if hit is None or hit[0] is not leave_out:
            out = np.zeros(len(self.sky), dtype=bool)
            out[leave_out] = True
            near = self.candidates[camera]
            if len(cache) > 16:
                cache.clear()
            hit = cache[key] = (leave_out, near[~out[near]])
        return hit[1]

    def star_luminance(self) -> np.ndarray:
        """Each sky star's colour as its Rec.709 luminance (N,) (``imaging.LUMA`` @ rgb; cached)."""
        if self._star_luminance is None:
            self._star_luminance = self.sky.rgb @ LUMA
        return self._star_luminance

    def render_linear(self, pose: Pose, camera: str) -> np.ndarray:
        """Linear-light (H, W, 3) float image of one camera, clipped at 1.0."""
        w, h = self.size(camera)
        return np.minimum(self.render_planes(pose, camera), 1.0).T.reshape(h, w, 3)

    def encode(self, planes: np.ndarray, camera: str | None = None) -> np.ndarray:
        """The sRGB PNG pixels (H, W, 3), uint8 or uint16 with --png16, of linear planes (clipped here)."""
        w, h = self.size(camera or self.cameras[0])
        idx = (np.minimum(planes, 1.0) * (LUT_LEVELS - 1)).astype(np.int32)
        return self.lut[idx].T.reshape(h, w, 3)

    def png_bytes(self, planes: np.ndarray, lit: np.ndarray | None = None, camera: str | None = None) -> bytes:
        """The PNG file of linear planes (3, W * W): :meth:`png_from_lit` of their non-zero pixels.

        ``lit``: flat indices of all pixels that may be non-zero (default: found from the planes).
        """
        if lit is None:
            lit = np.flatnonzero(planes[0] + planes[1] + planes[2])
        return self.png_from_lit(lit, planes[:, lit], camera)

    def png_from_lit(self, lit: np.ndarray, values: np.ndarray, camera: str | None = None) -> bytes:
        """The PNG file of an image that is 0 except at flat pixel indices ``lit`` with linear ``values`` (3, n).

        Only those pixels are encoded, straight into a reused all-zero scanline buffer
        (filter None, 8 or 16 bits), which is zeroed again after compression; the file
        decodes to exactly :meth:`encode` of the dense planes.
        """
        w, h = self.size(camera or self.cameras[0])
        depth = 16 if self.config.png16 else 8
        nbytes = depth // 8
        stride = 1 + 3 * nbytes * w
        scan = self._scanlines.get((depth, w, h))
        if scan is None:
            scan = self._scanlines[(depth, w, h)] = np.zeros((h, stride), dtype=np.uint8)
        level = np.minimum(values, 1.0)
        level *= LUT_LEVELS - 1
        codes = self.lut.take(level.astype(np.int32))
        at = (3 * nbytes) * lit + lit // w + 1  # byte of the pixel's first sample: row r starts at r * stride + 1
        flat = scan.reshape(-1)
        try:
            for ch in range(3):
                if depth == 8:
                    flat[at + ch] = codes[ch]
                else:  # big-endian 16-bit samples
                    flat[at + 2 * ch] = codes[ch] >> 8
                    flat[at + 2 * ch + 1] = codes[ch] & 0xFF
            return png_from_scanlines(scan, w, depth)
        finally:
            scan.fill(0)  # a memset of the buffer is cheaper than scattering zeros back

    def render_pair(self, pose: Pose, paths: dict[tuple[str, str], Path]) -> None:
        """Render every camera of the rig and write every requested file atomically.

        ``paths`` maps (camera, extension) with extension ``png`` or ``exr`` to final paths.
        """
        for camera in self.cameras:
            w, h = self.size(camera)
            lit, values = self.render_lit(pose, camera)
            with atomic_file(paths[(camera, "png")]) as tmp:
                tmp.write_bytes(self.png_from_lit(lit, values, camera))
            if (camera, "exr") in paths:
                planes = np.zeros((3, w * h))
                planes[:, lit] = np.minimum(values, 1.0)
                with atomic_file(paths[(camera, "exr")]) as tmp:
                    write_exr(tmp, planes.T.reshape(h, w, 3))
