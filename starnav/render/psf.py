"""PSF primitives: the pixel-integrated Gaussian, its stamp radius and the splats of point sources."""

from __future__ import annotations

import math

import numpy as np

_ERF_P = 0.3275911


_ERF_A = (0.254829592, -0.284496736, 1.421413741, -1.453152027, 1.061405429)


def erf(x: np.ndarray) -> np.ndarray:
    """Error function, vectorised (Abramowitz & Stegun 7.1.26, |error| < 1.5e-7), in float64.

    Evaluated in place, with the same operations in the same order as the textbook
    ``s * (1 - t (a0 + t (a1 + ...)) exp(-a * a))``, so the values are bit-identical to it.
    """
    x = np.asarray(x, dtype=np.float64)
    shape, x = x.shape, x.reshape(-1)
    a = np.abs(x)
    t = _ERF_P * a
    t += 1.0
    np.divide(1.0, t, out=t)
    poly = t * _ERF_A[4]
    for coeff in _ERF_A[3::-1]:  # Horner: t * (a0 + t * (a1 + ... + t * a4)), innermost first
        poly += coeff
        poly *= t
    g = np.negative(a)
    g *= a
    np.exp(g, out=g)
    poly *= g
    np.subtract(1.0, poly, out=poly)
    poly *= np.sign(x)
    return poly.reshape(shape)


def pixel_weights(centre: np.ndarray, sigma: float, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """First pixel index and (N, 2r+1) fractions of a 1-D Gaussian falling in each pixel near ``centre``."""
    first = np.floor(centre).astype(np.int64) - radius
    edges = first[:, None] + np.arange(2 * radius + 2)[None, :]
    cdf = 0.5 * (1.0 + erf((edges - centre[:, None]) / (math.sqrt(2.0) * sigma)))
    return first, np.diff(cdf, axis=1)


_ERFC_SERIES_TERMS = 60
_ERFC_FRACTION_TERMS = 160


def erfc(x: np.ndarray) -> np.ndarray:
    """Complementary error function in numpy, to relative precision (within 3e-13 of ``math.erfc`` for |x| < 25).

    Below |x| = 2: ``1 - erf`` from erf's Taylor series (60 terms); beyond: the continued fraction
    ``exp(-x^2) / (sqrt(pi) (x + (1/2) / (x + 1 / (x + (3/2) / (x + ...)))))``, 160 terms evaluated backwards.
    Numpy only (no scipy: Blender's own Python renders bodies too).
    """
    x = np.asarray(x, dtype=np.float64)
    a = np.abs(x)
    out = np.empty_like(a)
    small = a < 2.0
    if small.any():
        xs = a[small]
        x2 = xs * xs
        term = xs.copy()
        total = xs.copy()
        for n in range(1, _ERFC_SERIES_TERMS):
            term *= -x2 / n
            total += term / (2 * n + 1)
        out[small] = 1.0 - 2.0 / math.sqrt(math.pi) * total
    if not small.all():
        xb = a[~small]
        k = xb.copy()
        for n in range(_ERFC_FRACTION_TERMS, 0, -1):
            k = xb + (0.5 * n) / k
        out[~small] = np.exp(-xb * xb) / (math.sqrt(math.pi) * k)
    return np.where(x < 0.0, 2.0 - out, out)


def tail_pixel_weights(centre: np.ndarray, sigma: float, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`pixel_weights` accurate in the far wings: each fraction a difference of Gaussian tail masses (``erfc``).

    :func:`erf`'s absolute error (1.5e-7) is the stars' budget, but a wing pixel of a body of flux
    1e4 would carry 1e-3 of that error: here each pixel's fraction is the difference of the tails
    beyond its two edges on the side away from the centre (:func:`erfc`, relative
    precision), the central pixel one minus both tails.  For bodies' grown stamps.
    """
    first = np.floor(centre).astype(np.int64) - radius
    edges = first[:, None] + np.arange(2 * radius + 2)[None, :]
    x = (edges - centre[:, None]) / (math.sqrt(2.0) * sigma)
    tail = 0.5 * erfc(np.abs(x))  # mass beyond each edge, on the side away from the centre
    below = np.where(x <= 0.0, tail, 1.0 - tail)  # the cdf, for the central pixel
    left, right = x[:, :-1], x[:, 1:]
    frac = np.where(right <= 0.0, tail[:, 1:] - tail[:, :-1], np.where(left >= 0.0, tail[:, :-1] - tail[:, 1:],
                                                                        below[:, 1:] - below[:, :-1]))
    return first, frac


def stamp_radius(sigma: float) -> int:
    """Half-width in px of the stamp a star is splatted over (>= 3.5 sigma: >99.9% of the flux)."""
    return int(math.ceil(3.5 * sigma))


BODY_STAMP_MAX = 64
"""Largest half-width in px of a body's grown stamp (a PSF of sigma 0.8 px reaches a 1e-30 floor well within 10 px)."""


def body_stamp_radius(sigma: float, flux: float, floor: float) -> int:
    """Half-width in px of the stamp a body of total ``flux`` is splatted over: its light is cut only below ``floor``.

    The smallest ``R >= stamp_radius(sigma)`` with ``flux * erfc(R / (sigma sqrt 2)) / 2 <= floor``: every
    pixel left outside a stamp of half-width R lies beyond R px of the source along one axis, so it
    would hold at most the Gaussian's one-sided tail mass beyond R times the flux (``math.erfc``:
    accurate in the far tail, where ``1 - erf`` is not).  ``floor`` is a linear signal per pixel (the
    output's quantisation noise at black on the ideal path, 1 DN on the sensor path); capped at
    ``BODY_STAMP_MAX``.
    """
    if not floor > 0.0:
        raise ValueError(f"body stamp floor must be positive, got {floor!r}")
    r = stamp_radius(sigma)
    s = math.sqrt(2.0) * float(sigma)
    while r < BODY_STAMP_MAX and float(flux) * 0.5 * math.erfc(r / s) > floor:
        r += 1
    return r


def splat(
    col: np.ndarray, row: np.ndarray, flux: np.ndarray, rgb: np.ndarray, resolution: int, sigma: float
) -> np.ndarray:
    """Linear colour planes (3, W * W) of point sources at continuous (col, row) with Gaussian PSFs.

    Unclipped; row-major pixel order.  Stamp pixels outside the image are dropped.
    """
    return splat_with_support(col, row, flux, rgb, resolution, sigma)[0]


def splat_with_support(
    col: np.ndarray, row: np.ndarray, flux: np.ndarray, rgb: np.ndarray, resolution: int, sigma: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`splat`, plus the sorted flat indices of every pixel a stamp covers (all others are 0)."""
    lit, values = splat_sparse(col, row, flux, rgb, resolution, sigma)
    planes = np.zeros((3, resolution * resolution))
    planes[:, lit] = values
    return planes, np.sort(lit)


def splat_sparse(
    col: np.ndarray, row: np.ndarray, flux: np.ndarray, rgb: np.ndarray, resolution: int, sigma: float,
    slot: np.ndarray | None = None, height: int | None = None, radius: int | None = None, tails: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`splat` on the covered pixels only: their distinct flat indices ``lit`` (unsorted) and values (C, len(lit)).

    ``rgb``: each star's colour (N, C), C = 3 for RGB.  Every pixel not in ``lit`` is 0.  The
    sums are accumulated in the same order as a dense ``bincount`` over W * W bins, so the
    values are bit-identical to :func:`splat`'s.  C = 1 (one value per star, e.g. its
    luminance) gives one plane, the value multiplying the star's flux before the stamp's
    weights (equal to the same sums up to float64 rounding).
    ``slot``: optional scratch int array of W * H entries (contents ignored), reused between calls.
    ``resolution`` is the width W; ``height`` H defaults to it (square images).
    ``radius``: the stamps' half-width in px (default :func:`stamp_radius`, the stars'; bodies pass
    :func:`body_stamp_radius`).  ``tails``: the weights from :func:`tail_pixel_weights` (accurate far
    wings, for bodies) instead of :func:`pixel_weights` (the stars').
    """
    width = resolution
    height = resolution if height is None else int(height)
    radius = stamp_radius(sigma) if radius is None else int(radius)
    size = 2 * radius + 1
    npix = width * height
    n = len(col)
    weights = tail_pixel_weights if tails else pixel_weights
    first, w = weights(np.concatenate([col, row]), sigma, radius)  # one pass over both axes
    c0, r0, wc, wr = first[:n], first[n:], w[:n], w[n:]
    steps = np.arange(size)
    cc = c0[:, None] + steps[None, :]
    rr = r0[:, None] + steps[None, :]
    wc[(cc < 0) | (cc >= width)] = 0.0
    wr[(rr < 0) | (rr >= height)] = 0.0
    one_plane = rgb.shape[1] == 1
    wr *= (flux * rgb[:, 0])[:, None] if one_plane else flux[:, None]  # one plane: its value joins the row weights
    np.clip(cc, 0, width - 1, out=cc)
    np.clip(rr, 0, height - 1, out=rr)
    rr *= width
    flat = (rr[:, :, None] + cc[:, None, :]).ravel()
    weight = wr[:, :, None] * wc[:, None, :]
    if slot is None or slot.shape[0] < npix:
        slot = np.empty(npix, dtype=np.int32)
    # The distinct covered pixels without a W * W scan: each pixel's slot keeps the last stamp entry that wrote it.
    entry = np.arange(flat.size, dtype=np.int32)
    slot[flat] = entry
    lit = flat[slot[flat] == entry]  # one entry per covered pixel (unsorted)
    slot[lit] = np.arange(lit.size, dtype=np.int32)
    where = slot[flat]
    if one_plane:
        return lit, np.bincount(where, weights=weight.reshape(-1), minlength=lit.size)[None, :]
    values = np.empty((rgb.shape[1], lit.size))
    scaled = np.empty_like(weight)
    for ch in range(rgb.shape[1]):
        np.multiply(weight, rgb[:, ch, None, None], out=scaled)
        values[ch] = np.bincount(where, weights=scaled.reshape(-1), minlength=lit.size)
    return lit, values
