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


CRESCENT_STEPS = 8.0
"""A crescent (phase beyond 90 deg) is sampled with at least this many points across its width, (1 + cos a) radii."""


DISC_MAX_POINTS = 60000
"""A larger disc (only the Sun, close) is sampled more coarsely: its interior is saturated many times over."""


def disc_points(cam: CameraModel, attitude: np.ndarray, unit: np.ndarray, radius_rad: float, flux: float,
                margin: float, to_sun: np.ndarray | None = None, phase_rad: float = 0.0, with_rho: bool = False,
                step_px: float = DISC_STEP_PX) -> tuple[np.ndarray, ...]:
    """(col, row, flux) of sample points filling a disc of angular radius ``radius_rad``.

    Points on a square grid in the tangent plane at ``unit`` within ``tan(radius)``, each
    weighted by its solid angle, so their fluxes sum to ``flux``; only those that land
    within ``margin`` px of the image are returned.  With ``to_sun`` (the body's unit vector to
    the Sun) the disc is a Lambert sphere at phase ``phase_rad``: each point also weighted by
    :func:`starnav.sky.phase.lambert_brightness` at its disc coordinates (``u`` along
    :func:`starnav.sky.phase.bright_limb_direction`, in units of ``tan(radius)``), so the dark side
    is black and the terminator drawn; the fluxes still sum to ``flux`` (the magnitude holds the phase).
    Without it: uniformly bright.  ``with_rho``: also each point's distance from the centre in the
    tangent plane, in units of ``tan(radius)`` (a fourth array).  ``step_px``: the grid's spacing in px.
    """
    t = math.tan(min(radius_rad, math.radians(89.0)))
    f = max(cam.fx, cam.fy)
    step = step_px / f
    if to_sun is not None and phase_rad > math.pi / 2:  # a crescent (1 + cos a) radii wide: CRESCENT_STEPS points across
        step = min(step, t * (1.0 + math.cos(phase_rad)) / CRESCENT_STEPS)
    if (2 * t / step) ** 2 > DISC_MAX_POINTS * 4 / math.pi:
        step = 2 * t / math.sqrt(DISC_MAX_POINTS * 4 / math.pi)
    k = int(math.ceil(t / step))
    grid = (np.arange(-k, k + 1) + 0.0) * step
    a, b = np.meshgrid(grid, grid)
    keep = a * a + b * b <= t * t
    if not keep.any():
        a, b, keep = np.zeros(1), np.zeros(1), np.ones(1, dtype=bool)
    a, b = a[keep], b[keep]
    rho = np.sqrt(a * a + b * b) / t
    helper = np.array([1.0, 0.0, 0.0]) if abs(unit[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(unit, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(unit, e1)
    dirs = unit[None, :] + a[:, None] * e1[None, :] + b[:, None] * e2[None, :]
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    weight = (1.0 + a * a + b * b) ** -1.5  # solid angle of a tangent-plane cell
    if to_sun is not None:
        from starnav.sky.phase import bright_limb_direction, lambert_brightness

        limb = bright_limb_direction(unit, to_sun)
        across = np.cross(unit, limb)
        u = (a * float(e1 @ limb) + b * float(e2 @ limb)) / t
        v = (a * float(e1 @ across) + b * float(e2 @ across)) / t
        lambert = weight * lambert_brightness(u, v, phase_rad)
        if lambert.sum() > 0.0:  # the dark side's points carry nothing: left out (phase 180 deg: the light spread uniformly)
            on = lambert > 0.0
            weight, dirs, rho = lambert[on], dirs[on], rho[on]
    weight *= flux / weight.sum()
    col, row, inside = cam.project(dirs, attitude, margin)
    if with_rho:
        return col[inside], row[inside], weight[inside], rho[inside]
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


BODY_FLOOR_FRACTION = 0.1
"""On the ideal path a body's stamp grows until the light it leaves out per pixel is below this fraction of the output's
quantisation noise at black (one code step at black / sqrt(12)): :func:`ideal_body_floor`."""


SATURATED_DISC_LEVEL = 1e3
"""A uniformly bright disc (the Sun) of at least this mean linear signal per pixel is saturated on every output (the ideal
images clip at 1.0, the sensors' full wells are about 1), so it is drawn at less cost: on a grid of SATURATED_DISC_STEP_PX,
and its points more than their grown stamp (+ 1.5 px) inside the limb over the stars' stamp; the little light that
cuts off there (<0.04%) lands inside the disc, on pixels saturated a thousand times over or more, and what reaches
beyond the limb is under the floor as for any body.  (The Sun's disc: most of a blinded frame's cost otherwise.)"""


SATURATED_DISC_STEP_PX = 0.5
"""Grid spacing in px of a saturated disc's points (0.625 sigma at sigma 0.8: a blurred sum of them is smooth to ~1e-22)."""


def ideal_body_floor(png16: bool = False, exr: bool = False) -> float:
    """The linear floor per pixel below which the ideal path may drop a body's PSF wing (:func:`body_stamp_radius`'s ``floor``).

    ``BODY_FLOOR_FRACTION`` of the quantisation noise at black of the finest output written: the
    sRGB PNG's first code step is ``1 / (12.92 (2^bits - 1))`` linear (8 bits by default, 16 with
    ``--png16``); the float32 EXR (``--exr``, written beside the PNG) holds values down to float
    precision, so its step is taken at full scale, ``2^-24`` (float32's spacing just below 1.0, the
    largest value it holds).  Noise of a uniform step: step / sqrt(12).
    """
    from starnav.io.imaging import rounding_sigma

    noise = 2.0 ** -24 / math.sqrt(12.0) if exr else float(rounding_sigma(0.0, 16 if png16 else 8))
    return BODY_FLOOR_FRACTION * noise


def render_bodies(renderer: Any, pose: Any, camera: str, floor: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The bodies' sparse image (flat indices, linear values (3, n)) in one camera of the reference renderer.

    :func:`draw_bodies` of the pose's :func:`starnav.sky.bodies.body_view` (cached for the last pose);
    ``floor`` defaults to :func:`ideal_body_floor` of the renderer's outputs.
    """
    cache = renderer.__dict__.setdefault("_body_views", {})
    key = (pose.index, pose.epoch_tdb, pose.x, pose.z, pose.y)
    if key not in cache:
        cache.clear()
        cache[key] = body_view(renderer.config, pose)
    pixels = renderer.__dict__.setdefault("_pixel_dirs", {})
    if floor is None:
        floor = ideal_body_floor(renderer.config.png16, renderer.config.exr)
    return draw_bodies(cache[key], renderer.rig.camera(camera), pose.attitude, renderer.sigma(camera), floor,
                       renderer.config.sun_exclusion_deg, pixels.setdefault(camera, {}))


def draw_bodies(view: BodyView, cam: CameraModel, attitude: np.ndarray, sigma: float, floor: float,
                exclusion_deg: float, cache: dict[str, Any] | None = None, points: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The sparse image (flat indices, linear values (3, n)) of the bodies of ``view`` in camera ``cam``.

    The bodies :func:`camera_bodies` draws: unresolved ones as point sources at their centre of
    light, resolved ones as PSF-blurred Lambert discs with their phase (:func:`disc_points`), each
    splatted over its own grown stamp (``CameraBody.stamp``), so that no more than ``floor`` per pixel
    of its light is left out; the Sun adds its glare (:func:`glare`).  ``cache``: a dict kept per
    camera between calls (its pixel directions, for the glare).  ``points`` False: the resolved discs and
    the glare only (what Blender shows on its screen, :func:`camera_screen`).
    """
    from starnav.render.psf import splat_sparse, stamp_radius

    w, h = cam.width, cam.height
    groups: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]] = {}
    for body in camera_bodies(view, cam, attitude, sigma, floor):
        if not points and not body.resolved:
            continue
        margin = body.stamp + 1.0
        if body.resolved:
            radius_px = math.tan(body.angular_radius) * max(cam.fx, cam.fy)
            saturated = body.to_sun is None and body.flux / (math.pi * radius_px**2) >= SATURATED_DISC_LEVEL  # the Sun
            c, r, f, rho = disc_points(cam, attitude, body.unit, body.angular_radius, body.flux, margin, body.to_sun, body.phase_rad,
                                       with_rho=True, step_px=SATURATED_DISC_STEP_PX if saturated else DISC_STEP_PX)
            if saturated:  # its interior: the stars' stamp
                deep = rho * radius_px < radius_px - body.stamp - 1.5
                small = stamp_radius(sigma)
                groups.setdefault(small, []).append((c[deep], r[deep], f[deep], np.repeat(body.rgb[None, :], int(deep.sum()), axis=0)))
                c, r, f = c[~deep], r[~deep], f[~deep]
        else:
            c, r, _ = cam.project(body.light[None, :], attitude, margin)
            f = np.array([body.flux])
        groups.setdefault(body.stamp, []).append((c, r, f, np.repeat(body.rgb[None, :], len(c), axis=0)))
    lit = np.zeros(0, dtype=np.int64)
    values = np.zeros((3, 0))
    for stamp in sorted(groups):  # one splat per stamp size
        parts = groups[stamp]
        c = np.concatenate([p[0] for p in parts])
        if c.size:
            r, f, rgb = (np.concatenate([p[i] for p in parts]) for i in (1, 2, 3))
            lit, values = merge_lit(lit, values, *splat_sparse(c, r, f, rgb, w, sigma, height=h, radius=stamp, tails=True))
    if "sun" in view.names:
        k = view.index("sun")
        cache = {} if cache is None else cache
        if "pixels" not in cache:
            cache["pixels"] = PixelDirections(cam)
        halo = glare(cam, cache["pixels"], attitude, view.unit[k], float(view.angular_radius[k]), float(view.flux[k]),
                     exclusion_deg)
        if halo is not None:
            on = np.flatnonzero(halo >= 1e-6)
            lit, values = merge_lit(lit, values, on, halo[on][None, :] * view.rgb[k][:, None])
    return lit, values


@dataclass(frozen=True)
class CameraBody:
    """One body as one camera draws it: a point source like a star (``resolved`` False) or a blurred disc."""

    name: str
    unit: np.ndarray
    """Apparent unit direction of its centre (of figure), world frame (light time, and aberration when on)."""
    angular_radius: float
    """Radians."""
    flux: float
    """Total linear signal."""
    rgb: np.ndarray
    """Linear colour at unit luminance."""
    resolved: bool
    light: np.ndarray
    """Unit direction of its centre of light (:func:`starnav.sky.phase.centre_of_light`): where a point source is drawn."""
    stamp: int
    """Half-width in px of its splats (:func:`starnav.render.psf.body_stamp_radius` of its flux, or of a disc's light in a
    2x2 px patch at its brightest)."""
    to_sun: np.ndarray | None
    """Unit vector from the body to the Sun (None for the Sun itself: drawn uniformly bright)."""
    phase_rad: float
    """Phase angle (Sun-body-probe), radians."""


def camera_bodies(view: BodyView, cam: CameraModel, attitude: np.ndarray, sigma: float,
                  floor: float | None = None) -> list[CameraBody]:
    """The bodies of ``view`` that :func:`render_bodies` draws in camera ``cam``, with its classification and stamps.

    Unresolved (radius below ``RESOLVED_RADIUS_PX`` px): drawn when its centre of light projects
    within its grown stamp's margin (``stamp + 1`` px) of the image.  Resolved: drawn unless the disc
    is nowhere near the image (its limb beyond the half-diagonal plus that margin).  A probe inside a
    body draws nothing of it.  ``floor``: the linear signal per pixel below which a wing may be cut
    (default :func:`ideal_body_floor`, the default 8-bit PNG's).  (The Sun's glare: :func:`camera_glare`.)
    """
    from starnav.render.psf import body_stamp_radius
    from starnav.sky.phase import centre_of_light, lit_fraction

    floor = ideal_body_floor() if floor is None else float(floor)
    f_px = max(cam.fx, cam.fy)
    radius_px = view.angular_radius * f_px
    fwd = cam.axes(attitude)[2]
    to_sun_all = getattr(view, "to_sun", None)
    out = []
    for k, name in enumerate(view.names):
        if view.distance[k] * UNITS_KM <= RADIUS_KM[name]:
            continue
        unit = np.array(view.unit[k], dtype=np.float64)
        flux, radius = float(view.flux[k]), float(view.angular_radius[k])
        phase = math.radians(float(view.phase_deg[k]))
        to_sun = None if name == "sun" or to_sun_all is None else np.array(to_sun_all[k], dtype=np.float64)
        resolved = bool(radius_px[k] >= RESOLVED_RADIUS_PX)
        if resolved:
            # the disc's light in a 2x2 px patch at its brightest (a pixel beyond every point's stamp gets wings from a
            # half-plane of points): a Lambert disc's mean brightness is 2/3 lit_fraction of its peak (at most 1)
            mean = flux / (math.pi * float(radius_px[k]) ** 2)
            peak = mean if to_sun is None else mean * 1.5 / max(lit_fraction(phase), 1e-3)
            stamp = body_stamp_radius(sigma, 4.0 * peak, floor)
            light = unit
            off = math.acos(max(-1.0, min(1.0, float(fwd @ unit))))
            if off - radius > math.atan(cam.half_diagonal_tan) + (stamp + 1.0) / cam.fx + 0.05:
                continue
        else:
            stamp = body_stamp_radius(sigma, flux, floor)
            light = unit if to_sun is None else centre_of_light(unit, to_sun, radius, phase)
            if not cam.project(light[None, :], attitude, stamp + 1.0)[2][0]:
                continue
        out.append(CameraBody(name=name, unit=unit, angular_radius=radius, flux=flux,
                              rgb=np.array(view.rgb[k], dtype=np.float64), resolved=resolved, light=light, stamp=stamp,
                              to_sun=to_sun, phase_rad=phase))
    return out


def camera_screen(view: BodyView, cam: CameraModel, attitude: np.ndarray, sigma: float, floor: float, exclusion_deg: float,
                  cache: dict[str, Any] | None = None) -> np.ndarray | None:
    """The resolved discs (with their phase) and the Sun's glare as :func:`draw_bodies` draws them: linear (H, W, 3), row 0 at
    the top, or None where there are none (the image Blender shows on its screen in front of the camera)."""
    lit, values = draw_bodies(view, cam, attitude, sigma, floor, exclusion_deg, cache, points=False)
    if lit.size == 0:
        return None
    planes = np.zeros((3, cam.width * cam.height))
    planes[:, lit] = values
    return planes.T.reshape(cam.height, cam.width, 3)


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
