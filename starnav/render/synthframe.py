"""Synthetic photographs of the real sky with the defects of real star cameras.  Pure numpy.

:func:`render_frame` points a pinhole camera (the :mod:`starnav.geometry.frames`
convention, generalised to ``W x H`` images: ``f = (W/2) / tan(F/2)`` with ``F``
the horizontal field of view) at a boresight RA/Dec with a roll, places the
Hipparcos stars, and then applies what a cheap or a star camera does to them:

* Brown-Conrady radial distortion ``x_d = x (1 + k1 r^2)`` in normalised
  coordinates (``x = X/Z``, ``r^2 = x^2 + y^2``: the OpenCV convention);
* a Gaussian PSF integrated over each pixel;
* ``cos^4`` vignetting of stars and sky;
* a sky background with a linear gradient across the frame;
* photon (Poisson) noise, Gaussian read noise, hot pixels;
* warm pixels (an exponential dark excess on chosen pixels: noise peaks by the thousand);
* an ADC of 8 (sRGB-encoded, as consumer cameras store), 12, 14 or 16 bits, with
  clipping at full scale (bright stars saturate), optionally stored scaled to a wider
  integer (a 12-bit camera's 16-bit TIFF: steps of ~16, clipped stars at 65535);
* optionally a mirrored image (columns reversed).

:func:`star_camera` gives the :class:`FrameSpec` settings of a real star camera (issue 32's).

Roll follows tetra3: the angle of celestial north counter-clockwise from image
up.  With roll 0 north is up and east is LEFT (the sky seen from inside).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from starnav.geometry.frames import radec_to_equatorial
from starnav.io.imaging import quantise, srgb_encode
from starnav.render.psf import splat_sparse


def camera_matrix(ra_deg: float, dec_deg: float, roll_deg: float) -> np.ndarray:
    """Camera-to-ICRS rotation (det +1): columns are the camera's x, y, z axes in ICRS.

    The camera frame is right-handed (OpenCV's): x = image right (+column),
    y = image down (+row), z = forward (the boresight, at (RA, Dec)).  In the
    :mod:`starnav.geometry.frames` words, right = x, up = -y, and ``right x up = -forward``
    (a proper, unmirrored camera).  Celestial north lies ``roll`` degrees
    counter-clockwise from image up.
    """
    a, d, t = (math.radians(v) for v in (ra_deg, dec_deg, roll_deg))
    fwd = np.array([math.cos(d) * math.cos(a), math.cos(d) * math.sin(a), math.sin(d)])
    east = np.array([-math.sin(a), math.cos(a), 0.0])
    north = np.array([-math.sin(d) * math.cos(a), -math.sin(d) * math.sin(a), math.cos(d)])
    up = math.cos(t) * north - math.sin(t) * east
    right = -math.cos(t) * east - math.sin(t) * north
    return np.stack([right, -up, fwd], axis=1)


def project_pixels(unit: np.ndarray, rotation: np.ndarray, width: int, height: int, fov_deg: float,
                   k1: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(col, row, in_front) of ICRS unit vectors in a camera with ``rotation`` (camera to ICRS, x right, y down).

    Pinhole with focal length ``(W/2)/tan(F/2)``, principal point at the image
    centre, radial distortion ``k1`` on normalised coordinates.
    """
    cam = np.asarray(unit, dtype=np.float64) @ np.asarray(rotation)
    f = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    z = np.where(cam[:, 2] > 1e-9, cam[:, 2], 1.0)
    x, y = cam[:, 0] / z, cam[:, 1] / z
    # in front, and within 1.5x the undistorted half-diagonal: the distortion polynomial is only a model
    # of the lens inside its field (beyond it, a negative k1 would fold far-off stars back in)
    reach = 1.5 * math.hypot(width, height) / 2.0 / f
    front = (cam[:, 2] > 1e-9) & (x * x + y * y < reach * reach)
    scale = 1.0 + k1 * (x * x + y * y)
    return width / 2.0 + f * x * scale, height / 2.0 + f * y * scale, front


@dataclass
class FrameSpec:
    """Everything that defines one synthetic frame (defaults: a cheap 20-degree 12-bit camera)."""

    ra_deg: float = 83.8
    dec_deg: float = -1.2
    roll_deg: float = 0.0
    fov_deg: float = 20.0
    width: int = 1024
    height: int = 1024
    bits: int = 12
    k1: float = 0.0
    psf_sigma: float = 1.2
    mag_zero: float = 3.0
    """Magnitude of a star whose total signal is ``full_well`` electrons."""
    full_well: float = 20000.0
    sky_e: float = 150.0
    gradient: float = 0.6
    """Relative sky increase from one corner to the opposite one."""
    gradient_angle_deg: float = 30.0
    vignetting: bool = True
    read_noise_e: float = 6.0
    hot_pixels: int = 40
    mirror: bool = False
    rgb: bool = False
    seed: int = 0
    mag_limit: float = 6.5
    faint_per_deg2: float = 0.6
    """Random field stars of mag ``mag_limit``..``faint_mag_max`` per square degree: real stars the catalogue lacks."""
    faint_mag_max: float = 8.0
    """Faintest magnitude of the random field stars."""
    container_bits: int = 0
    """Store the ``bits``-bit ADC codes scaled to the full range of a wider integer (16: a 12-bit camera's
    16-bit TIFF, steps of ~16, clipped stars at 65535); 0 keeps the codes as they are."""
    warm_pixels: int = 0
    """Warm pixels: single pixels with an exponentially distributed dark excess of mean ``warm_e``."""
    warm_e: float = 0.0
    """Mean excess (electrons) of a warm pixel."""


STAR_CAMERA = {"fov_deg": 11.4, "width": 1024, "height": 768, "bits": 12, "container_bits": 16, "full_well": 4095.0,
               "mag_zero": 6.5, "hot_pixels": 40, "warm_pixels": 20000, "warm_e": 150.0}
"""A real star camera's fixed settings (issue 32's frames): 1024 x 768 px, 11.4 deg, a 12-bit ADC in a 16-bit file,
one electron a code, stars of Hp ~8 at 6-10 sigma and the brightest clipped; 40 hot and 3,000 warm pixels."""

STAR_CAMERA_SKY_CODES = (190.0, 400.0)
"""Sky level range (12-bit codes): 3,000-6,400 counts in the 16-bit file."""

STAR_CAMERA_READ_CODES = (22.0, 58.0)
"""Read-noise range (12-bit codes): with the sky's shot noise, 400-1,000 counts in the 16-bit file."""


def star_camera(rng: np.random.Generator) -> dict:
    """:class:`FrameSpec` keywords of the real star camera (:data:`STAR_CAMERA`), its sky and read noise drawn from ``rng``.

    The sky level and the read noise are uniform in :data:`STAR_CAMERA_SKY_CODES` and
    :data:`STAR_CAMERA_READ_CODES` (12-bit codes, one electron each).
    """
    gain = STAR_CAMERA["full_well"] / 4095.0
    return {**STAR_CAMERA, "sky_e": float(rng.uniform(*STAR_CAMERA_SKY_CODES)) * gain,
            "read_noise_e": float(rng.uniform(*STAR_CAMERA_READ_CODES)) * gain}


@dataclass
class Frame:
    """A rendered frame: integer pixels, the maximum code, and the truth it was made from."""

    pixels: np.ndarray
    max_code: int
    spec: FrameSpec
    rotation: np.ndarray
    star_col: np.ndarray = field(default_factory=lambda: np.zeros(0))
    star_row: np.ndarray = field(default_factory=lambda: np.zeros(0))
    star_mag: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _splat_mono(col: np.ndarray, row: np.ndarray, flux: np.ndarray, width: int, height: int,
                sigma: float) -> np.ndarray:
    """(H, W) image of Gaussian point sources integrated over pixels: the reference renderer's splat, one channel."""
    img = np.zeros(height * width)
    if col.size == 0:
        return img.reshape(height, width)
    lit, values = splat_sparse(col, row, flux, np.ones((col.size, 3)), width, sigma, height=height)
    img[lit] = values[0]
    return img.reshape(height, width)


def render_frame(spec: FrameSpec, stars=None) -> Frame:
    """Render one synthetic photograph of the real sky (see the module docstring).

    ``stars`` is a :class:`catalogs.StarTable` (default: the bundled Hipparcos
    table to ``spec.mag_limit``).  The truth (rotation, star pixel positions
    after distortion, unmirrored) is returned with the pixels.
    """
    if stars is None:
        from catalogs import load_catalog

        stars = load_catalog(mag_limit=spec.mag_limit)
    rng = np.random.default_rng(spec.seed)
    w, h = int(spec.width), int(spec.height)
    rot = camera_matrix(spec.ra_deg, spec.dec_deg, spec.roll_deg)
    unit = radec_to_equatorial(stars.ra_rad, stars.dec_rad)
    col, row, front = project_pixels(unit, rot, w, h, spec.fov_deg, spec.k1)
    margin = 4.0 * spec.psf_sigma + 2.0
    keep = front & (col > -margin) & (col < w + margin) & (row > -margin) & (row < h + margin)
    col, row, mag = col[keep], row[keep], np.asarray(stars.mag)[keep]
    f = (w / 2.0) / math.tan(math.radians(spec.fov_deg) / 2.0)
    if spec.faint_per_deg2 > 0:
        area = math.degrees(2 * math.atan(w / 2 / f)) * math.degrees(2 * math.atan(h / 2 / f))
        n = rng.poisson(spec.faint_per_deg2 * area)
        # magnitudes with N(<m) ~ 10^(0.45 m) between mag_limit and faint_mag_max
        u = rng.uniform(size=n)
        lo, hi = 10 ** (0.45 * spec.mag_limit), 10 ** (0.45 * spec.faint_mag_max)
        faint = np.log10(lo + u * (hi - lo)) / 0.45
        col = np.concatenate([col, rng.uniform(0, w, n)])
        row = np.concatenate([row, rng.uniform(0, h, n)])
        mag = np.concatenate([mag, faint])
    electrons = spec.full_well * 10.0 ** (-0.4 * (mag - spec.mag_zero))
    signal = _splat_mono(col, row, electrons, w, h, spec.psf_sigma)
    yy, xx = np.mgrid[0:h, 0:w]
    xc, yc = xx + 0.5 - w / 2.0, yy + 0.5 - h / 2.0
    ga = math.radians(spec.gradient_angle_deg)
    span = (abs(math.cos(ga)) * w + abs(math.sin(ga)) * h) / 2.0
    sky = spec.sky_e * (1.0 + spec.gradient * 0.5 * (xc * math.cos(ga) + yc * math.sin(ga)) / span)
    expected = signal + sky
    if spec.vignetting:
        cos2 = f * f / (f * f + xc * xc + yc * yc)
        expected = expected * cos2 * cos2
    electrons_img = rng.poisson(np.maximum(expected, 0.0)).astype(np.float64)
    electrons_img += rng.normal(0.0, spec.read_noise_e, size=electrons_img.shape)
    if spec.hot_pixels:
        idx = rng.choice(w * h, size=int(spec.hot_pixels), replace=False)
        electrons_img.ravel()[idx] += rng.uniform(0.05, 1.5, size=idx.size) * spec.full_well
    if spec.warm_pixels:
        idx = rng.choice(w * h, size=int(spec.warm_pixels), replace=False)
        electrons_img.ravel()[idx] += rng.exponential(spec.warm_e, size=idx.size)
    level = np.clip(electrons_img / spec.full_well, 0.0, 1.0)
    if spec.bits == 8:
        pixels = quantise(srgb_encode(level), 8)
        max_code = 255
    elif spec.bits in (12, 14, 16):
        max_code = (1 << spec.bits) - 1
        pixels = np.clip(np.rint(level * max_code), 0, max_code).astype(np.uint16)
    else:
        raise ValueError(f"bits must be 8, 12, 14 or 16, got {spec.bits}")
    if spec.container_bits:
        if not spec.bits < spec.container_bits <= 16:
            raise ValueError(f"container_bits must be above bits ({spec.bits}) and at most 16, got {spec.container_bits}")
        top = (1 << spec.container_bits) - 1
        pixels = np.rint(pixels * (top / max_code)).astype(np.uint16)
        max_code = top
    if spec.mirror:
        pixels = pixels[:, ::-1]
    if spec.rgb:
        tint = np.array([0.9, 1.0, 0.8])
        pixels = np.clip(np.rint(pixels[..., None] * tint), 0, max_code).astype(pixels.dtype)
    ncat = int(keep.sum())
    return Frame(pixels=np.ascontiguousarray(pixels), max_code=max_code, spec=spec, rotation=rot,
                 star_col=col[:ncat], star_row=row[:ncat], star_mag=mag[:ncat])
