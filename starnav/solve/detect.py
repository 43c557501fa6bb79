"""Star detection behind one entry point: :func:`detect` runs either of the two detectors on an image.

``method="plain"``: :func:`detect_stars`, for rendered linear-light frames.  Luminance of the
linear image -> threshold -> connected components (8-connected) -> each component grown by
``grow`` px into unclaimed pixels -> intensity-weighted centroid and summed flux.  After the
luminance, the background level and the threshold, :func:`detect_stars` works on the pixels
above threshold and their neighbours only (labelled as runs, deblended and grown sparsely,
:mod:`starnav.solve.components`); its detections are those of the whole-image pipeline
(:func:`~starnav.solve.components.label_components`, :func:`~starnav.solve.components.deblend`,
:func:`~starnav.solve.components.grow_labels`), bit for bit.  Work on linear light: decode PNG
pixels with ``imaging.linear_from_png_pixels`` first (or read the EXR).  The summed luminance of
a star equals its flux, since every star colour has unit luminance.

``method="robust"``: :func:`~starnav.solve.robust.detect_stars_robust`, for real photographs
(grey or RGB, any depth, background gradients, hot pixels and cosmic rays).

Both return :class:`~starnav.solve.detections.Detections`.  Pixel ``(c, r)`` has its centre at
``(c + 0.5, r + 0.5)``, the convention of :mod:`starnav.geometry.frames`, so centroids compare
directly with ``frames.project`` (:mod:`starnav.solve.compare` scores them so).
"""

from __future__ import annotations

import numpy as np

from starnav.io.imaging import LUMA
from starnav.solve.background import background_level
from starnav.solve.components import _deblend_sparse, _grow_sparse, _inside, _label, _label_sparse
from starnav.solve.detections import Detections
from starnav.solve.robust import detect_stars_robust

__all__ = ["DEFAULT_THRESHOLD", "METHODS", "SATURATION", "Detections", "detect", "detect_stars", "detect_stars_robust",
           "luminance"]


DEFAULT_THRESHOLD = 0.003
"""Linear-light detection threshold: about 10/255 in an 8-bit sRGB PNG, a fifth of a mag-6.5 star's peak."""


SATURATION = 0.999
"""A component with any channel at or above this linear value is flagged saturated."""


def luminance(image: np.ndarray) -> np.ndarray:
    """(H, W) linear luminance of an (H, W, 3) linear RGB image (an (H, W) image is returned as is)."""
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        return img
    return img[..., :3] @ LUMA


def detect_stars(
    image: np.ndarray,
    threshold: float | None = None,
    nsigma: float = 5.0,
    min_pixels: int = 1,
    grow: int = 1,
    connectivity: int = 8,
    split: bool = True,
) -> Detections:
    """Find stars in a linear-light image.

    ``threshold`` (linear luminance above the background) defaults to the larger of
    ``DEFAULT_THRESHOLD`` and ``nsigma`` robust sigmas of the background.  Components
    with fewer than ``min_pixels`` pixels above threshold are dropped.  Centroids and
    fluxes use each component grown by ``grow`` px (to keep the PSF wings that the
    threshold cut), weighted by luminance minus the background median.  With ``split``
    a component holding several local maxima is divided between them
    (:func:`~starnav.solve.components.deblend`).

    After the luminance, the background and the labelling, the work runs on the few
    pixels above threshold and their neighbours only (:mod:`starnav.solve.components`:
    ``_label_sparse``, ``_deblend_sparse``, ``_grow_sparse``).  The detections are identical,
    bit for bit and in order, to those of the dense pipeline (``label_components``,
    ``deblend``, ``grow_labels``, per-label sums over the whole image); a test checks it on renders.
    """
    img = np.asarray(image, dtype=np.float64)
    lum = luminance(img)
    bg, sigma = background_level(lum)
    thr = max(DEFAULT_THRESHOLD, nsigma * sigma) if threshold is None else float(threshold)
    resid = lum if bg == 0.0 else lum - bg  # x - 0.0 == x exactly: no full-image pass on a black background
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity}")
    h, w = lum.shape
    mask = resid > thr
    pix = np.flatnonzero(mask)  # the pixels above threshold, raster order
    rows, cols = np.divmod(pix, w)
    labelled = _label_sparse(pix, cols, w, connectivity)
    if labelled is None:  # a maze of a frame: the dense labelling
        labels, count = _label(mask, connectivity)
        lab = labels.reshape(-1)[pix]
    else:
        lab, count = labelled
    empty = np.zeros(0)
    if count == 0:
        return Detections(empty, empty, empty, empty, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
    flat_res = resid.reshape(-1)
    inside = _inside(rows, cols, h, w)
    if split:
        lab, count = _deblend_sparse(pix, rows, cols, inside, lab, count, flat_res, w)
    npix = np.bincount(lab, minlength=count + 1)[1:]
    sat = np.zeros(count + 1, dtype=bool)
    if img.ndim == 3:
        chan = img.reshape(-1, img.shape[2])[pix, :3]
        chan_max = np.maximum(np.maximum(chan[:, 0], chan[:, 1]), chan[:, 2])
    else:
        chan_max = img.reshape(-1)[pix]
    sat[lab[chan_max >= SATURATION]] = True  # only labelled pixels count (label 0 is never flagged)
    if grow > 0:
        flat_lab = np.zeros(h * w, dtype=np.int32 if h * w < 2 ** 31 else np.int64)  # small: fewer pages to touch
        flat_lab[pix] = lab
        sel = _grow_sparse(flat_lab, pix, inside, h, w, int(grow))
        lab = flat_lab[sel]
        rr, cc = np.divmod(sel, w)
    else:
        sel, rr, cc = pix, rows, cols
    value = lum.reshape(-1)[sel] - bg
    wgt = np.clip(value, 0.0, None)
    flux = np.bincount(lab, weights=wgt, minlength=count + 1)[1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        col = np.bincount(lab, weights=wgt * (cc + 0.5), minlength=count + 1)[1:] / flux
        row = np.bincount(lab, weights=wgt * (rr + 0.5), minlength=count + 1)[1:] / flux
    peak = np.zeros(count + 1)
    np.maximum.at(peak, lab, value)  # each label's brightest pixel, floored at 0 (max is exact: any order)
    keep = (npix >= min_pixels) & (flux > 0)
    return Detections(col=col[keep], row=row[keep], flux=flux[keep], peak=peak[1:][keep],
                      npix=npix[keep].astype(np.int64), saturated=sat[1:][keep])


METHODS = ("plain", "robust")
"""The ``method`` names :func:`detect` takes: :func:`detect_stars` and :func:`~starnav.solve.robust.detect_stars_robust`."""


def detect(image: np.ndarray, method: str = "plain", **options) -> Detections:
    """Stars in an image by one of the two detectors, ``options`` passed on as its keywords.

    ``method="plain"``: :func:`detect_stars` (rendered linear-light frames: a global
    threshold over the background, connected components, summed flux).  ``"robust"``:
    :func:`~starnav.solve.robust.detect_stars_robust` (photographs: background and noise
    maps, a matched filter, hot-pixel rejection, optional PSF fit).  The result is that
    detector's, unchanged.  ValueError for any other method.
    """
    if method == "plain":
        return detect_stars(image, **options)
    if method == "robust":
        return detect_stars_robust(image, **options)
    raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
