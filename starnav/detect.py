"""Star detection in rendered images and matching to the catalogue's projection.  Pure numpy.

Pipeline: luminance of the linear image -> threshold -> connected components
(8-connected) -> each component grown by ``grow`` px into unclaimed pixels ->
intensity-weighted centroid and summed flux.  Pixel ``(c, r)`` has its centre at
``(c + 0.5, r + 0.5)``, the convention of :mod:`starnav.frames`, so centroids
compare directly with ``frames.project``.

Work on linear light: decode PNG pixels with ``imaging.linear_from_png_pixels``
first (or read the EXR).  The summed luminance of a star equals its flux, since
every star colour has unit luminance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from starnav.frames import project

LUMA = np.array([0.2126, 0.7152, 0.0722])
"""Rec.709 luminance weights (the star colours have unit luminance under them)."""

DEFAULT_THRESHOLD = 0.003
"""Linear-light detection threshold: about 10/255 in an 8-bit sRGB PNG, a fifth of a mag-6.5 star's peak."""

SATURATION = 0.999
"""A component with any channel at or above this linear value is flagged saturated."""

_NEIGHBOURS_8 = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]
_NEIGHBOURS_4 = [(-1, 0), (1, 0), (0, -1), (0, 1)]


@dataclass(frozen=True)
class Detections:
    """Detected stars, one entry per connected component, all arrays of equal length.

    ``col``, ``row``: intensity-weighted centroid (frames pixel convention);
    ``flux``: summed luminance above the background; ``peak``: brightest
    luminance; ``npix``: pixels above threshold; ``saturated``: any channel >= SATURATION.
    """

    col: np.ndarray
    row: np.ndarray
    flux: np.ndarray
    peak: np.ndarray
    npix: np.ndarray
    saturated: np.ndarray

    def __len__(self) -> int:
        return int(self.col.shape[0])

    def order(self) -> np.ndarray:
        """Indices from the brightest detection to the faintest."""
        return np.argsort(-self.flux, kind="stable")


@dataclass(frozen=True)
class Projected:
    """Catalogue stars projected into one camera: pixel position, flux and index into the Sky."""

    col: np.ndarray
    row: np.ndarray
    flux: np.ndarray
    index: np.ndarray

    def __len__(self) -> int:
        return int(self.col.shape[0])


@dataclass(frozen=True)
class Matches:
    """Pairs of a detection and a projected star; ``offset`` in px (detected minus expected)."""

    det: np.ndarray
    ref: np.ndarray
    dcol: np.ndarray
    drow: np.ndarray

    def __len__(self) -> int:
        return int(self.det.shape[0])

    @property
    def distance(self) -> np.ndarray:
        return np.hypot(self.dcol, self.drow)


def luminance(image: np.ndarray) -> np.ndarray:
    """(H, W) linear luminance of an (H, W, 3) linear RGB image (an (H, W) image is returned as is)."""
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        return img
    return img[..., :3] @ LUMA


def _shift(a: np.ndarray, dr: int, dc: int, fill) -> np.ndarray:
    """``a`` shifted so that out[r, c] = a[r + dr, c + dc], ``fill`` outside."""
    out = np.full_like(a, fill)
    h, w = a.shape
    rs, re = max(0, -dr), min(h, h - dr)
    cs, ce = max(0, -dc), min(w, w - dc)
    out[rs:re, cs:ce] = a[rs + dr:re + dr, cs + dc:ce + dc]
    return out


def label_components(mask: np.ndarray, connectivity: int = 8) -> tuple[np.ndarray, int]:
    """Connected components of a boolean image: labels 1..K (0 = background) and K.

    Label propagation: every foreground pixel takes the smallest label among its
    neighbours until nothing changes (iterations ~ the largest component's diameter).
    """
    m = np.asarray(mask, dtype=bool)
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity}")
    neighbours = _NEIGHBOURS_8 if connectivity == 8 else _NEIGHBOURS_4
    big = np.iinfo(np.int64).max
    lab = np.where(m, np.arange(m.size, dtype=np.int64).reshape(m.shape), big)
    while True:
        new = lab
        for dr, dc in neighbours:
            new = np.minimum(new, _shift(lab, dr, dc, big))
        new = np.where(m, new, big)
        if np.array_equal(new, lab):
            break
        lab = new
    out = np.zeros(m.shape, dtype=np.int64)
    if m.any():
        _, inverse = np.unique(lab[m], return_inverse=True)
        out[m] = inverse + 1
        return out, int(inverse.max() + 1)
    return out, 0


def grow_labels(labels: np.ndarray, steps: int = 1) -> np.ndarray:
    """Dilate labelled components by ``steps`` px (8-neighbourhood) into unlabelled pixels only."""
    lab = labels.copy()
    for _ in range(int(steps)):
        free = lab == 0
        if not free.any():
            break
        grown = lab.copy()
        for dr, dc in _NEIGHBOURS_8:
            nb = _shift(lab, dr, dc, 0)
            take = free & (grown == 0) & (nb > 0)
            grown[take] = nb[take]
        lab = grown
    return lab


def deblend(labels: np.ndarray, lum: np.ndarray, threshold: float) -> tuple[np.ndarray, int]:
    """Split components holding several local maxima: each pixel goes to its component's nearest peak.

    A peak is a pixel above ``threshold`` that is the strict maximum of its 3x3
    neighbourhood (ties broken by position).  Crowded fields, where faint wings join
    neighbouring stars into one component, come apart into one region per star.
    """
    key = lum + np.arange(lum.size).reshape(lum.shape) * 1e-12 * max(float(lum.max()), 1e-30)
    is_peak = (labels > 0) & (lum > threshold)
    for dr, dc in _NEIGHBOURS_8:
        is_peak &= key > _shift(key, dr, dc, -np.inf)
    pr, pc = np.nonzero(is_peak)
    owner = labels[pr, pc]
    per_label = np.bincount(owner, minlength=int(labels.max()) + 1)
    out = labels.copy()
    next_label = int(labels.max()) + 1
    for lab in np.flatnonzero(per_label > 1):
        seeds = np.flatnonzero(owner == lab)
        rr, cc = np.nonzero(labels == lab)
        d = (rr[:, None] - pr[seeds][None, :]) ** 2 + (cc[:, None] - pc[seeds][None, :]) ** 2
        nearest = np.argmin(d, axis=1)
        new_ids = np.concatenate([[lab], next_label + np.arange(len(seeds) - 1)])
        out[rr, cc] = new_ids[nearest]
        next_label += len(seeds) - 1
    return out, next_label - 1


def background_level(lum: np.ndarray) -> tuple[float, float]:
    """Median and robust sigma (1.4826 MAD) of an image's luminance."""
    med = float(np.median(lum))
    return med, float(1.4826 * np.median(np.abs(lum - med)))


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
    a component holding several local maxima is divided between them (:func:`deblend`).
    """
    img = np.asarray(image, dtype=np.float64)
    lum = luminance(img)
    bg, sigma = background_level(lum)
    thr = max(DEFAULT_THRESHOLD, nsigma * sigma) if threshold is None else float(threshold)
    labels, count = label_components(lum - bg > thr, connectivity)
    if split and count:
        labels, count = deblend(labels, lum - bg, thr)
    empty = np.zeros(0)
    if count == 0:
        return Detections(empty, empty, empty, empty, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
    npix = np.bincount(labels.ravel(), minlength=count + 1)[1:]
    chan_max = img.max(axis=2) if img.ndim == 3 else img
    sat = np.zeros(count + 1, dtype=bool)
    np.logical_or.at(sat, labels.ravel(), chan_max.ravel() >= SATURATION)
    grown = grow_labels(labels, grow) if grow > 0 else labels
    flat = grown.ravel()
    sel = flat > 0
    lab = flat[sel]
    w = np.clip(lum.ravel()[sel] - bg, 0.0, None)
    rr, cc = np.divmod(np.flatnonzero(sel), lum.shape[1])
    flux = np.bincount(lab, weights=w, minlength=count + 1)[1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        col = np.bincount(lab, weights=w * (cc + 0.5), minlength=count + 1)[1:] / flux
        row = np.bincount(lab, weights=w * (rr + 0.5), minlength=count + 1)[1:] / flux
    peak = np.zeros(count + 1)
    np.maximum.at(peak, lab, lum.ravel()[sel] - bg)
    keep = (npix >= min_pixels) & (flux > 0)
    return Detections(col=col[keep], row=row[keep], flux=flux[keep], peak=peak[1:][keep],
                      npix=npix[keep].astype(np.int64), saturated=sat[1:][keep])


def project_catalogue(sky, pose, camera: str, resolution: int, fov_deg: float, margin: float = 0.0) -> Projected:
    """The sky's stars as the reference geometry places them in one camera of a pose."""
    col, row, inside = project(sky.directions_from(pose.position), pose.yaw_deg, camera, resolution, fov_deg, margin)
    idx = np.flatnonzero(inside)
    return Projected(col=col[idx], row=row[idx], flux=np.asarray(sky.flux)[idx], index=idx)


def isolated(col: np.ndarray, row: np.ndarray, flux: np.ndarray, min_sep: float = 4.0, contrast: float = 0.05) -> np.ndarray:
    """Mask of stars with no neighbour within ``min_sep`` px brighter than ``contrast`` times their flux."""
    c, r, f = (np.asarray(a, dtype=np.float64) for a in (col, row, flux))
    if c.size == 0:
        return np.zeros(0, dtype=bool)
    d = np.hypot(c[:, None] - c[None, :], r[:, None] - r[None, :])
    np.fill_diagonal(d, np.inf)
    crowding = (d < min_sep) & (f[None, :] > contrast * f[:, None])
    return ~crowding.any(axis=1)


def match(det_col: np.ndarray, det_row: np.ndarray, ref_col: np.ndarray, ref_row: np.ndarray, max_dist: float = 1.5) -> Matches:
    """Mutual-nearest-neighbour pairs of detections and projected stars closer than ``max_dist`` px."""
    dc, dr = np.asarray(det_col, dtype=np.float64), np.asarray(det_row, dtype=np.float64)
    rc, rr = np.asarray(ref_col, dtype=np.float64), np.asarray(ref_row, dtype=np.float64)
    if dc.size == 0 or rc.size == 0:
        z = np.zeros(0, dtype=np.int64)
        return Matches(z, z, np.zeros(0), np.zeros(0))
    d = np.hypot(dc[:, None] - rc[None, :], dr[:, None] - rr[None, :])
    best_ref = np.argmin(d, axis=1)
    best_det = np.argmin(d, axis=0)
    det = np.flatnonzero((best_det[best_ref] == np.arange(dc.size)) & (d[np.arange(dc.size), best_ref] <= max_dist))
    ref = best_ref[det]
    return Matches(det=det, ref=ref, dcol=dc[det] - rc[ref], drow=dr[det] - rr[ref])


def rankdata(a: np.ndarray) -> np.ndarray:
    """Ranks 1..n with ties given their average rank."""
    a = np.asarray(a, dtype=np.float64)
    order = np.argsort(a, kind="mergesort")
    ranks = np.empty(a.size)
    ranks[order] = np.arange(1, a.size + 1)
    _, inverse, counts = np.unique(a, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=ranks)
    return (sums / counts)[inverse]


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation of two equal-length samples."""
    ra, rb = rankdata(a), rankdata(b)
    ra -= ra.mean()
    rb -= rb.mean()
    den = np.sqrt((ra * ra).sum() * (rb * rb).sum())
    return float((ra * rb).sum() / den) if den > 0 else float("nan")


def triangle_orientation(col: np.ndarray, row: np.ndarray) -> float:
    """Signed area of the triangle of three image points in (col, row) coordinates (row down)."""
    c, r = np.asarray(col, dtype=np.float64), np.asarray(row, dtype=np.float64)
    return float(0.5 * ((c[1] - c[0]) * (r[2] - r[0]) - (c[2] - c[0]) * (r[1] - r[0])))


def compare_to_reference(image: np.ndarray, sky, pose, camera: str, resolution: int, fov_deg: float,
                         max_dist: float = 1.5, min_sep: float = 4.0, edge: float = 3.0) -> dict:
    """Detect stars in a linear image and score them against the catalogue projection.

    Scores use matched stars that are isolated (``min_sep``), unsaturated and at least
    ``edge`` px inside the image: ``median_offset`` (px), ``spearman`` of detected vs
    catalogue flux, ``flux_ratio`` (median detected / catalogue flux), and counts.
    """
    det = detect_stars(image)
    ref = project_catalogue(sky, pose, camera, resolution, fov_deg)
    m = match(det.col, det.row, ref.col, ref.row, max_dist)
    iso = isolated(ref.col, ref.row, ref.flux, min_sep)
    inner = (ref.col > edge) & (ref.col < resolution - edge) & (ref.row > edge) & (ref.row < resolution - edge)
    good = iso[m.ref] & inner[m.ref] & ~det.saturated[m.det]
    dist = m.distance[good]
    return {
        "detected": len(det), "projected": len(ref), "matched": len(m), "scored": int(good.sum()),
        "median_offset": float(np.median(dist)) if dist.size else float("nan"),
        "mean_dcol": float(np.mean(m.dcol[good])) if dist.size else float("nan"),
        "mean_drow": float(np.mean(m.drow[good])) if dist.size else float("nan"),
        "spearman": spearman(det.flux[m.det][good], ref.flux[m.ref][good]) if good.sum() > 2 else float("nan"),
        "flux_ratio": float(np.median(det.flux[m.det][good] / ref.flux[m.ref][good])) if dist.size else float("nan"),
        "detections": det, "projection": ref, "matches": m, "good": good,
    }
