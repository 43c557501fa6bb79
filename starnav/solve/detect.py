"""Star detection in rendered images and matching to the catalogue's projection.  Pure numpy.

Pipeline: luminance of the linear image -> threshold -> connected components
(8-connected) -> each component grown by ``grow`` px into unclaimed pixels ->
intensity-weighted centroid and summed flux.  After the luminance, the background
level and the threshold, :func:`detect_stars` works on the pixels above threshold and
their neighbours only (labelled as runs, deblended and grown sparsely); its detections
are those of the whole-image pipeline (:func:`label_components`, :func:`deblend`,
:func:`grow_labels`), bit for bit.  Pixel ``(c, r)`` has its centre at
``(c + 0.5, r + 0.5)``, the convention of :mod:`starnav.geometry.frames`, so centroids
compare directly with ``frames.project``.

Work on linear light: decode PNG pixels with ``imaging.linear_from_png_pixels``
first (or read the EXR).  The summed luminance of a star equals its flux, since
every star colour has unit luminance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from starnav.geometry.frames import project
from starnav.io.imaging import LUMA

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
    sigma: np.ndarray | None = None
    """Per-star centroid 1-sigma (px, per axis) where the detector estimates it (``detect_stars_robust(psf_fit=True)``)."""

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

    Labels are numbered in raster order of each component's first pixel.  Uses
    ``scipy.ndimage.label`` when scipy is installed; otherwise label propagation
    (every foreground pixel takes the smallest label among its neighbours until
    nothing changes), which gives the same labels, slower.
    """
    m = np.asarray(mask, dtype=bool)
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity}")
    try:
        from scipy import ndimage
    except ImportError:
        return _label_components_numpy(m, connectivity)
    structure = np.ones((3, 3), dtype=bool) if connectivity == 8 else None
    labels, count = ndimage.label(m, structure=structure)
    return labels.astype(np.int64, copy=False), int(count)


def _label_components_numpy(m: np.ndarray, connectivity: int) -> tuple[np.ndarray, int]:
    """:func:`label_components` by label propagation in pure numpy."""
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


def _dilate8(mask: np.ndarray) -> np.ndarray:
    """The 8-neighbourhood (3x3) dilation of a boolean image, as two separable 3-px passes."""
    rows = mask.copy()
    rows[1:] |= mask[:-1]
    rows[:-1] |= mask[1:]
    out = rows.copy()
    out[:, 1:] |= rows[:, :-1]
    out[:, :-1] |= rows[:, 1:]
    return out


def grow_labels(labels: np.ndarray, steps: int = 1) -> np.ndarray:
    """Dilate labelled components by ``steps`` px (8-neighbourhood) into unlabelled pixels only."""
    lab = labels.copy()
    h, w = lab.shape
    for _ in range(int(steps)):
        # only free pixels next to a label can change: visit them, neighbours in _NEIGHBOURS_8 order
        occupied = lab > 0
        rr, cc = np.nonzero(_dilate8(occupied) & ~occupied)
        if rr.size == 0:
            break
        padded = np.zeros((h + 2, w + 2), dtype=lab.dtype)
        padded[1:-1, 1:-1] = lab
        new = np.zeros(rr.size, dtype=lab.dtype)
        for dr, dc in _NEIGHBOURS_8:
            nb = padded[rr + 1 + dr, cc + 1 + dc]
            take = (new == 0) & (nb > 0)
            new[take] = nb[take]
        lab[rr, cc] = new
    return lab


def deblend(labels: np.ndarray, lum: np.ndarray, threshold: float) -> tuple[np.ndarray, int]:
    """Split components holding several local maxima: each pixel goes to its component's nearest peak.

    A peak is a pixel above ``threshold`` that is the strict maximum of its 3x3
    neighbourhood (ties broken by position).  Crowded fields, where faint wings join
    neighbouring stars into one component, come apart into one region per star.
    """
    h, w = lum.shape
    pr, pc = np.nonzero((labels > 0) & (lum > threshold))
    # a candidate is a peak when its key beats all 8 neighbours (outside the image: -inf)
    scale = 1e-12 * max(float(lum.max()), 1e-30)

    def key_at(r: np.ndarray, c: np.ndarray) -> np.ndarray:
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        rc, cc = np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)
        return np.where(inside, lum[rc, cc] + (rc * w + cc).astype(np.float64) * scale, -np.inf)

    key = key_at(pr, pc)
    peak = np.ones(pr.size, dtype=bool)
    for dr, dc in _NEIGHBOURS_8:
        peak &= key > key_at(pr + dr, pc + dc)
    pr, pc = pr[peak], pc[peak]
    owner = labels[pr, pc]
    per_label = np.bincount(owner, minlength=int(labels.max()) + 1)
    out = labels.copy()
    next_label = int(labels.max()) + 1
    split = np.flatnonzero(per_label > 1)
    if split.size == 0:
        return out, next_label - 1
    for lab, (rr, cc) in zip(split, _component_pixels(labels, split)):
        seeds = np.flatnonzero(owner == lab)
        d = (rr[:, None] - pr[seeds][None, :]) ** 2 + (cc[:, None] - pc[seeds][None, :]) ** 2
        nearest = np.argmin(d, axis=1)
        new_ids = np.concatenate([[lab], next_label + np.arange(len(seeds) - 1)])
        out[rr, cc] = new_ids[nearest]
        next_label += len(seeds) - 1
    return out, next_label - 1


def _component_pixels(labels: np.ndarray, which: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(rows, cols) of every pixel of each label in ``which``, in raster order."""
    try:
        from scipy import ndimage
    except ImportError:
        flat = labels.ravel()
        pix = np.flatnonzero(np.isin(flat, which))
        pix = pix[np.argsort(flat[pix], kind="stable")]
        starts, ends = np.searchsorted(flat[pix], which), np.searchsorted(flat[pix], which, side="right")
        return [np.divmod(pix[a:b], labels.shape[1]) for a, b in zip(starts, ends)]
    boxes = ndimage.find_objects(labels)
    out = []
    for lab in which:
        box = boxes[int(lab) - 1]
        rr, cc = np.nonzero(labels[box] == lab)
        out.append((rr + box[0].start, cc + box[1].start))
    return out


BACKGROUND_SUBSAMPLE_PX = 1 << 16
"""Images with more pixels than this estimate the background from every other row and column."""


def background_level(lum: np.ndarray) -> tuple[float, float]:
    """Median and robust sigma (1.4826 MAD) of an image's luminance (a 1-in-4 subsample for large images).

    A black sky (more than half the values +0.0, none negative, -0.0 or NaN) is (0.0, 0.0),
    exactly what the medians give, found by counting instead of partitioning.
    """
    if lum.ndim == 2 and lum.size > BACKGROUND_SUBSAMPLE_PX:
        lum = lum[::2, ::2]
    lum = np.asarray(lum)
    if (lum.size and np.count_nonzero(lum == 0) > lum.size // 2 and not np.signbit(lum).any()
            and not np.isnan(lum.max())):
        return 0.0, 0.0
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

    After the luminance, the background and the labelling, the work runs on the few
    pixels above threshold and their neighbours only (:func:`_deblend_sparse`,
    :func:`_grow_sparse`).  The detections are identical, bit for bit and in order, to
    those of the dense pipeline (:func:`label_components`, :func:`deblend`,
    :func:`grow_labels`, per-label sums over the whole image); a test checks it on renders.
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


def _label(mask: np.ndarray, connectivity: int) -> tuple[np.ndarray, int]:
    """:func:`label_components` without the copy to int64 (scipy's int32 labels, the same numbers)."""
    try:
        from scipy import ndimage
    except ImportError:
        return label_components(mask, connectivity)
    if connectivity not in (4, 8):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity}")
    labels, count = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool) if connectivity == 8 else None)
    return labels, int(count)


_MAX_LABEL_ROUNDS = 32
"""Rounds of label propagation :func:`_label_sparse` allows before it leaves a frame to ``scipy.ndimage.label``."""


def _label_sparse(pix: np.ndarray, cols: np.ndarray, w: int, connectivity: int) -> tuple[np.ndarray, int] | None:
    """Connected components of a sparse mask: the labels of ``pix`` (1..K, as :func:`label_components` numbers them) and K.

    ``pix``: the flat indices (raster order) of the mask's pixels, ``cols`` their columns, ``w``
    the image width.  The pixels are cut into horizontal runs; runs in adjacent rows that touch
    (their column ranges overlap, or meet diagonally with 8-connectivity) are joined, and each
    run takes the smallest run index of its component by min-label propagation with pointer
    jumping; components are then numbered by their first run, that is, in raster order of their
    first pixel.  None where that takes more than ``_MAX_LABEL_ROUNDS`` rounds (a maze, not stars).
    """
    n = pix.size
    if n == 0:
        return np.zeros(0, dtype=np.int64), 0
    start = np.empty(n, dtype=bool)
    start[0] = True
    np.not_equal(pix[1:], pix[:-1] + 1, out=start[1:])
    start[1:] |= cols[1:] == 0
    first = np.flatnonzero(start)  # each run's first pixel (index into pix)
    last = np.empty_like(first)
    last[:-1] = first[1:] - 1
    last[-1] = n - 1
    stride = w + 2  # keys row * stride + col, so that col - 1 and col + 1 stay within their row's range
    row_key = (pix[first] // w) * stride
    key0, key1 = row_key + cols[first], row_key + cols[last]
    ext = 1 if connectivity == 8 else 0
    # the runs of the next row that touch run a are a contiguous range [lo, hi) of the sorted runs
    lo = np.searchsorted(key1, key0 + stride - ext, side="left")
    hi = np.searchsorted(key0, key1 + stride + ext, side="right")
    cnt = np.maximum(hi - lo, 0)
    a = np.repeat(np.arange(first.size), cnt)
    b = np.arange(a.size) - np.repeat(np.cumsum(cnt) - cnt - lo, cnt)
    lab = np.arange(first.size)
    for _ in range(_MAX_LABEL_ROUNDS):
        m = np.minimum(lab[a], lab[b])
        new = lab.copy()
        np.minimum.at(new, a, m)
        np.minimum.at(new, b, m)
        while True:  # pointer jumping: every run points at its label's label until that is a root
            nxt = new[new]
            if np.array_equal(nxt, new):
                break
            new = nxt
        if np.array_equal(new, lab):
            break
        lab = new
    else:
        return None
    rank = np.cumsum(lab == np.arange(first.size))  # a component's number: how many roots up to its own
    return np.repeat(rank[lab], np.diff(np.r_[first, n])), int(rank[-1])


_SPLIT_VECTOR_SEEDS = 8
"""Components with at most this many peaks are deblended together in one padded array; larger ones one by one."""


def _inside(rows: np.ndarray, cols: np.ndarray, h: int, w: int) -> list[np.ndarray]:
    """Per ``_NEIGHBOURS_8`` offset, the mask of pixels whose neighbour there lies inside the (h, w) image."""
    ok_r = {-1: rows > 0, 0: None, 1: rows < h - 1}
    ok_c = {-1: cols > 0, 0: None, 1: cols < w - 1}
    out = []
    for dr, dc in _NEIGHBOURS_8:
        a, b = ok_r[dr], ok_c[dc]
        out.append(a if b is None else b if a is None else a & b)
    return out


def _deblend_sparse(pix: np.ndarray, rows: np.ndarray, cols: np.ndarray, inside: list[np.ndarray], lab: np.ndarray,
                    count: int, flat_res: np.ndarray, w: int) -> tuple[np.ndarray, int]:
    """:func:`deblend` on the pixels above threshold only: their new labels (same order as ``pix``) and the new count.

    ``pix``: the flat indices (raster order) of every pixel above threshold, ``rows``/``cols``
    theirs, ``inside`` from :func:`_inside`, ``lab`` their labels 1..``count``; ``flat_res``:
    the flat background-subtracted luminance, ``w`` the image width.  Same peaks, same
    nearest-peak assignment, same label numbering as :func:`deblend` (whose candidate peaks
    are exactly these pixels).
    """
    scale = 1e-12 * max(float(flat_res.max()), 1e-30)
    key = flat_res[pix] + pix.astype(np.float64) * scale
    alive = np.arange(pix.size)  # pixels still beating every neighbour tried so far (few after two offsets)
    for (dr, dc), ok in zip(_NEIGHBOURS_8, inside):
        ok = ok[alive]
        q = np.where(ok, pix[alive] + (dr * w + dc), 0)
        alive = alive[key[alive] > np.where(ok, flat_res[q] + q.astype(np.float64) * scale, -np.inf)]
    peak = np.zeros(pix.size, dtype=bool)
    peak[alive] = True
    owner = lab[peak]  # peaks in raster order, as deblend's np.nonzero gives them
    per_label = np.bincount(owner, minlength=count + 1)
    split = np.flatnonzero(per_label > 1)
    if split.size == 0:
        return lab, count
    out = lab.copy()
    nseeds = per_label[split]
    first_new = count + 1 + np.concatenate([[0], np.cumsum(nseeds - 1)[:-1]])  # deblend's next_label per split label
    seed_order = np.argsort(owner, kind="stable")  # peaks grouped by label, raster order within
    seed_order = seed_order[per_label[owner[seed_order]] > 1]
    seed_start = np.concatenate([[0], np.cumsum(nseeds)[:-1]])
    prr, prc = rows[peak][seed_order], cols[peak][seed_order]
    which = np.full(count + 1, -1, dtype=np.int64)  # label -> its index in ``split``
    which[split] = np.arange(split.size)
    k_all = which[lab]
    small = nseeds <= _SPLIT_VECTOR_SEEDS
    # the common case: every pixel of the components with few peaks against their peaks, padded
    sel = np.flatnonzero((k_all >= 0) & small[np.maximum(k_all, 0)])
    if sel.size:
        k = k_all[sel]
        slot = np.arange(_SPLIT_VECTOR_SEEDS)
        valid = slot[None, :] < nseeds[k][:, None]
        idx = np.where(valid, seed_start[k][:, None] + slot[None, :], 0)
        rr, cc = rows[sel], cols[sel]
        d = (rr[:, None] - prr[idx]) ** 2 + (cc[:, None] - prc[idx]) ** 2
        nearest = np.argmin(np.where(valid, d, np.iinfo(np.int64).max), axis=1)
        out[sel] = np.where(nearest == 0, split[k], first_new[k] + nearest - 1)
    for j in np.flatnonzero(~small):  # few: a large blend, one at a time as deblend does
        sel = np.flatnonzero(lab == split[j])
        rr, cc = rows[sel], cols[sel]
        s = slice(seed_start[j], seed_start[j] + nseeds[j])
        d = (rr[:, None] - prr[s][None, :]) ** 2 + (cc[:, None] - prc[s][None, :]) ** 2
        nearest = np.argmin(d, axis=1)
        out[sel] = np.where(nearest == 0, split[j], first_new[j] + nearest - 1)
    return out, int(count + (nseeds - 1).sum())


_OPPOSITE_8 = [_NEIGHBOURS_8.index((-dr, -dc)) for dr, dc in _NEIGHBOURS_8]
"""For each offset in ``_NEIGHBOURS_8``, the index of its mirror image (-dr, -dc)."""


def _grow_sparse(flat_lab: np.ndarray, pix: np.ndarray, inside: list[np.ndarray], h: int, w: int, steps: int) -> np.ndarray:
    """:func:`grow_labels` in place on a flat label image, visiting only the neighbours of labelled pixels.

    ``pix``: the flat indices (raster order) of every labelled pixel, ``inside`` theirs from
    :func:`_inside`.  A free pixel next to a label takes the label of its first labelled
    neighbour in ``_NEIGHBOURS_8`` order, all at once per step, as in :func:`grow_labels`:
    offset by offset, each labelled pixel offers its label to the free pixel that sees it
    at that offset, and a pixel keeps the first offer.  A step's candidates are the free
    neighbours of the pixels the previous step labelled (the others were taken then).
    Returns the flat indices of every labelled pixel afterwards, raster order.
    """
    offer = np.zeros(flat_lab.size, dtype=flat_lab.dtype)  # this step's label for each free pixel, 0: none yet
    front, front_lab = pix, flat_lab[pix]
    taken = [pix]
    for step in range(steps):
        if step:
            rr, cc = np.divmod(front, w)
            inside = _inside(rr, cc, h, w)
        got = []
        for (dr, dc), mirror in zip(_NEIGHBOURS_8, _OPPOSITE_8):
            ok = inside[mirror]  # q = p - (dr, dc) inside the image; q sees p at (dr, dc)
            q = front[ok] - (dr * w + dc)
            free = (flat_lab[q] == 0) & (offer[q] == 0)
            q = q[free]
            offer[q] = front_lab[ok][free]
            got.append(q)
        cand = np.sort(np.concatenate(got), kind="stable")  # eight sorted runs: a merge
        if cand.size == 0:
            break
        front, front_lab = cand, offer[cand]
        flat_lab[cand] = front_lab
        offer[cand] = 0
        taken.append(cand)
    return np.sort(np.concatenate(taken), kind="stable") if len(taken) > 1 else pix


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


# --------------------------------------------------------------------------------------------
# Robust detection for real photographs (star trackers, cheap cameras): additive to the above.
# --------------------------------------------------------------------------------------------

HOT_PIXEL_SHARPNESS = 0.6
"""A peak holding more than this fraction of its 3x3 sum is a hot pixel or a cosmic ray, not a star."""

MIN_MINOR_VARIANCE = 0.12
"""Smallest second moment (px^2) of a star's minor axis; a one-pixel-wide streak has ~0."""


def _as_luminance(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float32 (H, W) luminance of grey or RGB(A) data of any numeric type, and the (H, W) channel maximum."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 2:
        lum = img.astype(np.float32)
        return lum, lum
    if img.ndim != 3:
        raise ValueError(f"expected an (H, W) or (H, W, C) image, got shape {img.shape}")
    rgb = img[..., :3].astype(np.float32)
    if rgb.shape[2] < 3:
        lum = rgb[..., 0]
        return lum, lum
    return rgb @ LUMA.astype(np.float32), rgb.max(axis=2)


def _interp_matrix(n: int, cells: int, mesh: int) -> np.ndarray:
    """(n, cells) linear-interpolation weights from cell centres (at (i + 0.5) * mesh) to pixel centres.

    Linear extrapolation beyond the outer cell centres (a gradient or vignetting continues to the edge).
    """
    x = (np.arange(n) + 0.5) / mesh - 0.5
    x = np.clip(x, -0.5, cells - 0.5)
    i0 = np.clip(np.floor(x).astype(np.int64), 0, max(cells - 2, 0))
    t = x - i0 if cells > 1 else np.zeros(n)
    m = np.zeros((n, cells), dtype=np.float32)
    m[np.arange(n), i0] += 1.0 - t
    if cells > 1:
        m[np.arange(n), i0 + 1] += t
    return m


def _median3(grid: np.ndarray) -> np.ndarray:
    """3x3 median filter of a small 2-D grid (edges extended linearly, so a gradient passes unbiased)."""
    if min(grid.shape) < 2:
        return grid
    p = np.pad(grid, 1, mode="reflect", reflect_type="odd")
    h, w = grid.shape
    stack = np.stack([p[dr:dr + h, dc:dc + w] for dr in range(3) for dc in range(3)])
    if np.isnan(stack).any():
        return np.median(stack, axis=0)
    return np.partition(stack, 4, axis=0)[4]  # the 5th of 9: np.median's value, without its overhead


def background_grids(lum: np.ndarray, mesh: int = 32, quantum: float = 0.0,
                     codes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """The cell grids behind :func:`background_map`: level and noise per ``mesh``-px cell (3x3-median filtered) and the mesh.

    ``codes``: the same pixels as integers of at most 16 bits (the file's own array),
    radix-sorted instead of partitioning ``lum``, which is twice as fast; the
    percentiles are the same values.
    """
    h, w = lum.shape
    mesh = int(max(4, min(mesh, h, w)))
    ny, nx = -(-h // mesh), -(-w // mesh)
    pad = ((0, ny * mesh - h), (0, nx * mesh - w))
    padded = any(p[1] for p in pad)
    step = 2 if mesh >= 16 else 1

    def cells_of(x: np.ndarray) -> np.ndarray:
        a = np.pad(x, pad, mode="reflect") if padded else x
        return a.reshape(ny, mesh, nx, mesh)[:, ::step, :, ::step].transpose(0, 2, 1, 3).reshape(ny, nx, -1)

    cells = cells_of(lum)
    n = cells.shape[-1]
    k16, k50 = int(0.1587 * (n - 1)), (n - 1) // 2
    if codes is not None and codes.shape == lum.shape and codes.dtype in (np.uint8, np.uint16, np.int16, np.int8):
        part = np.sort(cells_of(codes), axis=-1, kind="stable")  # a radix sort for these types: 2x a partition's speed
    else:
        part = np.partition(cells, [k16, k50], axis=-1)
    p16 = part[..., k16:k16 + 1].astype(np.float32)
    p50 = part[..., k50:k50 + 1].astype(np.float32)
    # continuous estimates (integer data quantise percentiles): the mean inside the symmetric window
    # [p16, 2 p50 - p16] for the level, the lower half's second moment about it for the noise
    win = (cells >= p16) & (cells <= 2 * p50 - p16)
    level = (cells * win).sum(axis=-1, dtype=np.float64) / np.maximum(win.sum(axis=-1), 1)
    dev = cells - level[..., None].astype(np.float32)
    low = dev <= 0
    var = (dev * dev * low).sum(axis=-1, dtype=np.float64) / np.maximum(low.sum(axis=-1), 1)
    med = _median3(level)
    sig = _median3(np.sqrt(var))
    sig = np.maximum(sig, quantum / math.sqrt(12.0), dtype=np.float64) if quantum > 0 else sig
    return med, sig, mesh


def background_map(lum: np.ndarray, mesh: int = 32, quantum: float = 0.0,
                   codes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Smooth background and noise maps (H, W) of a luminance image.

    The image is cut into ``mesh``-px cells; each cell gives its median and a
    one-sided robust sigma (median minus 15.9th percentile: stars only add light,
    so the lower half of a cell is sky).  The cell grids are 3x3-median filtered
    (a bright star or a hot cluster cannot pull one cell) and interpolated
    bilinearly to every pixel.  The noise never drops below ``quantum / sqrt(12)``
    (the rounding noise of an integer image whose code step is ``quantum``).
    ``codes``: see :func:`background_grids`.
    """
    h, w = lum.shape
    med, sig, mesh = background_grids(lum, mesh, quantum, codes)
    ny, nx = med.shape
    my, mx = _interp_matrix(h, ny, mesh), _interp_matrix(w, nx, mesh)
    bg = my @ med.astype(np.float32) @ mx.T
    noise = my @ sig.astype(np.float32) @ mx.T
    return bg, np.maximum(noise, np.float32(1e-12))


class _Bilinear:
    """Values of :func:`background_map`'s bilinear interpolation of a cell grid at chosen pixels only."""

    def __init__(self, grid: np.ndarray, mesh: int):
        g = np.asarray(grid, dtype=np.float64)
        self.cells = g.shape
        self.g = np.pad(g, ((0, 1), (0, 1)), mode="edge")  # i0 + 1 exists where a grid has one cell
        self.mesh = mesh

    def _axis(self, idx: np.ndarray, cells: int) -> tuple[np.ndarray, np.ndarray]:
        x = np.clip((idx + 0.5) / self.mesh - 0.5, -0.5, cells - 0.5)
        i0 = np.clip(np.floor(x).astype(np.int64), 0, max(cells - 2, 0))
        t = x - i0 if cells > 1 else np.zeros(np.shape(idx))
        return i0, t

    def at(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """The interpolated value at pixels (rows, cols) (any equal shapes, broadcast)."""
        ir, tr = self._axis(np.asarray(rows, dtype=np.float64), self.cells[0])
        ic, tc = self._axis(np.asarray(cols, dtype=np.float64), self.cells[1])
        g = self.g
        top = g[ir, ic] * (1.0 - tc) + g[ir, ic + 1] * tc
        bot = g[ir + 1, ic] * (1.0 - tc) + g[ir + 1, ic + 1] * tc
        return top * (1.0 - tr) + bot * tr

    def rows_cols(self, r_pos: np.ndarray, c_pos: np.ndarray) -> np.ndarray:
        """The float32 (len(r_pos), len(c_pos)) map at fractional pixel positions (pixel index units)."""
        ir, tr = self._axis(np.asarray(r_pos, dtype=np.float64), self.cells[0])
        ic, tc = self._axis(np.asarray(c_pos, dtype=np.float64), self.cells[1])
        rows = (self.g[ir] * (1.0 - tr)[:, None] + self.g[ir + 1] * tr[:, None]).astype(np.float32)
        out = rows[:, ic]
        out *= (1.0 - tc).astype(np.float32)
        nxt = rows[:, ic + 1]
        nxt *= tc.astype(np.float32)
        out += nxt
        return out


def gaussian_filter(img: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian smoothing (kernel sum 1, radius ceil(3 sigma), edges replicated)."""
    radius = max(1, int(math.ceil(3.0 * sigma)))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k = (k / k.sum()).astype(np.float32)
    out = img
    for axis in (0, 1):
        p = np.pad(out, [(radius, radius) if a == axis else (0, 0) for a in (0, 1)], mode="edge")
        n = out.shape[axis]
        acc = np.zeros_like(out, dtype=np.float32)
        for i, ki in enumerate(k):
            sl = p[i:i + n] if axis == 0 else p[:, i:i + n]
            acc += ki * sl
        out = acc
    return out


def kernel_noise_gain(sigma: float) -> float:
    """Standard deviation of white unit-variance noise after :func:`gaussian_filter` (sqrt of sum k^2)."""
    radius = max(1, int(math.ceil(3.0 * sigma)))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k /= k.sum()
    return float((k * k).sum())  # 2-D: (sum k^2)^2 variance -> sqrt gives sum k^2


def detect_stars_robust(
    image: np.ndarray,
    nsigma: float = 6.0,
    psf_sigma: float = 1.2,
    mesh: int = 32,
    max_code: float | None = None,
    saturation: float | None = None,
    max_stars: int = 400,
    min_separation: float = 2.5,
    psf_fit: bool = False,
    gain: float | np.ndarray | None = None,
    columns: bool = False,
) -> Detections:
    """Stars in a real photograph: grey or RGB, any integer depth or float, any size.

    Steps: luminance; background and noise maps (:func:`background_map`);
    a matched Gaussian filter of ``psf_sigma`` px; peaks of the filtered image
    above ``nsigma`` times its local noise; the brightest peak wins within
    ``min_separation`` px (or within a saturated blob).  A peak is dropped as a
    hot pixel or cosmic ray when its brightest pixel holds more than
    ``HOT_PIXEL_SHARPNESS`` of its 3x3 sum or its minor-axis second moment is below
    ``MIN_MINOR_VARIANCE``.  Centroids are Gaussian-windowed (iterated), in the
    frames pixel convention (centre of the top-left pixel at (0.5, 0.5)); a
    saturated star takes the plain centroid of a window covering its plateau.
    ``flux`` is the background-subtracted window sum in units of ``max_code``
    (the file's largest code: 255 for 8-bit, 65535 for 16-bit, 4095 for 12-bit
    data, default from the dtype), ``peak`` the matched-filter SNR.  ``saturation``
    is the level (same units as the data) at or above which a pixel is clipped;
    default: the image maximum when at least 3 pixels reach it.  At most
    ``max_stars`` detections, brightest first.

    ``psf_fit``: refine every centroid by a weighted least-squares fit of a
    pixel-integrated Gaussian of ``psf_sigma`` (:func:`psf_fit_centroids`: no
    pixel-phase bias, near the Cramer-Rao bound at any SNR; saturated pixels and the
    columns they bloom along are left out, so a saturated star is fitted on its
    wings) and return each star's centroid 1-sigma in ``sigma``.  ``gain``: signal
    electrons per image unit (a number or an (H, W) map) for the stars' shot noise in
    the weights and sigmas; None: background noise only.  ``columns``: remove a
    per-column offset pattern (each column's median residual) before detecting.

    Speed: with ``psf_fit`` and ``columns`` off, ``psf_sigma >= SCREEN_MIN_PSF_SIGMA`` and
    both sides at least ``SCREEN_MIN_SIZE`` px, the matched filter and the background
    are evaluated only where a 2x2-binned screen of the frame lets a peak be
    (:func:`_screened_peaks`; 2.3x faster on 1024 px 12-bit frames).  The peaks are those of
    the whole-frame filter but for faint stars near the threshold that the screen misses and
    ties between neighbouring pixels: 9 of 20,565 detections differ on the 100 frames of
    ``bench/bench_solve_image.py``, none among any frame's brightest 60.
    Otherwise (and on frames of texture, where the screen passes too much) the whole
    frame is filtered, with the same results as before the screen, bit for bit.
    """
    raw = np.asarray(image)
    lum, chan_max = _as_luminance(raw)
    h, w = lum.shape
    if max_code is None:
        max_code = float(np.iinfo(raw.dtype).max) if np.issubdtype(raw.dtype, np.integer) else 1.0
    quantum = 1.0 if np.issubdtype(raw.dtype, np.integer) else 0.0
    at_top = None
    if saturation is None:
        top = float(chan_max.max()) if chan_max.size else 0.0
        at_top = chan_max >= top
        saturation = top if np.count_nonzero(at_top) >= 3 else math.inf
    empty = np.zeros(0)
    none = Detections(empty, empty, empty, empty, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
    if h < 8 or w < 8:
        return none
    gn = kernel_noise_gain(psf_sigma)
    codes = raw if raw.ndim == 2 else None
    found = None
    if not (psf_fit or columns) and psf_sigma >= SCREEN_MIN_PSF_SIGMA and min(h, w) >= SCREEN_MIN_SIZE:
        med, sig, mesh_px = background_grids(lum, mesh, quantum, codes)
        bg_grid, noise_grid = _Bilinear(med, mesh_px), _Bilinear(sig, mesh_px)
        found = _screened_peaks(lum, bg_grid, noise_grid, psf_sigma, nsigma)
    if found is not None:  # the matched filter evaluated near the screened blocks only
        cand, strength_all = found
        resid = noise = None

        def resid_at(rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
            return lum[rr, cc] - bg_grid.at(rr, cc).astype(np.float32)

        def noise_at(rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
            return np.maximum(noise_grid.at(rr, cc).astype(np.float32), np.float32(1e-12))

        r0, c0 = np.divmod(cand, w)
        strength = strength_all
    else:  # the whole frame: full background, noise and filtered images
        bg, noise = background_map(lum, mesh, quantum, codes)
        if columns:  # fixed column offsets (a CMOS readout's): each column's median residual, stars being few
            lum = lum - np.median(lum - bg, axis=0)[None, :].astype(np.float32)
            bg, noise = background_map(lum, mesh, quantum)
        resid = lum - bg
        filt = gaussian_filter(resid, psf_sigma)
        snr = filt / (noise * np.float32(gn))
        cand = np.flatnonzero(snr.ravel() > nsigma)
        if cand.size == 0:
            return none
        r0, c0 = np.divmod(cand, w)
        fv = filt.ravel()
        is_max = np.ones(cand.size, dtype=bool)
        for dr, dc in _NEIGHBOURS_8:
            rr, cc = np.clip(r0 + dr, 0, h - 1), np.clip(c0 + dc, 0, w - 1)
            is_max &= fv[cand] >= fv[rr * w + cc]
        is_max &= (r0 >= 2) & (r0 < h - 2) & (c0 >= 2) & (c0 < w - 2)  # the filter's edge padding is correlated noise
        r0, c0 = r0[is_max], c0[is_max]
        strength = fv[r0 * w + c0]

        def resid_at(rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
            return resid[rr, cc]

        def noise_at(rr: np.ndarray, cc: np.ndarray) -> np.ndarray:
            return noise[rr, cc]

    if r0.size == 0:
        return none
    order = np.argsort(-strength, kind="stable")[: 4 * max_stars]
    r0, c0, strength = r0[order], c0[order], strength[order]
    sat_pix = at_top if at_top is not None and saturation != math.inf else chan_max >= saturation
    # per peak: saturated blob size in a 21x21 box (few pixels in general)
    sat_r = np.zeros(r0.size)
    if sat_pix.any():
        near = np.zeros(r0.size, dtype=bool)  # only a plateau under the peak itself counts (not a clipped hot pixel nearby)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                near |= sat_pix[np.clip(r0 + dr, 0, h - 1), np.clip(c0 + dc, 0, w - 1)]
        for i in np.flatnonzero(near):
            box = sat_pix[max(0, r0[i] - 10):r0[i] + 11, max(0, c0[i] - 10):c0[i] + 11]
            sat_r[i] = math.sqrt(int(box.sum()) / math.pi)
    # non-maximum suppression, brightest first (greedy: a kept peak removes the fainter ones within its radius)
    radius = np.maximum(min_separation, sat_r * 1.5 + 1.0)
    keep = _suppress(r0, c0, radius)
    r0, c0, sat_r, strength = r0[keep], c0[keep], sat_r[keep], strength[keep]
    # hot pixels and cosmic rays: shape tests on the raw residual around the brightest pixel
    hw = 2
    offs = np.arange(-hw, hw + 1)
    rr = np.clip(r0[:, None, None] + offs[None, :, None], 0, h - 1)
    cc = np.clip(c0[:, None, None] + offs[None, None, :], 0, w - 1)
    win = resid_at(rr, cc).astype(np.float64)
    inner = win[:, 1:4, 1:4]
    top = inner.reshape(len(r0), -1).max(axis=1)
    s3 = np.clip(inner, 0, None).reshape(len(r0), -1).sum(axis=1)
    sharp = np.where(s3 > 0, top / np.maximum(s3, 1e-30), 1.0)
    wpos = np.clip(win, 0, None)
    tot = np.maximum(wpos.sum(axis=(1, 2)), 1e-30)
    yy, xx = offs[None, :, None].astype(np.float64), offs[None, None, :].astype(np.float64)
    my = (wpos * yy).sum(axis=(1, 2)) / tot
    mx = (wpos * xx).sum(axis=(1, 2)) / tot
    vyy = (wpos * (yy - my[:, None, None]) ** 2).sum(axis=(1, 2)) / tot
    vxx = (wpos * (xx - mx[:, None, None]) ** 2).sum(axis=(1, 2)) / tot
    vxy = (wpos * (yy - my[:, None, None]) * (xx - mx[:, None, None])).sum(axis=(1, 2)) / tot
    minor = 0.5 * (vxx + vyy) - np.sqrt(0.25 * (vxx - vyy) ** 2 + vxy ** 2)
    saturated = sat_r > 0
    star = (sharp <= HOT_PIXEL_SHARPNESS) & (minor >= MIN_MINOR_VARIANCE)
    r0, c0, sat_r, strength, saturated = r0[star], c0[star], sat_r[star], strength[star], saturated[star]
    r0, c0, sat_r, strength, saturated = (a[:max_stars] for a in (r0, c0, sat_r, strength, saturated))
    n = r0.size
    if n == 0:
        return none
    # Gaussian-windowed centroids (XWIN-style, converges in a few steps for a Gaussian PSF)
    hw = max(2, int(math.ceil(2.5 * psf_sigma)))
    offs = np.arange(-hw, hw + 1)
    rr = np.clip(r0[:, None, None] + offs[None, :, None], 0, h - 1)
    cc = np.clip(c0[:, None, None] + offs[None, None, :], 0, w - 1)
    inside = ((r0[:, None, None] + offs[None, :, None]) == rr) & ((c0[:, None, None] + offs[None, None, :]) == cc)
    win = np.where(inside, resid_at(rr, cc), 0.0).astype(np.float64)
    py, px = rr + 0.5, cc + 0.5
    yc, xc = r0 + 0.5, c0 + 0.5
    s2 = 2.0 * psf_sigma ** 2
    for _ in range(4):
        wgt = np.exp(-((py - yc[:, None, None]) ** 2 + (px - xc[:, None, None]) ** 2) / s2) * win
        sw = wgt.sum(axis=(1, 2))
        ok = sw > 0
        dy = np.where(ok, (wgt * (py - yc[:, None, None])).sum(axis=(1, 2)) / np.where(ok, sw, 1.0), 0.0)
        dx = np.where(ok, (wgt * (px - xc[:, None, None])).sum(axis=(1, 2)) / np.where(ok, sw, 1.0), 0.0)
        yc = yc + np.clip(2.0 * dy, -1.0, 1.0)
        xc = xc + np.clip(2.0 * dx, -1.0, 1.0)
    flux = win.sum(axis=(1, 2))
    noise_pk = noise_at(np.clip(r0, 0, h - 1), np.clip(c0, 0, w - 1))
    npix = (win > nsigma * noise_pk[:, None, None]).sum(axis=(1, 2))
    for i in np.flatnonzero(saturated):
        rad = int(min(15, math.ceil(sat_r[i] * 1.5) + hw))
        ra, rb = max(0, r0[i] - rad), min(h, r0[i] + rad + 1)
        ca, cb = max(0, c0[i] - rad), min(w, c0[i] + rad + 1)
        gy, gx = np.mgrid[ra:rb, ca:cb]
        box = np.clip(resid_at(gy, gx).astype(np.float64), 0, None)
        s = box.sum()
        if s > 0:
            yc[i] = float((box * (gy + 0.5)).sum() / s)
            xc[i] = float((box * (gx + 0.5)).sum() / s)
            flux[i] = s
            npix[i] = int((box > 0).sum())
    sigma = None
    if psf_fit:
        sat_r_fit = np.where(saturated, sat_r, 0.0)
        xc, yc, sigma = psf_fit_centroids(resid, noise, xc, yc, psf_sigma, gain, sat_pix, sat_r_fit)
    snr_peak = strength / (noise_pk * gn)
    rank = np.argsort(-np.where(saturated, np.inf, 0.0) - flux, kind="stable")
    # brightest first: saturated stars, then by flux
    return Detections(col=xc[rank], row=yc[rank], flux=flux[rank] / max_code, peak=snr_peak[rank],
                      npix=npix[rank].astype(np.int64), saturated=saturated[rank],
                      sigma=None if sigma is None else sigma[rank])


SCREEN_MIN_PSF_SIGMA = 1.0
"""Narrower matched filters (undersampled stars) are run over the whole frame: the 2x2 screen loses too much SNR."""

SCREEN_MIN_SIZE = 64
"""Frames smaller than this (px, either side) are filtered whole."""

SCREEN_FRACTION = 0.55
"""The 2x2-binned screen keeps blocks above this fraction of ``nsigma`` of its own noise.

A star's binned SNR at the block holding its full-resolution peak is at least 0.55
of the full SNR (a 1.2 px filter; 0.7 for a star as wide as the filter), so every
peak above ``nsigma`` passes with a margin; noise passes in 0.4% of blocks.
"""

SCREEN_MAX_BLOCKS = 1 / 16
"""Above this fraction of the blocks passing the screen (a frame of texture, not stars) the whole frame is filtered."""


def _gauss_kernel(sigma: float, truncate: float = 3.0) -> tuple[np.ndarray, int]:
    """The float32 kernel of :func:`gaussian_filter` (radius ``ceil(truncate * sigma)``) and its radius."""
    radius = max(1, int(math.ceil(truncate * sigma)))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return (k / k.sum()).astype(np.float32), radius


def _gauss_folded(img: np.ndarray, k: np.ndarray, rad: int) -> np.ndarray:
    """:func:`gaussian_filter` by the symmetric kernel ``k`` of radius ``rad`` (edges replicated), taps folded, float32 in place."""
    a = np.asarray(img, dtype=np.float32)
    n, m = a.shape
    p = np.empty((n + 2 * rad, m), dtype=np.float32)
    p[rad:rad + n] = a
    p[:rad] = a[0]
    p[rad + n:] = a[-1]
    tmp = np.empty((n, m), dtype=np.float32)
    q = np.empty((n, m + 2 * rad), dtype=np.float32)
    mid = q[:, rad:rad + m]
    np.multiply(p[rad:rad + n], k[rad], out=mid)
    for j in range(1, rad + 1):
        np.add(p[rad - j:rad - j + n], p[rad + j:rad + j + n], out=tmp)
        tmp *= k[rad + j]
        mid += tmp
    q[:, :rad] = mid[:, :1]
    q[:, rad + m:] = mid[:, -1:]
    out = q[:, rad:rad + m] * k[rad]
    for j in range(1, rad + 1):
        np.add(q[:, rad - j:rad - j + m], q[:, rad + j:rad + j + m], out=tmp)
        tmp *= k[rad + j]
        out += tmp
    return out


def _screened_peaks(lum: np.ndarray, bg: _Bilinear, noise: _Bilinear, psf_sigma: float,
                    nsigma: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The matched-filter peaks of :func:`detect_stars_robust` found through a 2x2-binned screen.

    The frame is binned 2x2 and filtered at 0.6 of the PSF width (binned px, kernel cut at
    2.5 sigma); the
    blocks that are local maxima of that response (ties kept) with an SNR above
    ``SCREEN_FRACTION * nsigma`` (of the binned noise, white noise assumed: correlated
    noise only lets more blocks through) are then filtered at full resolution over
    the block and its 8 neighbours, with the kernel and the edge replication of
    :func:`gaussian_filter`.  The filter acts on the luminance; the background (bilinear
    in the cells, so a symmetric filter leaves it unchanged) is subtracted after, as a
    plane through each patch for the peak test and exactly at the peaks.  A pixel is a
    peak when its response is at least that of its 8 neighbours, its SNR above
    ``nsigma`` and it lies 2 px from the edge or more, as on the whole frame.  Returns
    (flat indices in raster order, background-subtracted responses), or None when too
    many blocks pass (the caller filters the whole frame).
    """
    h, w = lum.shape
    hb, wb = h // 2, w // 2
    pairs = lum[0:2 * hb:2] + lum[1:2 * hb:2]  # whole rows first: contiguous reads
    binned = pairs[:, 0:2 * wb:2] + pairs[:, 1:2 * wb:2]
    kb, rb = _gauss_kernel(0.6 * psf_sigma, 2.5)  # the screen's kernel need not be the filter's
    fb = _gauss_folded(binned, kb, rb)
    # threshold at the block centres (pixel 2I + 0.5): 4 background levels + the screen's SNR in noise units
    # (the binned noise: 2 sigma, times the kernel's gain); both grids interpolate alike, so one combined grid
    k_noise = SCREEN_FRACTION * nsigma * 2.0 * float((kb.astype(np.float64) ** 2).sum())
    combined = _Bilinear(4.0 * bg.g[:-1, :-1] + k_noise * noise.g[:-1, :-1], bg.mesh)
    centre = 2.0 * np.arange(max(hb, wb)) + 0.5
    thr = combined.rows_cols(centre[:hb], centre[:wb])
    blocks = np.flatnonzero(fb > thr)
    if blocks.size > SCREEN_MAX_BLOCKS * hb * wb:
        return None
    if blocks.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32)
    # each passing block at full resolution: its 2x2 pixels and their neighbours (pixels 2I - 1 .. 2I + 2),
    # laid out (row, column, block) so that every step runs over all blocks at once
    bi, bj = np.divmod(blocks, wb)
    k, rad = _gauss_kernel(psf_sigma)
    offs = np.arange(-1 - rad, 3 + rad)
    rows = np.clip(2 * bi[None, :] + offs[:, None], 0, h - 1)
    cols = np.clip(2 * bj[None, :] + offs[:, None], 0, w - 1)
    patch = lum.ravel().take(rows[:, None, :] * w + cols[None, :, :])  # (4 + 2R, 4 + 2R, M)
    vert = k[0] * patch[0:4]
    for t in range(1, 2 * rad + 1):
        vert += k[t] * patch[t:t + 4]
    filt = k[0] * vert[:, 0:4]
    for t in range(1, 2 * rad + 1):
        filt += k[t] * vert[:, t:t + 4]  # (4, 4, M), the tap order of gaussian_filter
    # the background as a plane through each patch (value at the block centre, slopes over 8 px)
    rc, cc = 2.0 * bi + 0.5, 2.0 * bj + 0.5
    n = bi.size
    at = bg.at(np.concatenate([rc, rc + 4.0, rc - 4.0, rc, rc]), np.concatenate([cc, cc, cc, cc + 4.0, cc - 4.0]))
    b0, gr, gc = at[:n], (at[n:2 * n] - at[2 * n:3 * n]) / 8.0, (at[3 * n:4 * n] - at[4 * n:]) / 8.0
    d = np.arange(4, dtype=np.float64) - 1.5
    plane = b0 + gr * d[:, None, None] + gc * d[None, :, None]
    resp = filt - plane.astype(np.float32)
    mid = resp[1:3, 1:3]
    peak = mid > -np.inf
    for dr, dc in _NEIGHBOURS_8:
        peak &= mid >= resp[1 + dr:3 + dr, 1 + dc:3 + dc]
    ii, jj, m = np.nonzero(peak)
    pr, pc = 2 * bi[m] + ii, 2 * bj[m] + jj
    inside = (pr >= 2) & (pr < h - 2) & (pc >= 2) & (pc < w - 2)
    pr, pc, m, ii, jj = pr[inside], pc[inside], m[inside], ii[inside], jj[inside]
    val = filt[ii + 1, jj + 1, m] - bg.at(pr, pc).astype(np.float32)
    nz = np.maximum(noise.at(pr, pc).astype(np.float32), np.float32(1e-12))
    ok = val / (nz * np.float32(kernel_noise_gain(psf_sigma))) > nsigma
    flat = pr[ok] * w + pc[ok]
    o = np.argsort(flat, kind="stable")  # raster order, as on the whole frame
    return flat[o], val[ok][o]


def _suppress(r0: np.ndarray, c0: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Greedy non-maximum suppression of peaks sorted brightest first: peak i, if kept, drops every later j within ``radius[i]``.

    The same result as visiting every peak in turn; only the pairs closer than the
    largest radius (a k-d tree finds them) are visited.
    """
    keep = np.ones(r0.size, dtype=bool)
    if r0.size < 2:
        return keep
    from scipy.spatial import cKDTree

    pts = np.stack([r0, c0], axis=1).astype(np.float64)
    pairs = cKDTree(pts).query_pairs(float(radius.max()) * (1 + 1e-9) + 1e-9, output_type="ndarray")
    if pairs.size == 0:
        return keep
    i, j = pairs.min(axis=1), pairs.max(axis=1)
    d2 = (r0[j] - r0[i]) ** 2 + (c0[j] - c0[i]) ** 2
    close = ~(d2 > radius[i] ** 2)
    i, j = i[close], j[close]
    o = np.lexsort((j, i))
    for a, b in zip(i[o].tolist(), j[o].tolist()):
        if keep[a]:
            keep[b] = False
    return keep


PSF_FIT_ITERATIONS = 6
"""Gauss-Newton steps of the PSF fit (it converges in 3-4 from the windowed centroid)."""


def _pixel_profile(edges: np.ndarray, centre: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Share of a unit 1-D Gaussian (centre, sigma) on each pixel [e, e + 1) and its derivative in the centre."""
    from scipy.special import erf

    t = (edges - centre) / sigma
    cdf = 0.5 * erf(t / math.sqrt(2.0))
    pdf = np.exp(-0.5 * t * t) / (sigma * math.sqrt(2.0 * math.pi))
    return cdf[..., 1:] - cdf[..., :-1], pdf[..., :-1] - pdf[..., 1:]


def _fit_batch(resid: np.ndarray, noise: np.ndarray, xc: np.ndarray, yc: np.ndarray, sigma: float,
               gain: np.ndarray | float | None, sat_pix: np.ndarray | None, hw: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(col, row, 1-sigma) of a batch of stars fitted in (2 hw + 1)^2 windows; unchanged (sigma inf) where the fit fails."""
    h, w = resid.shape
    n = xc.size
    r0 = np.floor(yc).astype(np.int64)
    c0 = np.floor(xc).astype(np.int64)
    offs = np.arange(-hw, hw + 1)
    ri, ci = r0[:, None] + offs, c0[:, None] + offs  # (n, k) pixel rows and columns
    rc, cc = np.clip(ri, 0, h - 1), np.clip(ci, 0, w - 1)
    valid = (ri == rc)[:, :, None] & (ci == cc)[:, None, :]
    data = resid[rc[:, :, None], cc[:, None, :]].astype(np.float64)
    var_bg = noise[rc[:, :, None], cc[:, None, :]].astype(np.float64) ** 2
    if sat_pix is not None:
        sat = sat_pix[rc[:, :, None], cc[:, None, :]] & valid
        valid &= ~sat.any(axis=1, keepdims=True)  # a saturated pixel's column holds its bloom: left out whole
    if gain is None:
        g = None
    elif np.ndim(gain) == 0:
        g = float(gain)
    else:
        g = np.asarray(gain, dtype=np.float64)[rc[:, :, None], cc[:, None, :]]
    edges_r = np.concatenate([ri, ri[:, -1:] + 1], axis=1).astype(np.float64)
    edges_c = np.concatenate([ci, ci[:, -1:] + 1], axis=1).astype(np.float64)
    x, y = xc.astype(np.float64).copy(), yc.astype(np.float64).copy()
    amp = np.maximum(np.where(valid, data, 0.0).sum(axis=(1, 2)), 1e-12)
    bkg = np.zeros(n)
    wt = np.where(valid, 1.0 / np.maximum(var_bg, 1e-30), 0.0)
    cov = None
    for it in range(PSF_FIT_ITERATIONS + 1):
        py, dpy = _pixel_profile(edges_r, y[:, None], sigma)
        px, dpx = _pixel_profile(edges_c, x[:, None], sigma)
        prof = py[:, :, None] * px[:, None, :]
        model = amp[:, None, None] * prof + bkg[:, None, None]
        if g is not None:  # the star's own shot noise (the model's, not the data's: unbiased weights)
            wt = np.where(valid, 1.0 / (np.maximum(var_bg, 1e-30) + np.maximum(amp[:, None, None] * prof, 0.0) / g), 0.0)
        jac = np.stack([amp[:, None, None] * py[:, :, None] * dpx[:, None, :], amp[:, None, None] * dpy[:, :, None] * px[:, None, :],
                        prof, np.ones_like(prof)], axis=-1).reshape(n, -1, 4)
        wv = wt.reshape(n, -1)
        a = np.einsum("npi,np,npj->nij", jac, wv, jac)
        a += np.eye(4) * 1e-12 * np.maximum(np.trace(a, axis1=1, axis2=2), 1e-300)[:, None, None]
        try:
            cov = np.linalg.inv(a)
        except np.linalg.LinAlgError:
            cov = np.linalg.pinv(a)
        if it == PSF_FIT_ITERATIONS:
            break
        r = (data - model).reshape(n, -1)
        step = np.einsum("nij,npj,np,np->ni", cov, jac, wv, r)
        x += np.clip(step[:, 0], -0.5, 0.5)
        y += np.clip(step[:, 1], -0.5, 0.5)
        amp = np.maximum(amp + step[:, 2], 1e-3 * amp)
        bkg += step[:, 3]
    sig = np.sqrt(np.clip(0.5 * (cov[:, 0, 0] + cov[:, 1, 1]), 0.0, None))
    bad = (~np.isfinite(x) | ~np.isfinite(y) | ~np.isfinite(sig) | (np.hypot(x - xc, y - yc) > 1.5)
           | (valid.sum(axis=(1, 2)) < 6))
    return np.where(bad, xc, x), np.where(bad, yc, y), np.where(bad, np.inf, sig)


def psf_fit_centroids(resid: np.ndarray, noise: np.ndarray, xc: np.ndarray, yc: np.ndarray, psf_sigma: float,
                      gain: float | np.ndarray | None = None, sat_pix: np.ndarray | None = None,
                      sat_radius: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroids by a weighted least-squares fit of a pixel-integrated Gaussian (sigma ``psf_sigma``) plus a constant.

    ``resid``: the background-subtracted image; ``noise``: its per-pixel background sigma;
    ``(xc, yc)``: starting centroids (frames convention).  Each pixel is weighted by the
    inverse of its variance, background plus the model's shot noise (``gain``: electrons
    per image unit; None: background only), which makes the fit the maximum-likelihood one
    for Gaussian-approximated Poisson counts.  Windows are ``ceil(3 psf_sigma)`` px in
    half-width (saturated stars: wide enough to reach past the plateau); saturated
    pixels and their columns are left out.  Returns (col, row, sigma), sigma the fit's
    per-axis 1-sigma from its Fisher information (inf where the fit failed, the
    starting centroid kept).
    """
    xc = np.asarray(xc, dtype=np.float64)
    yc = np.asarray(yc, dtype=np.float64)
    col, row, sig = xc.copy(), yc.copy(), np.full(xc.size, np.inf)
    if xc.size == 0:
        return col, row, sig
    hw = max(2, int(math.ceil(3.0 * psf_sigma)))
    sat_radius = np.zeros(xc.size) if sat_radius is None else np.asarray(sat_radius, dtype=np.float64)
    plain = sat_radius <= 0
    if plain.any():
        col[plain], row[plain], sig[plain] = _fit_batch(resid, noise, xc[plain], yc[plain], psf_sigma, gain, sat_pix, hw)
    for i in np.flatnonzero(~plain):  # few: one at a time, each in its own window
        k = int(min(20, math.ceil(sat_radius[i] * 1.5) + hw + 1))
        c, r, s = _fit_batch(resid, noise, xc[i:i + 1], yc[i:i + 1], psf_sigma, gain, sat_pix, k)
        col[i], row[i], sig[i] = c[0], r[0], s[0]
    return col, row, sig
