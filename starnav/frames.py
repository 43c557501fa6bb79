"""Frames, the probe body and its two pinhole cameras: the single source of truth.

Everything that places a star on an image goes through this module: the reference
renderer, the Blender scene, the observability report and the tests.  Pure numpy,
so Blender's bundled Python can import it.

World frame (default, ``frame="ecliptic"``): heliocentric ecliptic J2000,
right-handed.  X toward the vernal equinox, Y toward ecliptic longitude 90 deg,
Z toward the north ecliptic pole.  ``frame="equatorial"`` (the seed preset) uses
ICRS/J2000 equatorial axes instead: Z toward the north celestial pole.

Labels keep the seed's Y-up naming: a probe at label ``(x, z, y)`` sits at world
``X = x, Y = z, Z = y``.  Units are 1e6 km.

Probe body: ``b3 = +Z``, ``b1 = (cos yaw, sin yaw, 0)`` (yaw counter-clockwise seen
from the north), ``b2 = b3 x b1``.  Camera ``top`` looks along ``+b3``, camera
``bottom`` along ``-b3``.  Both images have up ``= +b1``; top image right ``= +b2``,
bottom image right ``= -b2``.  Each is a proper (unmirrored) camera:
``right x up = -forward``, as for a real camera seen from behind its sensor.

Pinhole model: square images of ``W`` px and field of view ``F`` on both axes,
``f = (W/2) / tan(F/2)``.  A direction ``d`` lands at column
``W/2 + f (d.right)/(d.fwd)`` and row ``W/2 - f (d.up)/(d.fwd)``; pixel ``(c, r)``
covers ``[c, c+1) x [r, r+1)``, so the centre of the top-left pixel is (0.5, 0.5).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

OBLIQUITY_J2000_DEG = 23.4392911
"""Obliquity of the ecliptic at J2000.0 (IAU 1976 value used by Hipparcos)."""

UNITS_KM = 1.0e6
"""One scene/label unit in km."""

KM_PER_PARSEC = 3.0856775814913673e13
PARSEC_UNITS = KM_PER_PARSEC / UNITS_KM
"""One parsec in scene units (1e6 km)."""

FRAMES = ("ecliptic", "equatorial")
CAMERAS = ("top", "bottom")

Frame = Literal["ecliptic", "equatorial"]
Camera = Literal["top", "bottom"]


def radec_to_equatorial(ra_rad: np.ndarray, dec_rad: np.ndarray) -> np.ndarray:
    """Unit vectors (N, 3) in the right-handed equatorial frame from RA/Dec in radians."""
    ra = np.asarray(ra_rad, dtype=np.float64)
    dec = np.asarray(dec_rad, dtype=np.float64)
    cd = np.cos(dec)
    return np.stack([cd * np.cos(ra), cd * np.sin(ra), np.sin(dec)], axis=-1)


def equatorial_to_ecliptic_matrix(obliquity_deg: float = OBLIQUITY_J2000_DEG) -> np.ndarray:
    """Rotation matrix taking equatorial J2000 vectors to ecliptic J2000 vectors."""
    e = np.radians(obliquity_deg)
    c, s = np.cos(e), np.sin(e)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def star_unit_vectors(ra_rad: np.ndarray, dec_rad: np.ndarray, frame: Frame = "ecliptic") -> np.ndarray:
    """Unit vectors (N, 3) toward stars in the chosen world frame."""
    eq = radec_to_equatorial(ra_rad, dec_rad)
    if frame == "equatorial":
        return eq
    if frame == "ecliptic":
        return eq @ equatorial_to_ecliptic_matrix().T
    raise ValueError(f"unknown frame {frame!r}; expected one of {FRAMES}")


def ecliptic_lonlat(unit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ecliptic longitude in [0, 360) and latitude in degrees from ecliptic unit vectors."""
    u = np.asarray(unit, dtype=np.float64)
    lon = np.degrees(np.arctan2(u[..., 1], u[..., 0])) % 360.0
    lat = np.degrees(np.arcsin(np.clip(u[..., 2], -1.0, 1.0)))
    return lon, lat


def label_to_world(x: float, z: float, y: float) -> np.ndarray:
    """World position (X, Y, Z) of a probe at the seed-style label (x, z, y)."""
    return np.array([x, z, y], dtype=np.float64)


def body_axes(yaw_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Probe body axes b1, b2, b3 in world coordinates for a yaw in degrees."""
    a = np.radians(yaw_deg)
    b1 = np.array([np.cos(a), np.sin(a), 0.0])
    b3 = np.array([0.0, 0.0, 1.0])
    b2 = np.cross(b3, b1)
    return b1, b2, b3


def camera_axes(yaw_deg: float, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, forward) unit vectors in world coordinates for one probe camera."""
    b1, b2, b3 = body_axes(yaw_deg)
    if camera == "top":
        return b2, b1, b3
    if camera == "bottom":
        return -b2, b1, -b3
    raise ValueError(f"unknown camera {camera!r}; expected one of {CAMERAS}")


def camera_rotation(yaw_deg: float, camera: Camera) -> np.ndarray:
    """3x3 matrix whose rows are the camera's right, up and forward axes (world to camera)."""
    return np.stack(camera_axes(yaw_deg, camera))


def focal_length_px(resolution: int, fov_deg: float) -> float:
    """Pinhole focal length in pixels for a square image of ``resolution`` px and a full FOV."""
    return (resolution / 2.0) / np.tan(np.radians(fov_deg) / 2.0)


def apparent_directions(star_unit: np.ndarray, star_distance: np.ndarray | float, position: np.ndarray) -> np.ndarray:
    """Unit directions (N, 3) from a probe at ``position`` to stars at ``distance * unit``.

    ``star_distance`` is in scene units (1e6 km): one radius for every star (the
    seed's sphere) or each star's own distance.
    """
    d = np.asarray(star_distance, dtype=np.float64)
    if d.ndim == 1:
        d = d[:, None]
    v = d * np.asarray(star_unit, dtype=np.float64) - np.asarray(position, dtype=np.float64)[None, :]
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def project(
    directions: np.ndarray, yaw_deg: float, camera: Camera, resolution: int, fov_deg: float, margin: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel coordinates (col, row) of directions in one camera, and a mask of those in the image.

    ``col`` and ``row`` are continuous; the mask keeps directions in front of the
    camera that land inside ``[-margin, W + margin)`` on both axes.
    """
    right, up, fwd = camera_axes(yaw_deg, camera)
    d = np.asarray(directions, dtype=np.float64)
    dr, du, df = d @ right, d @ up, d @ fwd
    f = focal_length_px(resolution, fov_deg)
    half = resolution / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        col = half + f * dr / df
        row = half - f * du / df
    lo, hi = -margin, resolution + margin
    inside = (df > 0) & (col >= lo) & (col < hi) & (row >= lo) & (row < hi)
    return col, row, inside


def unproject(col: np.ndarray, row: np.ndarray, yaw_deg: float, camera: Camera, resolution: int, fov_deg: float) -> np.ndarray:
    """World unit directions (N, 3) seen at pixel coordinates (col, row) of one camera."""
    right, up, fwd = camera_axes(yaw_deg, camera)
    f = focal_length_px(resolution, fov_deg)
    half = resolution / 2.0
    a = (np.asarray(col, dtype=np.float64) - half) / f
    b = (half - np.asarray(row, dtype=np.float64)) / f
    v = a[..., None] * right + b[..., None] * up + fwd
    return v / np.linalg.norm(v, axis=-1, keepdims=True)
