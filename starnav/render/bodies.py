"""Drawing the Sun, Moon and planets: discs, point sources and the Sun's glare in a camera's pixels."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from starnav.geometry.frames import UNITS_KM, CameraModel
from starnav.sky.bodies import RADIUS_KM, RESOLVED_RADIUS_PX, SUN_GLARE_FRACTION, BodyView, body_view

DISC_STEP_PX = 0.25
"""Spacing of a resolved disc's sample points in px (finer than the PSF: the blurred disc is smooth)."""


DISC_MAX_POINTS = 60000
"""A larger disc (only the Sun, close) is sampled more coarsely: its interior is saturated many times over."""


def disc_points(cam: CameraModel, attitude: np.ndarray, unit: np.ndarray, radius_rad: float, flux: float,
                margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(col, row, flux) of sample points filling a uniformly bright disc of angular radius ``radius_rad``.

    Points on a square grid in the tangent plane at ``unit`` within ``tan(radius)``, each
    weighted by its solid angle, so their fluxes sum to ``flux``; only those that land
    within ``margin`` px of the image are returned.
    """
    t = math.tan(min(radius_rad, math.radians(89.0)))
    f = max(cam.fx, cam.fy)
    step = DISC_STEP_PX / f
    if (2 * t / step) ** 2 > DISC_MAX_POINTS * 4 / math.pi:
        step = 2 * t / math.sqrt(DISC_MAX_POINTS * 4 / math.pi)
    k = int(math.ceil(t / step))
    grid = (np.arange(-k, k + 1) + 0.0) * step
    a, b = np.meshgrid(grid, grid)
    keep = a * a + b * b <= t * t
    if not keep.any():
        a, b, keep = np.zeros(1), np.zeros(1), np.ones(1, dtype=bool)
    a, b = a[keep], b[keep]
    helper = np.array([1.0, 0.0, 0.0]) if abs(unit[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(unit, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(unit, e1)
    dirs = unit[None, :] + a[:, None] * e1[None, :] + b[:, None] * e2[None, :]
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    weight = (1.0 + a * a + b * b) ** -1.5  # solid angle of a tangent-plane cell
    weight *= flux / weight.sum()
    col, row, inside = cam.project(dirs, attitude, margin)
    return col[inside], row[inside], weight[inside]


class PixelDirections:
    """Unit directions of every pixel centre of one camera in its own (right, up, forward) frame, cached."""

    def __init__(self, cam: CameraModel):
        cols, rows = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
        xd = (cols.ravel() - cam.width / 2.0) / cam.fx
        yd = (rows.ravel() - cam.height / 2.0) / cam.fy
        x, y = cam.undistort(xd, yd)
        v = np.stack([x, -y, np.ones_like(x)], axis=1)
        self.vectors = v / np.linalg.norm(v, axis=1, keepdims=True)
        self.max_off_axis = float(np.arccos(self.vectors[:, 2].min()))


def glare(cam: CameraModel, pixels: PixelDirections, attitude: np.ndarray, sun_unit: np.ndarray, sun_radius_rad: float,
          sun_flux: float, exclusion_deg: float) -> np.ndarray | None:
    """The glare halo's linear signal per pixel (W * H,), or None when it stays below 1e-6 everywhere.

    Only a camera flagged sun_in_view (boresight within ``exclusion_deg`` of the Sun's limb) has
    glare: beyond it the baffle is taken to reject the Sun's light entirely.
    """
    local = cam.axes(attitude) @ sun_unit  # the Sun in the camera frame
    off_axis = math.acos(max(-1.0, min(1.0, float(local[2]))))
    if math.degrees(off_axis - sun_radius_rad) >= exclusion_deg:
        return None
    theta_min = max(off_axis - pixels.max_off_axis, sun_radius_rad)
    pix_sr = 1.0 / (cam.fx * cam.fy)
    scale = SUN_GLARE_FRACTION * sun_flux * sun_radius_rad / (2.0 * math.pi) * pix_sr
    if scale / theta_min**3 < 1e-6:
        return None
    theta = np.arccos(np.clip(pixels.vectors @ local, -1.0, 1.0))
    return scale / np.maximum(theta, sun_radius_rad) ** 3


def merge_lit(lit_a: np.ndarray, values_a: np.ndarray, lit_b: np.ndarray, values_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sum of two sparse images (distinct flat indices, values (C, n), the same C planes) as one."""
    if lit_b.size == 0:
        return lit_a, values_a
    if lit_a.size == 0:
        return lit_b, values_b
    lit, where = np.unique(np.concatenate([lit_a, lit_b]), return_inverse=True)
    both = np.concatenate([values_a, values_b], axis=1)
    values = np.stack([np.bincount(where, weights=both[ch], minlength=lit.size) for ch in range(both.shape[0])])
    return lit, values


def render_bodies(renderer: Any, pose: Any, camera: str) -> tuple[np.ndarray, np.ndarray]:
    """The bodies' sparse image (flat indices, linear values (3, n)) in one camera of the reference renderer.

    Unresolved bodies are splatted exactly like stars; resolved ones as PSF-blurred
    uniform discs (:func:`disc_points`); the Sun adds its glare (:func:`glare`).
    """
    from starnav.render.psf import splat_sparse, stamp_radius

    cache = renderer.__dict__.setdefault("_body_views", {})
    key = (pose.index, pose.epoch_tdb, pose.x, pose.z, pose.y)
    if key not in cache:
        cache.clear()
        cache[key] = body_view(renderer.config, pose)
    view = cache[key]
    cam = renderer.rig.camera(camera)
    sigma = renderer.sigma(camera)
    w, h = cam.width, cam.height
    margin = stamp_radius(sigma) + 1.0
    att = pose.attitude
    cols, rows, fluxes, rgbs = [], [], [], []
    col, row, inside = cam.project(view.unit, att, margin)
    radius_px = view.angular_radius * max(cam.fx, cam.fy)
    for k in range(len(view.names)):
        if view.distance[k] * UNITS_KM <= RADIUS_KM[view.names[k]]:
            continue  # a probe inside a body (never drawn by the samplers' ranges but for the Sun's core): not drawn
        if radius_px[k] < RESOLVED_RADIUS_PX:
            if inside[k]:
                cols.append(col[k:k + 1]), rows.append(row[k:k + 1]), fluxes.append(view.flux[k:k + 1])
                rgbs.append(view.rgb[k:k + 1])
            continue
        off = math.acos(max(-1.0, min(1.0, float(cam.axes(att)[2] @ view.unit[k]))))
        if off - view.angular_radius[k] > math.atan(cam.half_diagonal_tan) + margin / cam.fx + 0.05:
            continue  # the disc is nowhere near the image
        c, r, f = disc_points(cam, att, view.unit[k], float(view.angular_radius[k]), float(view.flux[k]), margin)
        cols.append(c), rows.append(r), fluxes.append(f), rgbs.append(np.repeat(view.rgb[k:k + 1], len(c), axis=0))
    lit = np.zeros(0, dtype=np.int64)
    values = np.zeros((3, 0))
    if cols:
        c, r = np.concatenate(cols), np.concatenate(rows)
        if c.size:
            lit, values = splat_sparse(c, r, np.concatenate(fluxes), np.concatenate(rgbs), w, sigma, height=h)
    if "sun" in view.names:
        k = view.index("sun")
        pixels = renderer.__dict__.setdefault("_pixel_dirs", {})
        if camera not in pixels:
            pixels[camera] = PixelDirections(cam)
        halo = glare(cam, pixels[camera], att, view.unit[k], float(view.angular_radius[k]), float(view.flux[k]),
                     renderer.config.sun_exclusion_deg)
        if halo is not None:
            on = np.flatnonzero(halo >= 1e-6)
            lit, values = merge_lit(lit, values, on, halo[on][None, :] * view.rgb[k][:, None])
    return lit, values


@dataclass(frozen=True)
class CameraBody:
    """One body as one camera draws it: a point source like a star (``resolved`` False) or a blurred disc."""

    name: str
    unit: np.ndarray
    """Apparent unit direction, world frame (light time, and aberration when on)."""
    angular_radius: float
    """Radians."""
    flux: float
    """Total linear signal."""
    rgb: np.ndarray
    """Linear colour at unit luminance."""
    resolved: bool


def camera_bodies(view: BodyView, cam: CameraModel, attitude: np.ndarray, sigma: float) -> list[CameraBody]:
    """The bodies of ``view`` that :func:`render_bodies` draws in camera ``cam``, with its classification.

    Unresolved (radius below ``RESOLVED_RADIUS_PX`` px): drawn when it projects within the
    PSF stamp's margin of the image.  Resolved: drawn unless the disc is nowhere near the
    image.  A probe inside a body draws nothing of it.  (The Sun's glare: :func:`camera_glare`.)
    """
    from starnav.render.psf import stamp_radius

    margin = stamp_radius(sigma) + 1.0
    inside = cam.project(view.unit, attitude, margin)[2]
    radius_px = view.angular_radius * max(cam.fx, cam.fy)
    fwd = cam.axes(attitude)[2]
    out = []
    for k, name in enumerate(view.names):
        if view.distance[k] * UNITS_KM <= RADIUS_KM[name]:
            continue
        resolved = bool(radius_px[k] >= RESOLVED_RADIUS_PX)
        if not resolved and not inside[k]:
            continue
        if resolved:
            off = math.acos(max(-1.0, min(1.0, float(fwd @ view.unit[k]))))
            if off - view.angular_radius[k] > math.atan(cam.half_diagonal_tan) + margin / cam.fx + 0.05:
                continue
        out.append(CameraBody(name=name, unit=np.array(view.unit[k], dtype=np.float64),
                              angular_radius=float(view.angular_radius[k]), flux=float(view.flux[k]),
                              rgb=np.array(view.rgb[k], dtype=np.float64), resolved=resolved))
    return out


DISC_PROFILE_SAMPLES = 256
"""Radial samples of :func:`disc_profile`'s table."""


def disc_profile(radius_px: float, sigma_px: float, samples: int = DISC_PROFILE_SAMPLES) -> tuple[float, np.ndarray, float]:
    """The radial profile of a disc of unit surface brightness and radius ``radius_px`` blurred by a Gaussian of ``sigma_px``.

    Returns ``(r_max, values, integral)``: ``values[i]`` at ``r = (i + 0.5) r_max / samples`` px
    from the centre, ``r_max = radius_px + stamp_radius(sigma_px) + 1`` (the reference's reach: its
    disc points are splatted over stamps of that half-width), the last value 0, and ``integral`` the
    table's image integral ``sum 2 pi r P(r) dr`` in px^2 (about ``pi radius_px^2``), by which a
    total flux is divided to give the surface brightness.  Exact up to quadrature: ``P(r)`` is the
    Gaussian's mass over the disc, ``int g(x - r) erf(sqrt(R^2 - x^2) / (sigma sqrt 2)) dx`` over
    ``x = R sin t``.
    """
    from starnav.render.psf import erf, stamp_radius

    R, s = float(radius_px), float(sigma_px)
    r_max = R + stamp_radius(s) + 1.0
    dr = r_max / samples
    r = (np.arange(samples) + 0.5) * dr
    m = 512
    t = (np.arange(m) + 0.5) / m * math.pi - math.pi / 2.0
    x = R * np.sin(t)
    chord = R * np.cos(t)
    dx = R * np.cos(t) * (math.pi / m)
    g = np.exp(-((x[None, :] - r[:, None]) ** 2) / (2.0 * s * s)) / (math.sqrt(2.0 * math.pi) * s)
    values = (g * erf(chord / (math.sqrt(2.0) * s))[None, :] * dx[None, :]).sum(axis=1)
    values[-1] = 0.0
    integral = float((values * 2.0 * math.pi * r).sum() * dr)
    return r_max, values, integral


def camera_glare(view: BodyView, cam: CameraModel, attitude: np.ndarray, exclusion_deg: float,
                 pixels: PixelDirections | None = None) -> np.ndarray | None:
    """The Sun's glare in one camera as :func:`render_bodies` adds it: linear (H, W, 3) (row 0 at the top), or None.

    :func:`glare` itself, kept where it reaches 1e-6 (the reference's rule) and tinted by the Sun's colour.
    """
    if "sun" not in view.names:
        return None
    k = view.index("sun")
    pixels = PixelDirections(cam) if pixels is None else pixels
    halo = glare(cam, pixels, attitude, view.unit[k], float(view.angular_radius[k]), float(view.flux[k]), exclusion_deg)
    if halo is None:
        return None
    halo = np.where(halo >= 1e-6, halo, 0.0)
    return (halo[:, None] * view.rgb[k][None, :]).reshape(cam.height, cam.width, 3)
