"""Where a body's disc lies in one camera's pixels: the inputs of :func:`starnav.solve.body_centre.measure_body`.

Off the optical axis a pinhole camera stretches a small disc into an ellipse (by ``1/cos^2`` of the
angle from the axis radially and ``1/cos`` across at first order), shifts the image of its limb
from the image of its centre (second order) and tilts its brightness (the solid angle per pixel
falls as ``cos^3``).  At 30 deg off axis a disc of 20 px radius drawn as a circle would be
centred 0.5-1.5 px off.  :class:`CameraDiscShape` therefore maps pixels to the disc through the
camera model's own ``unproject``/``project`` (lens distortion included), so that the fitted
centre is the image of the body's centre direction, ``cam.project(unit)``, which is what the pose
solver predicts.  :func:`project_body` gives every input at once.  Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from starnav.sky.phase import bright_limb_direction
from starnav.solve.body_model import DiscShape

LIMB_SAMPLES = 64
"""Points round the limb projected to bound the disc's image."""


class CameraDiscShape(DiscShape):
    """A body's disc as ``cam`` images it at ``attitude``: offsets from ``cam.project(unit)`` to disc coordinates and back.

    The disc is the body's tangent plane at ``unit`` within ``tan(angular_radius)``, u towards
    the bright limb (:func:`starnav.sky.phase.bright_limb_direction`), as the renderer fills it;
    each point's light per pixel area scales with the solid angle of a pixel there: ``cos^3`` of
    its angle from the optical axis, over the lens distortion's own change of area.
    """

    def __init__(self, cam, attitude: np.ndarray, unit: np.ndarray, angular_radius: float, to_sun: np.ndarray):
        self.cam, self.attitude = cam, np.asarray(attitude, dtype=np.float64)
        self.unit = np.asarray(unit, dtype=np.float64) / np.linalg.norm(unit)
        self.e_b = bright_limb_direction(self.unit, np.asarray(to_sun, dtype=np.float64))
        self.e_p = np.cross(self.unit, self.e_b)
        self.tan = math.tan(float(angular_radius))
        self.fwd = cam.axes(self.attitude)[2]
        col, row, _ = cam.project(self.unit[None, :], self.attitude)
        self.col0, self.row0 = float(col[0]), float(row[0])
        self.radius_px = float(angular_radius) * max(cam.fx, cam.fy)
        phi = np.linspace(0.0, 2.0 * math.pi, LIMB_SAMPLES, endpoint=False)
        dc, dr = self.from_disc(np.cos(phi), np.sin(phi))
        self.half_col = float(np.max(np.abs(dc)))
        self.half_row = float(np.max(np.abs(dr)))
        self.w0 = 1.0
        self.w0 = float(np.mean(self.to_disc(np.zeros(1), np.zeros(1))[2]))

    def to_disc(self, dcol: np.ndarray, drow: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, relative light per pixel area) at pixel offsets from the image of the centre."""
        v = self.cam.unproject(self.col0 + np.asarray(dcol, dtype=np.float64), self.row0 + np.asarray(drow, dtype=np.float64),
                               self.attitude)
        den = np.maximum(v @ self.unit, 1e-12)
        cos = np.clip(v @ self.fwd, 1e-12, None)
        w = cos ** 3 / self.w0
        if self.cam.distorted:  # the lens's own change of area: per pixel, the solid angle over det d(distorted)/d(undistorted)
            right, up, _ = self.cam.axes(self.attitude)
            x, y = (v @ right) / cos, -(v @ up) / cos
            h = 1e-6
            x0, y0 = self.cam.distort(x, y)
            x1, y1 = self.cam.distort(x + h, y)
            x2, y2 = self.cam.distort(x, y + h)
            w = w / np.abs(((x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)) / (h * h))
        return (v @ self.e_b) / den / self.tan, (v @ self.e_p) / den / self.tan, w

    def from_disc(self, u, v):
        """Pixel offsets from the image of the centre of disc coordinates (u, v) (body radii; scalars or arrays)."""
        u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
        d = self.unit + self.tan * (u[..., None] * self.e_b + v[..., None] * self.e_p)
        col, row, _ = self.cam.project(d.reshape(-1, 3), self.attitude)
        dc, dr = col.reshape(u.shape) - self.col0, row.reshape(u.shape) - self.row0
        return (float(dc), float(dr)) if dc.ndim == 0 else (dc, dr)


@dataclass(frozen=True)
class ProjectedBody:
    """A body in one camera: the image of its centre (px), radius (px, the renderer's), phase, bright-limb direction, shape."""

    col: float
    row: float
    radius_px: float
    phase_rad: float
    limb_dir: tuple[float, float]
    shape: CameraDiscShape


def project_body(cam, attitude: np.ndarray, unit: np.ndarray, angular_radius: float, to_sun: np.ndarray) -> ProjectedBody:
    """Everything :func:`~starnav.solve.body_centre.measure_body` needs about a body, from the camera and the body's geometry.

    ``unit``: the apparent unit direction to the body (``BodyView.unit``); ``angular_radius``
    (rad, ``BodyView.angular_radius``); ``to_sun``: unit vector from the body to the Sun
    (``BodyView.to_sun``).  The phase angle is the angle Sun-body-probe.  Pass ``col``/``row``
    as the guess, and ``shape=`` the returned shape; the measured centre is then directly
    comparable with ``cam.project(unit)``.
    """
    shape = CameraDiscShape(cam, attitude, unit, angular_radius, to_sun)
    s = np.asarray(to_sun, dtype=np.float64)
    norm = float(np.linalg.norm(s))  # 0 for the Sun itself (its own light: not a Lambert sphere, phase 0 as a stand-in)
    phase = math.acos(float(np.clip(-(shape.unit @ s) / norm, -1.0, 1.0))) if norm > 1e-12 else 0.0
    dc, dr = shape.from_disc(1.0, 0.0)
    n = math.hypot(dc, dr)
    limb = (dc / n, dr / n) if n > 0 else (1.0, 0.0)
    return ProjectedBody(col=shape.col0, row=shape.row0, radius_px=shape.radius_px, phase_rad=phase, limb_dir=limb, shape=shape)
