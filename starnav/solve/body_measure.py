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
from starnav.io.imaging import LUMA, rounding_sigma
from starnav.solve.body_centre import BodyCentre, Neighbour, measure_body
from starnav.solve.body_geometry import ProjectedBody, project_body

SATURATION_LEVEL = 0.999
"""Linear level at or above which a decoded pixel is clipped (the solver's full-scale test)."""
NEIGHBOUR_PX = 12.0
"""Bodies predicted within this many px (plus both radii) of a body are fitted with it."""
NOISE_FLOOR = 1e-7
"""Smallest per-pixel noise (linear) given to the fit (a float EXR without noise)."""
SATURATED_POINT_FLOOR_PX = 0.0
"""The model error added to a clipped point's covariance (measure_body's ``saturated_floor_px``): none, since starnav's
renderers draw a body under RESOLVED_RADIUS_PX as the fit's own model (a point at its centre of light, the same PSF).
Measured on seed-0 `solar` renders at 512 px (the tuning set): clipped points' error RMS 0.0006 px against a median
1-sigma of 0.0010 px; the default for true discs (0.002 px, and 0.04 px per px of radius for a point) made the solved
positions' normalised errors' RMS 0.32 (python bench/bench_solve_bodies.py --calibrate --seed 0)."""
SATURATED_DISC_FLOOR = 0.05
"""...and per px of radius for a clipped disc (radius of RESOLVED_RADIUS_PX or more): the renderer samples a disc on a
0.25 px grid (render.bodies.DISC_STEP_PX) and the fit on its own, and with the core clipped only the wings tell; a
0.58 px Venus at 81 deg phase with 45 clipped px was 0.032 px off at 2048 px (seed 31)."""
STAR_MASK_FLOOR = 1e-4
"""A catalogue star's pixels are left out of a body's fit where its PSF is above this (linear; a third of an 8-bit
code at black): the fit models the body alone, and a faint star in its wings would pull it."""
NOISE_SUBSAMPLE = 4
"""The background's robust sigma is estimated on every NOISE_SUBSAMPLE-th row and column."""


def quantisation_sigma(linear: np.ndarray, bits: int | None) -> np.ndarray:
    """Per-pixel 1-sigma (linear) of an image's rounding: :func:`~starnav.io.imaging.rounding_sigma` for an sRGB PNG of
    ``bits`` bits, NOISE_FLOOR for float images (None)."""
    if bits is None:
        return np.full(np.shape(linear), NOISE_FLOOR)
    return rounding_sigma(linear, bits)


def image_bits(config) -> int | None:
    """The bits of the images a dataset's solver reads: its PNGs' 8 or 16 (``--png16``), None for EXR or sensor frames."""
    return None if (config.exr or config.sensor != "ideal") else 16 if config.png16 else 8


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
        self._masked: set[str] = set()

    def plane(self, camera: str) -> np.ndarray:
        """The camera's image as one linear luminance plane; a pixel with any colour channel clipped reads as clipped.

        (A red planet's red channel clips first: its luminance then is below full scale but no longer its light.)
        """
        if camera not in self._planes:
            image = np.asarray(self.images[camera], dtype=np.float64)
            if image.ndim == 3:
                plane = image @ LUMA
                plane[image.max(axis=2) >= SATURATION_LEVEL] = 1.0
            else:
                plane = image.copy()
            self._planes[camera] = plane
        return self._planes[camera]

    def mask_stars(self, camera: str, col: np.ndarray, row: np.ndarray, flux: np.ndarray, psf_sigma: float) -> None:
        """Leave the pixels of catalogue stars (predicted at ``col``, ``row`` with ``flux``) out of the camera's fits (once)."""
        if camera in self._masked:
            return
        self._masked.add(camera)
        plane = self.plane(camera).copy()
        h, w = plane.shape
        peak = np.asarray(flux, dtype=np.float64) / (2.0 * math.pi * psf_sigma**2)
        reach = psf_sigma * np.sqrt(2.0 * np.log(np.maximum(peak / STAR_MASK_FLOOR, 1.0)))
        for c, r, rad in zip(col, row, reach):
            if rad <= 0:
                continue
            c0, c1 = max(int(c - rad), 0), min(int(c + rad) + 2, w)
            r0, r1 = max(int(r - rad), 0), min(int(r + rad) + 2, h)
            if c0 >= c1 or r0 >= r1:
                continue
            cc, rr = np.meshgrid(np.arange(c0, c1) + 0.5, np.arange(r0, r1) + 0.5)
            patch = plane[r0:r1, c0:c1]
            patch[np.hypot(cc - c, rr - r) <= rad] = np.nan
        self._planes[camera] = plane

    def noise(self, camera: str) -> np.ndarray:
        """Per-pixel noise 1-sigma of the camera's plane: each channel's rounding, and its background's scatter (a sensor's)."""
        if camera not in self._noise:
            image = np.asarray(self.images[camera], dtype=np.float64)
            if image.ndim == 3:
                q2 = sum((LUMA[ch] * quantisation_sigma(image[..., ch], self.bits)) ** 2 for ch in range(3))
            else:
                q2 = quantisation_sigma(image, self.bits) ** 2
            self._noise[camera] = np.maximum(np.sqrt(q2 + background_sigma(self.plane(camera)) ** 2), NOISE_FLOOR)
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
                                            psf_sigma, SATURATION_LEVEL, self.noise(camera), others, shape=main.shape,
                                            saturated_floor_px=saturated_floor(main.radius_px),
                                            censored_at=0.0 if self.bits is not None else None)
        return self._cache[key]

    @staticmethod
    def _projected(cam: CameraModel, attitude: np.ndarray, view, index: int) -> ProjectedBody:
        """One body's disc in the camera (the Sun's direction from the view's ``to_sun``)."""
        to_sun = view.to_sun[index] if view.to_sun is not None else -np.asarray(view.unit[index])
        return project_body(cam, attitude, view.unit[index], float(view.angular_radius[index]), to_sun)


def saturated_floor(radius_px: float) -> float:
    """The model-error floor (px per axis) added to a clipped body's covariance: a point's, or a disc's per px of radius."""
    from starnav.sky.bodies import RESOLVED_RADIUS_PX

    return SATURATED_DISC_FLOOR * radius_px if radius_px >= RESOLVED_RADIUS_PX else SATURATED_POINT_FLOOR_PX


def centre_sigma(centre: BodyCentre) -> float:
    """One per-axis 1-sigma (px) for the fit from a centre's 2x2 covariance: the RMS of its two axes, sqrt(trace / 2)."""
    cov = np.asarray(centre.cov, dtype=np.float64)
    if not np.all(np.isfinite(cov)):
        return math.inf
    return float(math.sqrt(max(0.5 * float(np.trace(cov)), 0.0)))
