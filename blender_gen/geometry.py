"""The Blender scene's geometry in pure numpy: camera matrices, star and body placement, sizes and emission.

Every direction and camera model comes from :mod:`starnav.geometry.frames`, :mod:`starnav.geometry.rigs`
and :mod:`starnav.sky.bodies`; nothing is re-derived here, and nothing here imports bpy (the
functions take and return numpy arrays and numbers, so they run without Blender).

* The cameras stay at the world origin.  Before each camera renders, the star mesh's
  vertices move to ``apparent_direction * RENDER_RADIUS``, the directions coming from
  ``sky.directions_from(pose.position, velocity)`` (the velocity only with
  ``--aberration``); so every preset (a 1000-unit sphere or Hipparcos distances of
  1e12 units) renders from one float32-safe geometry.
* A Blender camera's world matrix has columns ``right, up, -forward`` from
  ``CameraModel.axes(pose.attitude)`` (Blender cameras look down local -Z with +Y up):
  :func:`camera_matrix`.
* A camera that a square-pixel pinhole of focal ``fx`` cannot show exactly (Brown-Conrady
  distortion, or ``fy != fx``: :func:`needs_remap`) renders with every star moved to the
  direction whose pinhole projection is the star's true pixel: :func:`pinhole_directions`.
  Stars behind that camera or beyond the distortion polynomial's valid part are hidden.
* A star's quad is ``PROFILE_SIGMAS`` PSF sigmas wide on the camera's axis and shrinks by
  ``cos^1.5`` off axis (``cos`` to the boresight of the camera being rendered, or of a moved
  star's moved direction): a pinhole magnifies a solid angle by ``1 / cos^3``, so the star's
  image area, total signal and mean PSF width stay put (the PSF gets elongated radially by
  ``1 / cos``: 1.29 at the corner of a 60 degree image).
* A star's peak emission is ``flux / (2 pi s^2 (1 - e^-K))`` (:func:`star_radiance_scale`):
  the truncated Gaussian quad then records a total signal of exactly ``sky.flux``.
* Bodies (:func:`body_layout`): unresolved ones are Gaussian quads at ``POINT_RADIUS``, at their
  centre of light, as wide as the core's grown stamp (``CameraBody.stamp`` px) with the PSF's own
  sigma (:func:`body_quad_k`, :func:`body_radiance_scale`); the resolved discs (with their phase) and
  the Sun's glare are the core's per-pixel image on a screen at ``GLARE_DISTANCE``
  (:func:`glare_rgba`, :func:`glare_matrix`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from starnav.geometry.frames import CameraModel

RENDER_RADIUS = 100.0
"""Distance (Blender units) at which star emitters are placed around the camera rig."""

PROFILE_SIGMAS = 4.0
"""Each star quad's half-width, in units of the PSF sigma (the profile is cut there)."""

PROFILE_K = PROFILE_SIGMAS ** 2 / 2.0
"""exp(-PROFILE_K |q|^2), q the quad coordinate in units of its half-width r, is a Gaussian of sigma r / PROFILE_SIGMAS."""

POINT_RADIUS = 0.8 * RENDER_RADIUS
"""Distance (Blender units) of unresolved bodies' quads: in front of the star shell (they add up all the same)."""

GLARE_DISTANCE = 0.3 * RENDER_RADIUS
"""Distance (Blender units) of the screen of the glare and the resolved discs: in front of the stars and unresolved bodies,
which add over it.  (Behind the
star shell, or as the world, the glare does not show through the stars' quads in Cycles 5.0: measured.)"""

EMISSION_CAP = 1.0e4
"""Largest linear level a body's peak emission, a disc's surface brightness or the glare is given (the Sun's disc
is ~1e9; EEVEE renders in half floats, which end at 65504): the images clip at 1.0, so PNGs are the same as uncapped, and
EXRs hold at most this much there instead of the unclipped value."""

ATTRIBUTE = "star_emit"
"""Per-vertex attribute of a point mesh: linear RGB x peak emission, alpha 1 (FLOAT_COLOR)."""
RADIUS = "star_radius"
"""Per-vertex attribute: the quad's half-width in Blender units (FLOAT)."""
SHOW = "star_show"
"""Per-vertex attribute: whether the vertex gets a quad (BOOLEAN)."""
UV = "star_uv"
"""Per-corner attribute of the instanced quads: their (u, v) in [0, 1]^2 (FLOAT2)."""
PREFIX = "starnav"
"""Prefix of every datablock name the scene creates (``starnav_stars``, ``starnav_<camera>``, ...)."""


def star_radiance_scale(sigma_px: float) -> float:
    """Peak emission per unit of flux of a star whose image is a Gaussian of ``sigma_px`` px.

    The truncated Gaussian ``exp(-b^2 / 2 s^2)``, ``b <= PROFILE_SIGMAS s``, integrates
    to ``2 pi s^2 (1 - exp(-PROFILE_K))`` px.
    """
    return 1.0 / (2.0 * math.pi * sigma_px * sigma_px * (1.0 - math.exp(-PROFILE_K)))


def camera_matrix(axes: np.ndarray) -> np.ndarray:
    """4x4 world matrix of a Blender camera at the origin from rows right, up, forward: columns right, up, -forward."""
    right, up, fwd = np.asarray(axes, dtype=np.float64)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = right, up, -fwd
    return m


def needs_remap(cam: CameraModel) -> bool:
    """Whether a Blender pinhole (square pixels, focal ``fx``) cannot show the camera as it is: distortion or ``fy != fx``."""
    return cam.distorted or abs(cam.fy - cam.fx) > 1e-9 * cam.fx


def boresight_key(forward: np.ndarray) -> tuple[float, ...]:
    """The camera axis up to its sign: cameras looking along opposite directions share quad sizes."""
    f = np.asarray(forward, dtype=np.float64)
    f = f if f[int(np.argmax(np.abs(f)))] > 0 else -f
    return tuple(float(v) + 0.0 for v in f)


def pinhole_directions(cam: CameraModel, axes: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each direction moved to where a square-pixel pinhole of focal ``fx`` shows the camera model's pixel, and a validity mask.

    ``(x, y)`` the undistorted normalised coordinates, ``(x_d, y_d) = cam.distort(x, y)``:
    the moved direction is ``normalise(x_d right - (fy / fx) y_d up + forward)``.  Invalid:
    behind the camera, or beyond the distortion polynomial's valid part (the rule of
    ``CameraModel.project``).
    """
    right, up, fwd = axes
    d = np.asarray(directions, dtype=np.float64)
    dr, du, df = d @ right, d @ up, d @ fwd
    front = df > 0
    safe = np.where(front, df, 1.0)
    x, y = dr / safe, -du / safe
    valid = front & (np.hypot(x, y) < 1.5 * cam.half_diagonal_tan)
    xd, yd = cam.distort(x, y)
    yb = yd * (cam.fy / cam.fx)
    v = xd[:, None] * right[None, :] - yb[:, None] * up[None, :] + fwd[None, :]
    return v / np.linalg.norm(v, axis=1, keepdims=True), valid


def rho_axis(cam: CameraModel, sigma: float) -> float:
    """Angular half-width (rad, small-angle) of a star quad on the camera's axis: PROFILE_SIGMAS sigmas of its PSF."""
    return PROFILE_SIGMAS * sigma / cam.fx


def cull_cos(cam: CameraModel, sigma: float) -> float:
    """Cosine to the boresight below which a star cannot reach the image: its corner plus the PSF's reach (Blender's pinhole)."""
    f = cam.fx
    if cam.width == cam.height:
        corner = math.atan(math.sqrt(2.0) * (cam.width / 2.0) / f)  # the seed's expression
    else:
        corner = math.atan(math.hypot(cam.width / 2.0, cam.height / 2.0) / f)
    return math.cos(min(corner + rho_axis(cam, sigma) + 2.0 / f, math.pi / 2))


def star_emission(rgb: np.ndarray, flux: np.ndarray, sigma: float) -> np.ndarray:
    """Every star's RGBA emission (flat float32) for a PSF of ``sigma`` px: peak ``rgb x flux x star_radiance_scale``."""
    n = len(flux)
    radiance = star_radiance_scale(sigma)
    emit = np.concatenate([rgb * (flux * radiance)[:, None], np.ones((n, 1))], axis=1)
    return emit.astype(np.float32).ravel()


def star_geometry_key(cam: CameraModel, camera: str, axes: np.ndarray, dirs_key: Any, rho: float,
                      cull: float) -> tuple[Any, ...]:
    """What the star mesh's geometry for one camera depends on: equal keys, equal vertices, sizes and visibility.

    A pinhole camera's depends on its axis up to the sign only, so the seed's top and bottom share one.
    """
    if needs_remap(cam):
        return ("moved", dirs_key, camera, tuple(axes.ravel()), rho, cull)
    return ("plain", dirs_key, boresight_key(axes[2]), rho, cull)


def star_instances(cam: CameraModel, axes: np.ndarray, dirs: np.ndarray, rho: float,
                   cull: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The star mesh for one camera: vertex positions (float32, flat), quad half-widths (float32) and shown flags.

    A remapped camera's stars sit at their pinhole directions and are shown when valid and
    within ``cull`` of its boresight; a pinhole camera's at their directions, shown within ``cull``
    of its axis either way.
    """
    if needs_remap(cam):
        placed, valid = pinhole_directions(cam, axes, dirs)
        cos = placed @ axes[2]
        show = valid & (cos >= cull)
    else:
        placed = dirs
        cos = np.abs(dirs @ np.array(boresight_key(axes[2])))
        show = cos >= cull
    co = (placed * RENDER_RADIUS).astype(np.float32)
    # A pinhole magnifies a solid angle by 1 / cos^3 off axis: shrinking the quad by
    # cos^1.5 keeps every star's image area, hence its total signal and mean sigma.
    radius = RENDER_RADIUS * np.tan(rho * np.clip(cos, 0.0, 1.0) ** 1.5)
    return co.ravel(), radius.astype(np.float32), show


def body_quad_k(stamp_px: float, sigma_px: float) -> float:
    """The exponent K of an unresolved body's quad profile ``exp(-K |q|^2)``: a Gaussian of ``sigma_px`` cut at ``stamp_px``.

    On a quad of half-width ``stamp_px``, ``q`` in units of it: ``K = (stamp / sigma)^2 / 2`` (the stars' quads: PROFILE_K).
    """
    return 0.5 * (float(stamp_px) / float(sigma_px)) ** 2


def body_radiance_scale(sigma_px: float, k: float) -> float:
    """Peak emission per unit of flux of a Gaussian of ``sigma_px`` px cut at ``|q| = 1`` of a quad of exponent ``k``.

    The truncated Gaussian integrates to ``2 pi s^2 (1 - exp(-k))`` px (:func:`star_radiance_scale` at PROFILE_K).
    """
    return 1.0 / (2.0 * math.pi * sigma_px * sigma_px * (1.0 - math.exp(-k)))


def body_layout(drawn: list[Any], names: list[str], cam: CameraModel, axes: np.ndarray,
                sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The unresolved bodies one camera draws (starnav.render.bodies.camera_bodies) as point-mesh arrays.

    Returns ``(co, radius, show, emit)``: one vertex per name of ``names``, shown for an unresolved body:
    a Gaussian quad at ``POINT_RADIUS`` towards its centre of light (``CameraBody.light``), of
    half-width its grown stamp (``CameraBody.stamp`` px on the axis, shrunk by cos^1.5 off axis as
    the stars'), emission ``rgb x flux x body_radiance_scale`` (capped at EMISSION_CAP) and, in the
    alpha channel, its profile's exponent over the stars' (``body_quad_k / PROFILE_K``, read by
    :func:`blender_gen.materials.body_point_material`).  For a remapped camera each body moves to its
    pinhole direction (and is left out where that is invalid).  (Resolved bodies: the core's image on
    the screen, :func:`starnav.render.bodies.camera_screen`.)
    """
    n = len(names)
    co = np.zeros((n, 3), dtype=np.float32)
    radius = np.zeros(n, dtype=np.float32)
    show = np.zeros(n, dtype=bool)
    emit = np.zeros((n, 4), dtype=np.float32)
    f = cam.fx
    for body in drawn:
        if body.resolved:
            continue
        if needs_remap(cam):
            placed, valid = pinhole_directions(cam, axes, body.light[None, :])
            if not valid[0]:
                continue
            u = placed[0]
        else:
            u = body.light
        cos = float(np.clip(u @ axes[2], 0.0, 1.0))
        k = names.index(body.name)
        co[k] = u * POINT_RADIUS
        radius[k] = POINT_RADIUS * math.tan(body.stamp / f * cos ** 1.5)
        show[k] = True
        quad_k = body_quad_k(body.stamp, sigma)
        emit[k, :3] = body.rgb * min(body.flux * body_radiance_scale(sigma, quad_k), EMISSION_CAP)
        emit[k, 3] = quad_k / PROFILE_K
    return co.ravel(), radius, show, emit.ravel()


def glare_rgba(halo: np.ndarray, cam: CameraModel) -> np.ndarray:
    """The glare image (H, W, 3), row 0 at the top, as float32 RGBA rows from the bottom (Blender's order), capped."""
    rgba = np.ones((cam.height, cam.width, 4), dtype=np.float32)
    rgba[:, :, :3] = np.minimum(halo, EMISSION_CAP)[::-1]  # Blender images start at the bottom row
    return rgba


def glare_matrix(cam: CameraModel, axes: np.ndarray) -> np.ndarray:
    """World matrix of the glare screen (the unit quad [-1, 1]^2): a square at GLARE_DISTANCE on the boresight.

    It is larger than the view; window coordinates beyond [0, 1] fall outside the image.
    """
    half = GLARE_DISTANCE * min(1.5 * cam.half_diagonal_tan, 1e3)
    m = camera_matrix(axes)
    m[:3, 3] = axes[2] * GLARE_DISTANCE
    m[:3, 0] *= half
    m[:3, 1] *= half
    return m
