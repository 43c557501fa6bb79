"""The image of a sunlit body in a window of pixels: a Lambert disc (or a point at its centre of light), PSF-blurred, pixel-integrated.

The model :mod:`starnav.solve.body_centre` fits.  A body is described on a *subgrid* of points
fixed to its centre of figure (offsets in px along the image's columns and rows, and each point's
share of the light): a Lambert sphere with its terminator (:func:`starnav.sky.phase.lambert_brightness`)
averaged over each subgrid cell, or, below ``RESOLVED_RADIUS_PX`` (where the renderer draws a body
as a point source), one point at the centre of light.  Each subgrid point is then drawn with the
renderer's pixel-integrated Gaussian PSF, so the window's image is the separable product
``A_rows @ D @ A_cols.T`` and its derivatives in the centre are exact (analytic).

Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from starnav.render.psf import erf
from starnav.sky.bodies import RESOLVED_RADIUS_PX
from starnav.sky.phase import centre_of_light_offset, lambert_brightness

POINT_RADIUS_PX = RESOLVED_RADIUS_PX
"""Below this radius (px) the body is modelled as one point at its centre of light, as the renderer draws it."""
SUBGRID_STEP_PX = 0.25
"""Largest spacing of a disc's subgrid in px (a third of the PSF sigma: the blurred model is smooth)."""
SUBGRID_FINE_STEP_PX = 0.1
"""The subgrid's spacing for a saturated body, whose fit rests on the far wings alone."""
SUBGRID_MIN_CELLS = 40
"""Fewest subgrid cells across a disc (small discs: finer than 0.25 px, so that a thin crescent's light sits where it is)."""
SUBGRID_OVERSAMPLE = 4
"""Brightness samples per subgrid cell and axis (the limb's edge is averaged over each cell)."""
SUBGRID_LARGE_CELLS = 80
"""A disc more than this many cells across (radius > 10 px) is sampled twice per cell and axis (its limb is long and smooth)."""


@dataclass(frozen=True)
class Subgrid:
    """A body's light on points fixed to its centre of figure: ``weight[i, j]`` at (``dcol[j]``, ``drow[i]``) px, summing to 1."""

    dcol: np.ndarray
    drow: np.ndarray
    weight: np.ndarray
    step: float = 0.0
    """The cells' width in px (0: one point)."""


def limb_frame(limb_dir: np.ndarray | tuple[float, float]) -> np.ndarray:
    """The unit (col, row) vector towards the bright limb (a zero vector gives (1, 0): no preferred side)."""
    d = np.asarray(limb_dir, dtype=np.float64).reshape(2)
    n = float(np.hypot(d[0], d[1]))
    return np.array([1.0, 0.0]) if not np.isfinite(n) or n < 1e-12 else d / n


class DiscShape:
    """How a body's disc lies on the pixels, around the image of its centre.

    :meth:`to_disc` maps pixel offsets (from the image of the body's centre) to disc
    coordinates (u towards the bright limb, v across, in body radii) and each point's share of
    light per pixel area (relative); :meth:`from_disc` maps disc coordinates back to pixel
    offsets; ``half_col``/``half_row`` bound the disc's image.  This base class is a circle of
    ``radius_px`` lit towards ``limb_dir`` (the on-axis image; :mod:`starnav.solve.body_geometry`
    gives a camera's exact projection off axis).
    """

    def __init__(self, radius_px: float, limb_dir: np.ndarray | tuple[float, float] = (1.0, 0.0)):
        self.radius_px = float(radius_px)
        self.limb = limb_frame(limb_dir)
        self.half_col = self.half_row = self.radius_px

    def to_disc(self, dcol: np.ndarray, drow: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | float]:
        """(u, v, relative light per pixel area) at pixel offsets (dcol, drow)."""
        d, r = self.limb, max(self.radius_px, 1e-300)
        return (dcol * d[0] + drow * d[1]) / r, (-dcol * d[1] + drow * d[0]) / r, 1.0

    def from_disc(self, u: float, v: float) -> tuple[float, float]:
        """Pixel offset of disc coordinates (u, v) (body radii)."""
        d, r = self.limb, self.radius_px
        return r * (u * d[0] - v * d[1]), r * (u * d[1] + v * d[0])

    def disc_grid(self, key: tuple, fc: np.ndarray, fr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | float]:
        """:meth:`to_disc` on a subgrid's sample points, kept for the same ``key`` (the phase's and limb's responses reuse it)."""
        cache = self.__dict__.setdefault("_grids", {})
        if key not in cache:
            if len(cache) >= 2:
                cache.clear()
            cache[key] = self.to_disc(fc, fr)
        return cache[key]


class RotatedShape(DiscShape):
    """A shape whose bright limb is turned by ``angle`` rad (the response to an error of the limb's direction)."""

    def __init__(self, base: DiscShape, angle: float):
        self.base, self.c, self.s = base, math.cos(angle), math.sin(angle)
        self.radius_px, self.half_col, self.half_row = base.radius_px, base.half_col, base.half_row

    def to_disc(self, dcol, drow):
        u, v, w = self.base.to_disc(dcol, drow)
        return self.c * u + self.s * v, -self.s * u + self.c * v, w

    def from_disc(self, u, v):
        return self.base.from_disc(self.c * u - self.s * v, self.s * u + self.c * v)

    def disc_grid(self, key, fc, fr):
        u, v, w = self.base.disc_grid(key, fc, fr)
        return self.c * u + self.s * v, -self.s * u + self.c * v, w


def body_subgrid(radius_px: float, phase_rad: float, shape: DiscShape | np.ndarray | tuple[float, float],
                 fine: bool = False) -> Subgrid:
    """The body's light as a :class:`Subgrid`: a Lambert disc of ``radius_px`` at phase ``phase_rad``, laid out by ``shape``.

    ``shape``: a :class:`DiscShape`, or the bright limb's (col, row) direction for a circle.
    Below ``POINT_RADIUS_PX`` the body is one point at its centre of light
    (``centre_of_light_offset(phase)`` radii towards the bright limb), as the renderer draws it.
    A disc with no lit pixel (phase 180 deg) falls back to that point too.  ``fine``: cells
    ``SUBGRID_FINE_STEP_PX`` apart instead of ``SUBGRID_STEP_PX``.
    """
    if not isinstance(shape, DiscShape):
        shape = DiscShape(radius_px, shape)
    r = float(radius_px)
    if r < POINT_RADIUS_PX:
        return point_subgrid(phase_rad, shape)
    spacing = SUBGRID_FINE_STEP_PX if fine else SUBGRID_STEP_PX
    axes = []
    for half in (shape.half_col, shape.half_row):
        m = max(SUBGRID_MIN_CELLS, int(math.ceil(2.0 * half / spacing)))
        axes.append((m, 2.0 * half / m, half))
    step = min(a[1] for a in axes)
    axes = [(int(math.ceil(2.0 * half / step)), half) for _, _, half in axes]
    q = SUBGRID_OVERSAMPLE if max(a[0] for a in axes) <= SUBGRID_LARGE_CELLS else 2
    centres = [(np.arange(m) + 0.5) * step - 0.5 * m * step for m, _ in axes]
    fine_c, fine_r = (((np.arange(m * q) + 0.5) * (step / q) - 0.5 * m * step) for m, _ in axes)
    fc, fr = np.meshgrid(fine_c, fine_r)  # fc along columns, fr along rows
    u, v, w = shape.disc_grid((axes[0][0], axes[1][0], step, q), fc, fr)
    b = (lambert_brightness(u, v, phase_rad) * w).reshape(axes[1][0], q, axes[0][0], q).sum(axis=(1, 3))
    total = float(b.sum())
    if total <= 0.0:
        return point_subgrid(phase_rad, shape)
    return Subgrid(dcol=centres[0], drow=centres[1], weight=b / total, step=step)


def point_subgrid(phase_rad: float, shape: DiscShape) -> Subgrid:
    """One point at the centre of light (``centre_of_light_offset(phase)`` radii towards the bright limb)."""
    dc, dr = shape.from_disc(centre_of_light_offset(phase_rad), 0.0)
    return Subgrid(dcol=np.array([float(dc)]), drow=np.array([float(dr)]), weight=np.ones((1, 1)))


def scaled(grid: Subgrid, factor: float) -> Subgrid:
    """The same light on a disc ``factor`` times larger (offsets scaled): the model's derivative in the radius."""
    return Subgrid(dcol=grid.dcol * factor, drow=grid.drow * factor, weight=grid.weight, step=grid.step * factor)


def pixel_matrix(first: int, count: int, centre: float, offsets: np.ndarray, sigma: float,
                 derivative: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Share ``A[i, j]`` of a unit Gaussian at ``centre + offsets[j]`` on pixel ``first + i`` ([p, p + 1)); and dA/dcentre."""
    edges = first + np.arange(count + 1, dtype=np.float64)
    t = (edges[:, None] - (centre + offsets)[None, :]) / sigma
    cdf = 0.5 * erf(t / math.sqrt(2.0))
    a = cdf[1:] - cdf[:-1]
    if not derivative:
        return a, None
    pdf = np.exp(-0.5 * t * t) / (sigma * math.sqrt(2.0 * math.pi))
    return a, -(pdf[1:] - pdf[:-1])


def window_model(grid: Subgrid, col: float, row: float, c0: int, r0: int, width: int, height: int, sigma: float,
                 derivative: bool = False) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Unit-flux image (height, width) of the body centred at (col, row) on pixels [c0, c0 + width) x [r0, r0 + height).

    Each subgrid point stands for its cell's light, so it is drawn with the PSF widened by the
    cell's own spread (``sigma^2 + step^2 / 12``: the same second moment as the cell drawn whole).
    With ``derivative``: also its derivatives in ``col`` and ``row`` (else None).
    """
    if grid.step > 0:
        sigma = math.sqrt(sigma * sigma + grid.step * grid.step / 12.0)
    ac, dac = pixel_matrix(c0, width, col, grid.dcol, sigma, derivative)
    ar, dar = pixel_matrix(r0, height, row, grid.drow, sigma, derivative)
    left = ar @ grid.weight
    model = left @ ac.T
    if not derivative:
        return model, None, None
    return model, left @ dac.T, dar @ (grid.weight @ ac.T)
