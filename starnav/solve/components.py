"""Connected components of a thresholded image: labelling, deblending blended stars, growing into the PSF wings.

Each step comes in two forms: over the whole image (:func:`label_components`,
:func:`deblend`, :func:`grow_labels`), and over the pixels above threshold and their
neighbours only (:func:`_label_sparse`, :func:`_deblend_sparse`, :func:`_grow_sparse`), which
:func:`starnav.solve.detect.detect_stars` runs and which give the same labels.  Labels are
1..K in raster order of each component's first pixel (0: background).  Pure numpy (scipy's
``ndimage`` where it is installed).
"""

from __future__ import annotations

import numpy as np

_NEIGHBOURS_8 = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]
_NEIGHBOURS_4 = [(-1, 0), (1, 0), (0, -1), (0, 1)]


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
