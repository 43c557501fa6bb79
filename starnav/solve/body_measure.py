"""The pose solver's body centres: each associated body measured in its image by :func:`measure_body`.

The detector's blob centroid is a body's centre of light, biased by its phase (up to 0.88 of its radius
towards the Sun), by a saturated core and by a neighbour's light.  :class:`BodyMeasurer` gives the solver
each body's centre of figure instead, with its covariance, from the image and the body's predicted geometry
(apparent radius, phase angle, bright limb's direction, neighbours), cached per sample.

Pure numpy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from starnav.geometry.frames import CameraModel
from starnav.io.imaging import LUMA, srgb_encode
from starnav.solve.body_centre import BodyCentre, Neighbour, measure_body
from starnav.solve.body_geometry import ProjectedBody, project_body

SATURATION_LEVEL = 0.999
"""Linear level at or above which a decoded pixel is clipped (the solver's full-scale test)."""
NEIGHBOUR_PX = 12.0
"""Bodies predicted within this many px (plus both radii) of a body are fitted with it."""
NOISE_FLOOR = 1e-7
"""Smallest per-pixel noise (linear) given to the fit (a float EXR without noise)."""
NOISE_SUBSAMPLE = 4
"""The background's robust sigma is estimated on every NOISE_SUBSAMPLE-th row and column."""


def quantisation_sigma(linear: np.ndarray, bits: int | None) -> np.ndarray:
    """Per-pixel 1-sigma (linear) of rounding an sRGB-encoded value to ``bits`` bits (None: float, no rounding).

    A uniform rounding error of one code has sigma ``1 / sqrt(12)`` code; in linear light it scales by
    the sRGB decoding's slope at the pixel's value.
    """
    if bits is None:
        return np.full(np.shape(linear), NOISE_FLOOR)
    s = srgb_encode(np.clip(linear, 0.0, 1.0))
    slope = np.where(s <= 0.04045, 1.0 / 12.92, 2.4 / 1.055 * ((s + 0.055) / 1.055) ** 1.4)
    return slope / ((2**bits - 1) * math.sqrt(12.0))


def background_sigma(plane: np.ndarray) -> float:
    """Robust per-pixel sigma of an image's background (1.4826 MAD of a subsampled plane)."""
    sub = np.asarray(plane[::NOISE_SUBSAMPLE, ::NOISE_SUBSAMPLE], dtype=np.float64)
    sub = sub[np.isfinite(sub)]
    if not sub.size:
        return 0.0
    return float(1.4826 * np.median(np.abs(sub - np.median(sub))))


@dataclass(frozen=True)
class PredictedBody:
    """One body where the fit predicts it in one camera: its index in the view, pixel (centre of figure), radius px."""

    index: int
    col: float
    row: float
    radius_px: float


class BodyMeasurer:
    """One sample's body centres: luminance planes, noise maps and measurements, computed once per camera and body."""

    def __init__(self, images: Mapping[str, np.ndarray], bits: int | None):
        self.images = images
        self.bits = bits
        self._planes: dict[str, np.ndarray] = {}
        self._noise: dict[str, np.ndarray] = {}
        self._cache: dict[tuple, BodyCentre] = {}

    def plane(self, camera: str) -> np.ndarray:
        """The camera's image as one linear luminance plane."""
        if camera not in self._planes:
            image = np.asarray(self.images[camera], dtype=np.float64)
            self._planes[camera] = image @ LUMA if image.ndim == 3 else image
        return self._planes[camera]

    def noise(self, camera: str) -> np.ndarray:
        """Per-pixel noise 1-sigma of the camera's plane: its rounding, and its background's scatter (a sensor's)."""
        if camera not in self._noise:
            plane = self.plane(camera)
            q = quantisation_sigma(plane, self.bits)
            self._noise[camera] = np.maximum(np.sqrt(q * q + background_sigma(plane) ** 2), NOISE_FLOOR)
        return self._noise[camera]

    def measure(self, camera: str, cam: CameraModel, attitude: np.ndarray, view, body: PredictedBody, guess: tuple[float, float],
                psf_sigma: float, neighbours: list[PredictedBody]) -> BodyCentre:
        """The centre of figure of ``body`` (predicted by the fit) near ``guess`` in the camera's image, cached.

        ``view``: the bodies' :class:`~starnav.sky.bodies.BodyView` (directions, radii, ``to_sun``); each disc is laid
        out through the camera model (:func:`~starnav.solve.body_geometry.project_body`); ``neighbours``: the other
        bodies predicted in this camera (those near it are fitted jointly).
        """
        near = [n for n in neighbours if n.index != body.index
                and math.hypot(n.col - body.col, n.row - body.row) < NEIGHBOUR_PX + n.radius_px + body.radius_px]
        key = (camera, body.index, round(guess[0], 1), round(guess[1], 1), tuple(sorted(n.index for n in near)))
        if key not in self._cache:
            main = self._projected(cam, attitude, view, body.index)
            others = []
            for n in near:
                p = self._projected(cam, attitude, view, n.index)
                others.append(Neighbour(col=n.col + guess[0] - body.col, row=n.row + guess[1] - body.row, radius_px=p.radius_px,
                                        phase_rad=p.phase_rad, limb_dir=p.limb_dir, shape=p.shape))
            self._cache[key] = measure_body(self.plane(camera), guess[0], guess[1], main.radius_px, main.phase_rad, main.limb_dir,
                                            psf_sigma, SATURATION_LEVEL, self.noise(camera), others, shape=main.shape)
        return self._cache[key]

    @staticmethod
    def _projected(cam: CameraModel, attitude: np.ndarray, view, index: int) -> ProjectedBody:
        """One body's disc in the camera (the Sun's direction from the view's ``to_sun``)."""
        to_sun = view.to_sun[index] if view.to_sun is not None else -np.asarray(view.unit[index])
        return project_body(cam, attitude, view.unit[index], float(view.angular_radius[index]), to_sun)


def centre_sigma(centre: BodyCentre) -> float:
    """One per-axis 1-sigma (px) for the fit from a centre's 2x2 covariance: the square root of its largest eigenvalue."""
    cov = np.asarray(centre.cov, dtype=np.float64)
    if not np.all(np.isfinite(cov)):
        return math.inf
    return float(math.sqrt(max(float(np.linalg.eigvalsh(0.5 * (cov + cov.T)).max()), 0.0)))
