"""The optics: vignetting, the PSF's kernel and its convolution, motion smear over the exposure, and stray light.

Each is a map or a kernel of one sensor and camera (most cached, read-only), in the
renderers' linear unit or in e- per pixel over the exposure (stray light, as the separable x
and y factors :class:`SeparableStray` that the compiled background pass reads row by row).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from starnav import jit
from starnav.sensor import kernels
from starnav.sensor.model import Sensor

AIRY_FIRST_ZERO = 3.8317059702075125
"""First zero of the Bessel function J1: the Airy disc's first dark ring is at x = 3.8317."""


def focal_px(width: int, fov_deg: float) -> float:
    """Pinhole focal length in px (as starnav.geometry.frames.focal_length_px)."""
    return (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)


_VIGNETTE: dict[tuple, np.ndarray] = {}


def vignetting_map(sensor: Sensor, width: int, fov_deg: float) -> np.ndarray | None:
    """Relative illumination (W, W) float32: cos^4 of the off-axis angle, or 1 + sum a_k rho^(2k) (rho = r / half-diagonal)."""
    if sensor.vignetting == "none":
        return None
    key = (sensor.vignetting, sensor.vignetting_poly, width, fov_deg)
    if key not in _VIGNETTE:
        c = np.arange(width, dtype=np.float64) + 0.5 - width / 2.0
        x, y = np.meshgrid(c, c)
        r2 = x * x + y * y
        if sensor.vignetting == "cos4":
            f = focal_px(width, fov_deg)
            v = (1.0 / (1.0 + r2 / (f * f))) ** 2  # cos^2 = f^2 / (f^2 + r^2)
        else:
            v = _poly_vignetting(sensor, r2 / (2.0 * (width / 2.0) ** 2))
        _remember_vignetting(key, v)
    return _VIGNETTE[key]


def _poly_vignetting(sensor: Sensor, rho2: np.ndarray) -> np.ndarray:
    """1 + sum a_k rho^(2k), clipped at 0, for squared distances over the half-diagonal ``rho2``."""
    v = np.ones_like(rho2)
    for k, a in enumerate(sensor.vignetting_poly, start=1):
        v += a * rho2 ** k
    return np.clip(v, 0.0, None)


def _remember_vignetting(key: tuple, v: np.ndarray) -> None:
    """Cache a vignetting map as float32 (at most 17 kept)."""
    if len(_VIGNETTE) > 16:
        _VIGNETTE.clear()
    _VIGNETTE[key] = v.astype(np.float32)


def simple_camera(camera: Any) -> bool:
    """True for a camera the square-image functions describe exactly: square, undistorted, hfov = vfov (or no camera)."""
    return camera is None or (camera.width == camera.height and camera.hfov_deg == camera.vfov_deg and not camera.distorted)


def camera_grid(camera: Any) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised coordinates (x right, y down), each (H, W), of every pixel centre of a CameraModel."""
    xd = (np.arange(camera.width, dtype=np.float64) + 0.5 - camera.width / 2.0) / camera.fx
    yd = (np.arange(camera.height, dtype=np.float64) + 0.5 - camera.height / 2.0) / camera.fy
    gx, gy = np.meshgrid(xd, yd)
    return camera.undistort(gx, gy)


def vignetting_for(sensor: Sensor, camera: Any) -> np.ndarray | None:
    """Relative illumination (H, W) float32 of one rig camera (a :class:`starnav.geometry.frames.CameraModel`).

    cos^4 of each pixel's true off-axis angle (through the lens model: undistorted
    normalised coordinates x, y, cos^2 = 1 / (1 + x^2 + y^2)), or 1 + sum a_k rho^(2k) with
    rho the distance from the image centre over the half-diagonal.  A square, undistorted
    camera is :func:`vignetting_map` of its width and field of view, value for value.
    """
    if sensor.vignetting == "none":
        return None
    if simple_camera(camera):
        return vignetting_map(sensor, camera.width, camera.hfov_deg)
    key = ("camera", sensor.vignetting, sensor.vignetting_poly, camera.width, camera.height, camera.fx, camera.fy,
           camera.k1, camera.k2, camera.p1, camera.p2)
    if key not in _VIGNETTE:
        if sensor.vignetting == "cos4":
            x, y = camera_grid(camera)
            v = (1.0 / (1.0 + x * x + y * y)) ** 2
        else:
            c = np.arange(camera.width, dtype=np.float64) + 0.5 - camera.width / 2.0
            r = np.arange(camera.height, dtype=np.float64) + 0.5 - camera.height / 2.0
            gx, gy = np.meshgrid(c, r)
            v = _poly_vignetting(sensor, (gx * gx + gy * gy) / ((camera.width / 2.0) ** 2 + (camera.height / 2.0) ** 2))
        _remember_vignetting(key, v)
    return _VIGNETTE[key]


def _bessel_j1(x: np.ndarray) -> np.ndarray:
    """J1(x) by Bessel's integral (1/pi) int_0^pi cos(t - x sin t) dt, 96-point midpoint rule (|error| < 1e-9 for x < 40)."""
    t = (np.arange(96) + 0.5) * (math.pi / 96)
    return np.cos(t[None, :] - np.asarray(x).reshape(-1, 1) * np.sin(t)[None, :]).mean(axis=1).reshape(np.shape(x))


_KERNELS: dict[tuple, np.ndarray | None] = {}


def psf_kernel(sensor: Sensor) -> np.ndarray | None:
    """The optics' extra PSF as a normalised 2-D kernel (odd size), supersampled 5x over each pixel; None for 'none'.

    Cached per PSF (read-only).
    """
    key = (sensor.psf, sensor.psf_sigma_px, sensor.airy_radius_px, sensor.defocus_radius_px)
    if key not in _KERNELS:
        k = _psf_kernel(sensor)
        if k is not None:
            k.setflags(write=False)
        if len(_KERNELS) > 64:
            _KERNELS.clear()
        _KERNELS[key] = k
    return _KERNELS[key]


def _psf_kernel(sensor: Sensor) -> np.ndarray | None:
    """:func:`psf_kernel`, computed."""
    if sensor.psf == "none" or (sensor.psf == "gaussian" and sensor.psf_sigma_px <= 0):
        return None
    if sensor.psf == "gaussian":
        radius = int(math.ceil(3.5 * sensor.psf_sigma_px))
    elif sensor.psf == "airy":
        radius = int(math.ceil(3.0 * sensor.airy_radius_px))  # out to the third dark ring
    else:
        radius = int(math.ceil(sensor.defocus_radius_px + 0.5))
    radius = max(radius, 1)
    ss = 5
    g = (np.arange((2 * radius + 1) * ss) + 0.5) / ss - (radius + 0.5)
    x, y = np.meshgrid(g, g)
    r = np.hypot(x, y)
    if sensor.psf == "gaussian":
        k = np.exp(-0.5 * (r / sensor.psf_sigma_px) ** 2)
    elif sensor.psf == "airy":
        u = AIRY_FIRST_ZERO * r / sensor.airy_radius_px
        u = np.where(u == 0, 1e-12, u)
        k = (2.0 * _bessel_j1(u) / u) ** 2
    else:
        k = (r <= sensor.defocus_radius_px).astype(np.float64)
    k = k.reshape(2 * radius + 1, ss, 2 * radius + 1, ss).sum(axis=(1, 3))
    return k / k.sum()


DIRECT_CONVOLVE_TAPS = 49
"""Kernels with at most this many non-zero taps are convolved directly (shifted adds), larger ones by FFT."""


def convolve(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Linear (zero-padded) 2-D convolution, same size as ``img``; flux leaving the image is lost.

    A small kernel (at most DIRECT_CONVOLVE_TAPS non-zero taps) by shifted float32 adds,
    which keep a sparse star field's zeros exact; a larger one by FFT.
    """
    h, w = img.shape
    kh, kw = kernel.shape
    if np.count_nonzero(kernel) <= DIRECT_CONVOLVE_TAPS:
        src = np.asarray(img, dtype=np.float32)
        out = np.zeros((h, w), dtype=np.float32)
        tmp = np.empty((h, w), dtype=np.float32)
        for i, j in zip(*np.nonzero(kernel)):
            dy, dx = kh // 2 - int(i), kw // 2 - int(j)  # out[y, x] += k[i, j] img[y + dy, x + dx]
            ys, ye, xs, xe = max(0, -dy), min(h, h - dy), max(0, -dx), min(w, w - dx)
            if ys >= ye or xs >= xe:
                continue
            t = tmp[ys:ye, xs:xe]
            np.multiply(src[ys + dy:ye + dy, xs + dx:xe + dx], np.float32(kernel[i, j]), out=t)
            out[ys:ye, xs:xe] += t
        return out
    sh, sw = h + kh - 1, w + kw - 1
    f = np.fft.rfft2(img, s=(sh, sw)) * np.fft.rfft2(kernel, s=(sh, sw))
    out = np.fft.irfft2(f, s=(sh, sw))
    return out[kh // 2:kh // 2 + h, kw // 2:kw // 2 + w].astype(np.float32)


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``img`` at continuous pixel coordinates (x = col, y = row of pixel centres - 0.5); 0 outside."""
    h, w = img.shape
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx, fy = (x - x0).astype(np.float32), (y - y0).astype(np.float32)
    out = np.zeros(x.shape, dtype=np.float32)
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            xi, yi = x0 + dx, y0 + dy
            ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
            out += np.where(ok, img[np.clip(yi, 0, h - 1), np.clip(xi, 0, w - 1)], 0.0) * wx * wy
    return out


def smear_displacements(rate_deg_s: tuple[float, float, float], exposure_s: float, width: int, fov_deg: float,
                        fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Image motion (d col, d row) in px of a fixed star at every pixel after ``fraction`` of the exposure's rotation.

    The camera turns by ``fraction * rate * exposure`` about its axes (x = image right,
    y = image down, z = boresight: right-handed); a star's camera-frame direction d
    becomes R^T d and lands by the pinhole model of starnav.geometry.frames
    (col = W/2 + f x/z, row = W/2 + f y/z).  Exact for any angle (Rodrigues).
    """
    theta = np.radians(np.asarray(rate_deg_s, dtype=np.float64)) * exposure_s * fraction
    f = focal_px(width, fov_deg)
    c = (np.arange(width, dtype=np.float64) + 0.5 - width / 2.0) / f
    x, y = np.meshgrid(c, c)
    d = np.stack([x, y, np.ones_like(x)], axis=-1)
    angle = float(np.linalg.norm(theta))
    if angle == 0.0:
        return np.zeros_like(x), np.zeros_like(x)
    k = -theta / angle  # a fixed star turns the other way in the camera frame
    cos, sin = math.cos(angle), math.sin(angle)
    rot = d * cos + np.cross(k, d) * sin + k * (d @ k)[..., None] * (1.0 - cos)
    z = np.where(rot[..., 2] > 1e-9, rot[..., 2], np.nan)
    return f * (rot[..., 0] / z - x), f * (rot[..., 1] / z - y)


def camera_smear_displacements(rate_deg_s: tuple[float, float, float], exposure_s: float, camera: Any,
                               fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`smear_displacements` through a rig camera's own model (H, W each): fx, fy and its Brown-Conrady lens.

    Each pixel centre is taken back to its undistorted camera-frame direction (x right,
    y down, z boresight), turned as in :func:`smear_displacements` and projected again
    through the distortion; a square, undistorted camera gives :func:`smear_displacements`.
    """
    if simple_camera(camera):
        return smear_displacements(rate_deg_s, exposure_s, camera.width, camera.hfov_deg, fraction)
    theta = np.radians(np.asarray(rate_deg_s, dtype=np.float64)) * exposure_s * fraction
    x, y = camera_grid(camera)
    angle = float(np.linalg.norm(theta))
    if angle == 0.0:
        return np.zeros_like(x), np.zeros_like(x)
    d = np.stack([x, y, np.ones_like(x)], axis=-1)
    k = -theta / angle  # a fixed star turns the other way in the camera frame
    cos, sin = math.cos(angle), math.sin(angle)
    rot = d * cos + np.cross(k, d) * sin + k * (d @ k)[..., None] * (1.0 - cos)
    z = np.where(rot[..., 2] > 1e-9, rot[..., 2], np.nan)
    xd1, yd1 = camera.distort(rot[..., 0] / z, rot[..., 1] / z)
    xd0, yd0 = camera.distort(x, y)
    return camera.fx * (xd1 - xd0), camera.fy * (yd1 - yd0)


def motion_smear(img: np.ndarray, rate_deg_s: tuple[float, float, float], exposure_s: float, fov_deg: float,
                 camera: Any = None) -> np.ndarray:
    """The image integrated over the exposure while the camera turns at ``rate_deg_s``: streaks along the stars' motion.

    The exposure is split into K equal steps (K = twice the largest motion in px, 2..128);
    each step samples the image where a star now at p was at that instant.  ``camera``: a
    rig camera (:class:`starnav.geometry.frames.CameraModel`) whose own size, focal lengths and lens
    give the motion (default: a square pinhole image of ``fov_deg``).
    """
    h, w = img.shape
    if simple_camera(camera):
        def disp(frac: float) -> tuple[np.ndarray, np.ndarray]:
            return smear_displacements(rate_deg_s, exposure_s, w, fov_deg if camera is None else camera.hfov_deg, frac)
    else:
        def disp(frac: float) -> tuple[np.ndarray, np.ndarray]:
            return camera_smear_displacements(rate_deg_s, exposure_s, camera, frac)
    end_c, end_r = disp(0.5)
    longest = float(np.nanmax(np.hypot(end_c, end_r))) * 2.0 if np.isfinite(end_c).any() else 0.0
    if longest < 0.05:
        return img
    steps = int(min(128, max(2, math.ceil(2.0 * longest))))
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    out = np.zeros_like(img, dtype=np.float32)
    for s in range(steps):
        frac = (s + 0.5) / steps - 0.5
        dc, dr = disp(frac)
        out += _bilinear(img, np.nan_to_num(gx - dc, nan=-10.0), np.nan_to_num(gy - dr, nan=-10.0))
    return out / steps


@functools.lru_cache(maxsize=8)
def _centred_grid(width: int) -> np.ndarray:
    """Pixel centres across an image of ``width`` px in image widths from its centre, -0.5 .. 0.5 (float64, read-only; cached)."""
    c = (np.arange(width, dtype=np.float64) + 0.5) / width - 0.5
    c.setflags(write=False)
    return c


def stray_factors(sensor: Sensor, width: int, sun_image_dir: tuple[float, float] | None, sun_offaxis_deg: float,
                  fov_deg: float) -> "SeparableStray | None":
    """Stray light in e- per pixel over the exposure (its separable factors): a linear gradient and an exponential glow rising
    toward the Sun's side.

    ``sun_image_dir``: unit (d col, d row) toward the Sun's projection; the glow is
    ``stray_glow_e_s`` at the Sun-side edge when the Sun is at the field's edge and falls
    as (half-FOV / off-axis angle)^2 beyond it (a point-source transmittance of the
    baffle's simplest form); ``stray_glow_scale`` is its e-folding length in image widths.
    """
    if (sensor.stray_gradient_e_s <= 0 and sensor.stray_glow_e_s <= 0) or sun_image_dir is None:
        return None
    ux, uy = sun_image_dir
    c = _centred_grid(width)
    # t = c_x ux + c_y uy: -0.5..0.5 across the image toward the Sun (edge at 0.5); both terms separate in x and y
    half = fov_deg / 2.0
    falloff = min(1.0, (half / max(sun_offaxis_deg, 1e-6)) ** 2)
    g, b = sensor.stray_gradient_e_s * sensor.exposure_s, sensor.stray_glow_e_s * falloff * sensor.exposure_s
    return SeparableStray.of(g * c * ux, g * (c * uy + 0.5), b * np.exp((c * ux - 0.5) / sensor.stray_glow_scale),
                            np.exp(c * uy / sensor.stray_glow_scale))


def stray_light(sensor: Sensor, width: int, sun_image_dir: tuple[float, float] | None, sun_offaxis_deg: float,
                fov_deg: float) -> np.ndarray | None:
    """:func:`stray_factors`' map (W, W) float32, e- per pixel over the exposure, or None."""
    factors = stray_factors(sensor, width, sun_image_dir, sun_offaxis_deg, fov_deg)
    return None if factors is None else factors.dense()


@dataclass(frozen=True)
class SeparableStray:
    """Stray light (H, W) in e-, max(glow_y[y] glow_x[x] + grad_x[x] + grad_y[y], 0) in float32 (in that order), as its factors.

    Floored at 0: light is not negative, and the seed rig's gradient (:func:`stray_factors`,
    ``t + 0.5``) falls below 0 in the far corner when the Sun is off the image's axes.

    What :func:`stray_factors` gives; :func:`starnav.sensor.pipeline.apply_sensor`'s compiled pass makes the map and
    the frame's background maps from it in one pass, :meth:`dense` the map alone.
    """

    grad_x: np.ndarray
    grad_y: np.ndarray
    glow_x: np.ndarray
    glow_y: np.ndarray

    @classmethod
    def of(cls, grad_x: np.ndarray, grad_y: np.ndarray, glow_x: np.ndarray, glow_y: np.ndarray) -> "SeparableStray":
        """The factors in float32."""
        return cls(*(np.ascontiguousarray(f, dtype=np.float32) for f in (grad_x, grad_y, glow_x, glow_y)))

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W)."""
        return self.glow_y.size, self.glow_x.size

    def dense(self) -> np.ndarray:
        """The (H, W) float32 map."""
        return _separable_stray(self.grad_x, self.grad_y, self.glow_x, self.glow_y)

    def at(self, idx: np.ndarray) -> np.ndarray:
        """The map's float32 values at flat indices (the same operations as :meth:`dense`'s)."""
        y, x = np.divmod(np.asarray(idx, dtype=np.int64), self.glow_x.size)
        v = self.glow_y[y] * self.glow_x[x]
        v += self.grad_x[x]
        v += self.grad_y[y]
        return np.maximum(v, np.float32(0.0), out=v)

    def bound(self) -> float:
        """An upper bound of the map, from the factors: max glow_y x max glow_x + max grad_x + max grad_y, and a margin.

        The glow factors are not negative (exponentials), so this is at least the exact map's
        maximum; the margin, 1e-6 of the terms' magnitudes, covers the float32 rounding of the
        map's three operations (each at most 2^-24 of those magnitudes).  Not below 0, as the map.
        """
        glow = float(self.glow_y.max()) * float(self.glow_x.max())
        top = glow + float(self.grad_x.max()) + float(self.grad_y.max())
        return max(top + 1e-6 * (glow + float(np.abs(self.grad_x).max()) + float(np.abs(self.grad_y).max())), 0.0)


def _separable_stray(grad_x: np.ndarray, grad_y: np.ndarray, glow_x: np.ndarray, glow_y: np.ndarray) -> np.ndarray:
    """float32 (H, W) map max(grad_y[y] + grad_x[x] + glow_y[y] glow_x[x], 0) (stray light: a linear gradient plus an exponential
    glow, not negative).

    In float32, (glow_y glow_x + grad_x) + grad_y: one compiled pass where the kernels run, the same values.
    """
    if jit.enabled():
        out = np.empty((glow_y.size, glow_x.size), dtype=np.float32)
        kernels.kernel("separable_stray")(grad_x.astype(np.float32), grad_y.astype(np.float32), glow_x.astype(np.float32),
                                          glow_y.astype(np.float32), out)
        return out
    out = np.multiply.outer(glow_y.astype(np.float32), glow_x.astype(np.float32))
    out += grad_x.astype(np.float32)[None, :]
    out += grad_y.astype(np.float32)[:, None]
    return np.maximum(out, np.float32(0.0), out=out)


def stray_factors_for(sensor: Sensor, camera: Any, sun_image_dir: tuple[float, float] | None,
                      sun_offaxis_deg: float) -> SeparableStray | None:
    """Stray light (H, W) in e- per pixel over the exposure of one rig camera (its separable factors): a gradient and a glow
    toward the Sun's side.

    ``t`` = (pixel centre's offset from the image centre . Sun direction) / W.  The gradient
    rises linearly from 0 at the far edge to ``stray_gradient_e_s`` at the Sun-side edge (the
    extreme values of t over the image, so a diagonal Sun never drives it negative); the glow
    is ``stray_glow_e_s`` x falloff x exp((t - t_max) / ``stray_glow_scale``), the scale in
    image widths, the falloff (half-field toward the Sun / off-axis angle)^2 capped at 1 with
    the half-field atan(hypot(u_x tan(hfov/2), u_y tan(vfov/2))).  (The seed rig's
    :func:`stray_light` has the gradient ``t + 0.5``, which agrees with this one for a Sun along
    an image axis.)
    """
    if (sensor.stray_gradient_e_s <= 0 and sensor.stray_glow_e_s <= 0) or sun_image_dir is None:
        return None
    ux, uy = sun_image_dir
    w, h = camera.width, camera.height
    tx = ((np.arange(w, dtype=np.float64) + 0.5) - w / 2.0) / w * ux  # t = tx[x] + ty[y]
    ty = ((np.arange(h, dtype=np.float64) + 0.5) - h / 2.0) / w * uy
    lo_x, lo_y, hi_x, hi_y = float(tx.min()), float(ty.min()), float(tx.max()), float(ty.max())
    span = max((hi_x + hi_y) - (lo_x + lo_y), 1e-12)
    half = math.degrees(math.atan(math.hypot(ux * math.tan(math.radians(camera.hfov_deg) / 2.0),
                                             uy * math.tan(math.radians(camera.vfov_deg) / 2.0))))
    falloff = min(1.0, (half / max(sun_offaxis_deg, 1e-6)) ** 2)
    g, b = sensor.stray_gradient_e_s * sensor.exposure_s, sensor.stray_glow_e_s * falloff * sensor.exposure_s
    return SeparableStray.of(g * (tx - lo_x) / span, g * (ty - lo_y) / span, b * np.exp((tx - hi_x) / sensor.stray_glow_scale),
                            np.exp((ty - hi_y) / sensor.stray_glow_scale))


def stray_light_for(sensor: Sensor, camera: Any, sun_image_dir: tuple[float, float] | None,
                    sun_offaxis_deg: float) -> np.ndarray | None:
    """:func:`stray_factors_for`' map (H, W) float32, e- per pixel over the exposure, or None."""
    factors = stray_factors_for(sensor, camera, sun_image_dir, sun_offaxis_deg)
    return None if factors is None else factors.dense()
