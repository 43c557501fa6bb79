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

from dataclasses import dataclass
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


def label_to_world(x: float, z: float, y: float) -> np.ndarray:
    """World position (X, Y, Z) of a probe at the seed-style label (x, z, y)."""
    return np.array([x, z, y], dtype=np.float64)


def body_axes(yaw_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Probe body axes b1, b2, b3 in world coordinates for a yaw in degrees."""
    a = np.radians(yaw_deg)
    c, s = float(np.cos(a)), float(np.sin(a))
    b1 = np.array([c, s, 0.0])
    b3 = np.array([0.0, 0.0, 1.0])
    # b2 = b3 x b1, written out with np.cross's own products (same bits, signed zeros included; np.cross is slow)
    b2 = np.array([0.0 * 0.0 - 1.0 * s, 1.0 * c - 0.0 * 0.0, 0.0 * s - 0.0 * c])
    return b1, b2, b3


def camera_axes(yaw_deg: float, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, forward) unit vectors in world coordinates for one probe camera."""
    b1, b2, b3 = body_axes(yaw_deg)
    if camera == "top":
        return b2, b1, b3
    if camera == "bottom":
        return -b2, b1, -b3
    raise ValueError(f"unknown camera {camera!r}; expected one of {CAMERAS}")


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


# ---------------------------------------------------------------------------------------------
# General probes: attitude as a rotation, camera rigs with any mount, size and lens, aberration.
# The functions above are the seed rig's special case (yaw-only attitude, cameras top/bottom).

SPEED_OF_LIGHT_KMS = 299792.458
"""Speed of light in km/s (velocities are in km/s, world frame)."""


def yaw_rotation(yaw_deg: float) -> np.ndarray:
    """Body-to-world rotation of a yaw-only attitude: columns b1, b2, b3 of :func:`body_axes`."""
    return np.stack(body_axes(yaw_deg), axis=1)


def nearest_yaw_deg(rotation: np.ndarray) -> float:
    """The yaw (deg, [0, 360)) of the yaw-only attitude closest to a body-to-world rotation (3x3).

    :func:`yaw_rotation` turns about world Z; the closest such rotation in the chordal
    (Frobenius) sense maximises trace(Rz(yaw)^T R) = (R00 + R11) cos(yaw) + (R10 - R01) sin(yaw).
    """
    r = np.asarray(rotation, dtype=np.float64)
    return float(np.degrees(np.arctan2(r[1, 0] - r[0, 1], r[0, 0] + r[1, 1])) % 360.0)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """3x3 rotation of a unit quaternion (w, x, y, z), scalar first, rotating body vectors into the world."""
    w, x, y, z = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(m: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method)."""
    m = np.asarray(m, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rotation_vector_matrix(r: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (axis times angle in radians; Rodrigues)."""
    r = np.asarray(r, dtype=np.float64)
    angle = float(np.linalg.norm(r))
    if angle < 1e-12:
        k = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
        return np.eye(3) + k
    k = r / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * (kx @ kx)


def aberrate(directions: np.ndarray, velocity_kms: np.ndarray | None) -> np.ndarray:
    """Directions seen by an observer moving at ``velocity_kms`` (world frame): relativistic stellar aberration.

    ``u' = (u / gamma + beta + (u . beta) beta / (1 + 1/gamma)) / (1 + u . beta)`` (SOFA's
    iauAb without light deflection), beta = v / c.  ``None`` or a zero velocity returns
    the directions unchanged (the same array).
    """
    if velocity_kms is None:
        return directions
    beta = np.asarray(velocity_kms, dtype=np.float64) / SPEED_OF_LIGHT_KMS
    b2 = float(beta @ beta)
    if b2 == 0.0:
        return directions
    inv_gamma = np.sqrt(1.0 - b2)
    u = np.asarray(directions, dtype=np.float64)
    ub = u @ beta
    out = (u * inv_gamma + beta[None, :] + (ub / (1.0 + inv_gamma))[:, None] * beta[None, :]) / (1.0 + ub)[:, None]
    return out / np.linalg.norm(out, axis=1, keepdims=True)


@dataclass(frozen=True)
class CameraModel:
    """One camera of a probe rig: its mount on the body, its image size, field of view, PSF and lens.

    ``mount`` rows are the camera's right, up and forward axes in body coordinates
    (a proper camera: right x up = -forward, so det(mount) = -1).  Pinhole focal
    lengths ``fx = (W/2)/tan(hfov/2)``, ``fy = (H/2)/tan(vfov/2)``; normalised image
    coordinates ``x = (d.right)/(d.fwd)``, ``y = -(d.up)/(d.fwd)`` (y down) pass
    through Brown-Conrady distortion ``(k1, k2, p1, p2)`` (OpenCV's convention), then
    ``col = W/2 + fx x_d``, ``row = H/2 + fy y_d``.
    """

    name: str
    mount: np.ndarray
    width: int
    height: int
    hfov_deg: float
    vfov_deg: float
    psf_sigma: float | None = None
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    @property
    def fx(self) -> float:
        """Horizontal focal length in px."""
        return focal_length_px(self.width, self.hfov_deg)

    @property
    def fy(self) -> float:
        """Vertical focal length in px."""
        return focal_length_px(self.height, self.vfov_deg)

    @property
    def distorted(self) -> bool:
        """Whether the lens has any distortion term."""
        return any((self.k1, self.k2, self.p1, self.p2))

    def axes(self, attitude: np.ndarray) -> np.ndarray:
        """Rows right, up, forward in world coordinates for a body-to-world ``attitude``."""
        return self.mount @ np.asarray(attitude, dtype=np.float64).T

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Brown-Conrady distorted normalised coordinates of undistorted (x, y)."""
        if not self.distorted:
            return x, y
        r2 = x * x + y * y
        radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
        xd = x * radial + 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
        yd = y * radial + self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
        return xd, yd

    def undistort(self, xd: np.ndarray, yd: np.ndarray, iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
        """Undistorted normalised coordinates of distorted (xd, yd), by fixed-point iteration."""
        if not self.distorted:
            return xd, yd
        x, y = np.array(xd, dtype=np.float64), np.array(yd, dtype=np.float64)
        for _ in range(iterations):
            r2 = x * x + y * y
            radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
            dx = 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
            dy = self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
            x, y = (xd - dx) / radial, (yd - dy) / radial
        return x, y

    def project(self, directions: np.ndarray, attitude: np.ndarray, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(col, row, inside) of world directions; ``inside`` keeps those in front within ``margin`` px of the image."""
        right, up, fwd = self.axes(attitude)
        d = np.asarray(directions, dtype=np.float64)
        dr, du, df = d @ right, d @ up, d @ fwd
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.distorted:
                xd, yd = self.distort(dr / df, -du / df)
                col = self.width / 2.0 + self.fx * xd
                row = self.height / 2.0 + self.fy * yd
            else:  # the seed's expression, operation for operation (pixel-identical renders)
                col = self.width / 2.0 + self.fx * dr / df
                row = self.height / 2.0 - self.fy * du / df
        inside = (df > 0) & (col >= -margin) & (col < self.width + margin) & (row >= -margin) & (row < self.height + margin)
        if self.distorted:  # the distortion polynomial folds back far outside the field: keep its valid part
            inside &= np.hypot(dr / np.where(df > 0, df, 1.0), du / np.where(df > 0, df, 1.0)) < 1.5 * self.half_diagonal_tan
        return col, row, inside

    @property
    def half_diagonal_tan(self) -> float:
        """tan of the half-diagonal field of view (undistorted)."""
        return float(np.hypot(self.width / 2.0 / self.fx, self.height / 2.0 / self.fy))

    def unproject(self, col: np.ndarray, row: np.ndarray, attitude: np.ndarray) -> np.ndarray:
        """World unit directions seen at pixel coordinates (col, row)."""
        right, up, fwd = self.axes(attitude)
        xd = (np.asarray(col, dtype=np.float64) - self.width / 2.0) / self.fx
        yd = (np.asarray(row, dtype=np.float64) - self.height / 2.0) / self.fy
        x, y = self.undistort(xd, yd)
        v = x[..., None] * right - y[..., None] * up + fwd
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def mount_from(forward: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Mount rows (right, up, forward) in body coordinates from a forward axis and an approximate up axis."""
    f = np.asarray(forward, dtype=np.float64)
    f = f / np.linalg.norm(f)
    u = np.asarray(up, dtype=np.float64)
    u = u - (u @ f) * f
    norm = np.linalg.norm(u)
    if norm < 1e-9:
        raise ValueError("up must not be parallel to forward")
    u = u / norm
    return np.stack([np.cross(f, u), u, f])


SEED_MOUNTS = {
    "top": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    "bottom": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
}
"""The seed rig's mounts, matching :func:`camera_axes` exactly (rows right, up, forward in body axes)."""
