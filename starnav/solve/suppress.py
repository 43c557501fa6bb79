"""Greedy non-maximum suppression of detector peaks, pure numpy: :func:`suppress` and the pair finder :func:`close_pairs`.

The robust detector (:mod:`starnav.solve.robust`) keeps the brightest peak within each
peak's radius.  A frame full of noise peaks (warm pixels, a saturated plateau's ties)
hands it up to a few thousand peaks; this module finds the close pairs on a grid of
cells as wide as the largest radius (sorted cell keys, no k-d tree: importing
``scipy.spatial`` alone costs a fresh ``starnav solve-image`` process about 0.25 s) and
settles the greedy order in a few vectorised rounds instead of a Python loop over pairs.
"""

from __future__ import annotations

import numpy as np

MAX_ROUNDS = 64
"""Vectorised rounds before the remaining pairs are settled one by one (a chain of suppressions this long is rare)."""

_HALF_NEIGHBOURS = ((0, 1), (1, -1), (1, 0), (1, 1))
"""Cell offsets that, with the cell itself, visit every pair of neighbouring cells once."""


def close_pairs(r0: np.ndarray, c0: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """All index pairs ``(i, j)``, ``i < j``, of points closer than or as close as ``reach`` (any order of pairs).

    Points are binned in square cells of side ``reach``; only points in the same or
    adjacent cells are compared.  ``reach`` must be positive and finite.
    """
    n = r0.size
    empty = np.zeros(0, dtype=np.int64)
    if n < 2:
        return empty, empty
    r = np.asarray(r0, dtype=np.float64)
    c = np.asarray(c0, dtype=np.float64)
    cr = np.floor((r - r.min()) / reach).astype(np.int64)
    cc = np.floor((c - c.min()) / reach).astype(np.int64) + 1  # column cells from 1: offset -1 stays in its row
    ncol = int(cc.max()) + 2
    key = cr * ncol + cc
    order = np.argsort(key, kind="stable")
    ks = key[order]
    cells, start, count = np.unique(ks, return_index=True, return_counts=True)
    cell_of = np.repeat(np.arange(cells.size), count)  # each sorted point's cell number
    firsts, seconds = [], []
    # the same cell: each point with the points after it in its cell
    end = (start + count)[cell_of]
    pos = np.arange(n)
    lo, hi = pos + 1, end
    for_a, for_b = _expand(pos, lo, hi)
    firsts.append(for_a)
    seconds.append(for_b)
    for dr, dc in _HALF_NEIGHBOURS:
        target = cells + dr * ncol + dc
        at = np.searchsorted(cells, target)
        hit = at < cells.size
        hit[hit] = cells[at[hit]] == target[hit]
        lo = np.where(hit, start[np.minimum(at, cells.size - 1)], 0)[cell_of]
        hi = np.where(hit, (start + count)[np.minimum(at, cells.size - 1)], 0)[cell_of]
        for_a, for_b = _expand(pos, lo, hi)
        firsts.append(for_a)
        seconds.append(for_b)
    a = order[np.concatenate(firsts)]
    b = order[np.concatenate(seconds)]
    d2 = (r[a] - r[b]) ** 2 + (c[a] - c[b]) ** 2
    near = ~(d2 > reach * reach)
    a, b = a[near], b[near]
    return np.minimum(a, b), np.maximum(a, b)


def _expand(pos: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``(pos[k], t)`` for every ``t`` in ``[lo[k], hi[k])``."""
    length = np.maximum(hi - lo, 0)
    total = int(length.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    first = np.repeat(pos, length)
    run_start = np.cumsum(length) - length
    second = np.repeat(lo - run_start, length) + np.arange(total)
    return first, second


def suppress(r0: np.ndarray, c0: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Greedy non-maximum suppression of peaks sorted brightest first: peak i, if kept, drops every later j within ``radius[i]``.

    Returns the keep mask: exactly what visiting the peaks in order gives (a kept
    peak drops every later peak ``j`` with ``d(i, j) <= radius[i]``; a dropped one
    drops nothing).  Only the pairs closer than the largest radius are looked at
    (:func:`close_pairs`), and the order is settled in rounds: a peak whose
    brighter suppressors are all settled is dropped if one of them is kept, else kept.
    """
    n = r0.size
    keep = np.ones(n, dtype=bool)
    if n < 2:
        return keep
    rmax = float(np.max(radius))
    i, j = close_pairs(r0, c0, rmax * (1 + 1e-9) + 1e-9)
    if i.size == 0:
        return keep
    d2 = (r0[j] - r0[i]).astype(np.float64) ** 2 + (c0[j] - c0[i]).astype(np.float64) ** 2
    close = ~(d2 > np.asarray(radius, dtype=np.float64)[i] ** 2)
    i, j = i[close], j[close]
    settled = np.zeros(n, dtype=bool)
    for _ in range(MAX_ROUNDS):
        if i.size == 0:
            break
        # a peak with a kept, settled suppressor is dropped
        hit = settled[i] & keep[i]
        dropped = np.zeros(n, dtype=bool)
        dropped[j[hit]] = True
        dropped &= ~settled
        keep[dropped] = False
        settled |= dropped
        # a peak none of whose suppressors is still open is kept (the dropped ones suppress nothing)
        live = ~settled[j]
        i, j = i[live], j[live]
        waiting = np.zeros(n, dtype=bool)
        waiting[j[~settled[i]]] = True
        settled |= ~waiting
    else:
        o = np.lexsort((j, i))  # what is left, in the greedy order
        for a, b in zip(i[o].tolist(), j[o].tolist()):
            if keep[a] and not settled[b]:
                keep[b] = False
    return keep
