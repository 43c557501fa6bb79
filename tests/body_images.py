"""Synthetic images of sunlit bodies, made independently of starnav (for tests/test_body_centre.py and bench/bench_body_centre.py).

A Lambert sphere is sampled on a fine grid of points (1/100 of the radius apart, or 1/32 px, the
finer), each point's brightness computed here from the geometry (the normal ``n = (u, v, z)``
against the Sun ``(sin a, 0, cos a)``), and each point drawn as a pixel-integrated Gaussian
with scipy's ``erf``.  Nothing from ``starnav`` is used, so the tests check the product's model,
its phase formula and its pixel convention (pixel (c, r) covers [c, c + 1) x [r, r + 1)) against
an independent computation.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import erf


def _axis_matrix(size: int, positions: np.ndarray, sigma: float) -> np.ndarray:
    """(size, n): share of a unit Gaussian at each position on each pixel [p, p + 1)."""
    edges = np.arange(size + 1, dtype=np.float64)
    return np.diff(0.5 * erf((edges[:, None] - positions[None, :]) / (math.sqrt(2.0) * sigma)), axis=0)


def lambert_samples(radius: float, phase: float, limb_angle: float) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (px) of a fine square grid over the disc and each sample's Lambert brightness (rows, cols)."""
    h = min(radius / 100.0, 1.0 / 32.0)
    n = int(math.ceil(2.0 * radius / h))
    h = 2.0 * radius / n
    x = (np.arange(n) + 0.5) * h - radius
    cc, rr = np.meshgrid(x, x)
    dc, dr = math.cos(limb_angle), math.sin(limb_angle)
    u = (cc * dc + rr * dr) / radius  # towards the bright limb
    v = (-cc * dr + rr * dc) / radius
    inside = u * u + v * v <= 1.0
    z = np.sqrt(np.clip(1.0 - u * u - v * v, 0.0, None))
    return x, np.where(inside, np.maximum(u * math.sin(phase) + z * math.cos(phase), 0.0), 0.0)


def numeric_light_offset(phase: float) -> float:
    """The centre of light's distance from the centre, towards the bright limb, in radii, by summing the samples."""
    x, b = lambert_samples(1.0, phase, 0.0)
    h = x[1] - x[0]
    fine = (np.arange(4 * len(x)) + 0.5) * (h / 4) - 1.0  # 4x finer than the image samples
    cc, rr = np.meshgrid(fine, fine)
    z = np.sqrt(np.clip(1.0 - cc * cc - rr * rr, 0.0, None))
    bf = np.where(cc * cc + rr * rr <= 1.0, np.maximum(cc * math.sin(phase) + z * math.cos(phase), 0.0), 0.0)
    return float((bf * cc).sum() / bf.sum())


def disc_image(size: int, col: float, row: float, radius: float, phase: float, limb_angle: float, flux: float,
               sigma: float = 0.8, height: int | None = None) -> np.ndarray:
    """(height, size) image of a Lambert sphere centred (figure) at (col, row) px, total signal ``flux``, PSF ``sigma``."""
    height = size if height is None else height
    if radius <= 0.0:
        return point_image(size, col, row, flux, sigma, height)
    x, b = lambert_samples(radius, phase, limb_angle)
    b = b * (flux / b.sum())
    return _axis_matrix(height, row + x, sigma) @ b @ _axis_matrix(size, col + x, sigma).T


def point_image(size: int, col: float, row: float, flux: float, sigma: float = 0.8, height: int | None = None) -> np.ndarray:
    """(height, size) image of a point source at (col, row) px (a pixel-integrated Gaussian, as the renderer draws one)."""
    height = size if height is None else height
    return flux * np.outer(_axis_matrix(height, np.array([row]), sigma)[:, 0], _axis_matrix(size, np.array([col]), sigma)[:, 0])


def point_at_light(size: int, col: float, row: float, radius: float, phase: float, limb_angle: float, flux: float,
                   sigma: float = 0.8) -> np.ndarray:
    """An unresolved body as the renderer draws it: a point at its centre of light (the offset by :func:`numeric_light_offset`)."""
    k = numeric_light_offset(phase) * radius
    return point_image(size, col + k * math.cos(limb_angle), row + k * math.sin(limb_angle), flux, sigma)


def camera_body_image(cam, attitude: np.ndarray, unit: np.ndarray, angular_radius: float, to_sun: np.ndarray, flux: float,
                      sigma: float = 0.8, sub: int = 16, spacing_px: float = 0.04) -> np.ndarray:
    """(H, W) image of a Lambert sphere as camera ``cam`` sees it anywhere in its field (off axis, through its lens).

    Independent of starnav's body code: the sphere's tangent plane at ``unit`` is sampled
    ``spacing_px`` apart within ``tan(angular_radius)``, each sample's brightness computed here
    and weighted by its solid angle, the samples placed by ``cam.project`` (the label geometry),
    summed on a grid ``sub`` times finer than the pixels, blurred by the Gaussian PSF
    (scipy.ndimage) and summed back to pixels.
    """
    from scipy.ndimage import gaussian_filter

    unit = np.asarray(unit, dtype=np.float64) / np.linalg.norm(unit)
    s = np.asarray(to_sun, dtype=np.float64) / np.linalg.norm(to_sun)
    b = s - (s @ unit) * unit
    b /= np.linalg.norm(b)
    p = np.cross(unit, b)
    phase = math.acos(float(np.clip(-(unit @ s), -1.0, 1.0)))
    t = math.tan(angular_radius)
    n = int(math.ceil(2.0 * t * max(cam.fx, cam.fy) / spacing_px))
    g = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    uu, vv = np.meshgrid(g, g)
    inside = uu * uu + vv * vv <= 1.0
    uu, vv = uu[inside], vv[inside]
    z = np.sqrt(np.clip(1.0 - uu * uu - vv * vv, 0.0, None))
    w = np.maximum(uu * math.sin(phase) + z * math.cos(phase), 0.0) * (1.0 + (t * uu) ** 2 + (t * vv) ** 2) ** -1.5
    d = unit + t * (uu[:, None] * b + vv[:, None] * p)
    col, row, _ = cam.project(d / np.linalg.norm(d, axis=1, keepdims=True), attitude)
    width, height = cam.width, cam.height
    fc, fr = np.floor(col * sub).astype(np.int64), np.floor(row * sub).astype(np.int64)
    ok = (fc >= 0) & (fc < width * sub) & (fr >= 0) & (fr < height * sub)
    fine = np.bincount(fr[ok] * width * sub + fc[ok], weights=w[ok], minlength=width * height * sub * sub)
    fine = gaussian_filter(fine.reshape(height * sub, width * sub), sigma * sub, mode="constant", truncate=6.0)
    return fine.reshape(height, sub, width, sub).sum(axis=(1, 3)) * (flux / w.sum())
