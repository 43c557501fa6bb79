"""The detector's exact model: cosmic-ray tracks, the full well with blooming, Poisson shot noise where it skews, dead pixels.

What the Gaussian of the background pass leaves out (Janesick, *Photon Transfer*, SPIE 2007,
ch. 2-5, for the terms): the pixels that take these are few (cosmic-ray samples, pixels whose
light may reach the full well, strongly skewed ones), and each function here works on them,
or on an image for the pass-by-pass model.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from starnav.sensor import kernels_exact
from starnav.sensor.model import Sensor

MIP_ELECTRONS_PER_UM = 80.0
"""Electron-hole pairs a minimum-ionising particle frees per um of silicon (PDG, Passage of particles through matter)."""


def cosmic_tracks(rng: np.random.Generator, sensor: Sensor, width: int, height: int | None = None) -> list[tuple[np.ndarray, float]]:
    """The cosmic-ray hits of one exposure as (flat pixel indices of the track's samples, e- per sample), one per track.

    Hits ~ Poisson(rate x sensor area x t); each a straight track from a random point in
    a random direction, length exponential with mean ``cosmic_length_px`` (at least
    one pixel), depositing ``cosmic_e`` electrons per pixel of path.  ``height``: rows of a
    non-square sensor (H, W); default square.  The draws are those of :func:`cosmic_rays`.
    """
    if sensor.cosmic_rate_cm2_s <= 0 or sensor.cosmic_e <= 0:
        return []
    square = height is None or height == width
    height = width if height is None else int(height)
    if square:
        area_cm2 = (width * sensor.pixel_um * 1e-4) ** 2
    else:
        area_cm2 = (width * sensor.pixel_um * 1e-4) * (height * sensor.pixel_um * 1e-4)
    n = int(rng.poisson(sensor.cosmic_rate_cm2_s * area_cm2 * sensor.exposure_s))
    tracks = []
    for _ in range(n):
        if square:
            x0, y0 = rng.uniform(0, width, size=2)
        else:
            x0, y0 = rng.uniform(0, 1, size=2) * np.array([width, height])
        ang = rng.uniform(0, 2 * math.pi)
        length = max(1.0, float(rng.exponential(sensor.cosmic_length_px)))
        k = max(2, int(math.ceil(length * 4)))
        s = (np.arange(k) + 0.5) / k * length
        xs, ys = x0 + s * math.cos(ang), y0 + s * math.sin(ang)
        ok = (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height)
        tracks.append((ys[ok].astype(np.int64) * width + xs[ok].astype(np.int64), sensor.cosmic_e * length / k))
    return tracks


def cosmic_rays(rng: np.random.Generator, sensor: Sensor, width: int, height: int | None = None) -> np.ndarray | None:
    """Electrons (W, W) of the cosmic-ray hits of one exposure, or None (:func:`cosmic_tracks` on an image).

    Hits ~ Poisson(rate x sensor area x t); each a straight track from a random point in
    a random direction, length exponential with mean ``cosmic_length_px`` (at least
    one pixel), depositing ``cosmic_e`` electrons per pixel of path.  ``height``: rows of a
    non-square sensor (H, W); default square.
    """
    tracks = cosmic_tracks(rng, sensor, width, height)
    if not tracks:
        return None
    height = width if height is None else int(height)
    img = np.zeros(height * width, dtype=np.float32)
    for idx, value in tracks:
        np.add.at(img, idx, value)
    return img.reshape(height, width)


def sorted_distinct(parts: list[np.ndarray]) -> np.ndarray:
    """np.unique of the concatenated integer arrays ``parts`` (int64, sorted, distinct); a few dozen values by a Python set
    (a frame's exact pixels: np.unique's fixed cost is most of the work there)."""
    if sum(p.size for p in parts) > 256:
        return np.unique(np.concatenate(parts)).astype(np.int64, copy=False)
    values: set[int] = set()
    for p in parts:
        values.update(p.tolist())
    return np.array(sorted(values), dtype=np.int64)


def bloom_windows(idx: np.ndarray, e: np.ndarray, var: np.ndarray, charge: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
                  h: int, w: int, full_well: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blooming on windows of rows: the exact pixels ``idx`` (flat, distinct; charge ``e``, variance ``var``, float32) with
    every column holding an over-full one bloomed, as (pixels, charge, variance).

    Each such column is taken from BLOOM_WINDOW_MARGIN rows above its first over-full pixel
    to as many below its last (``charge`` gives the charge and variance at sorted flat
    pixels), bloomed (:func:`bloom`), and taken again with the margin x 4 while a window's
    end row (not the image's) is left at the full well, where the spill may have gone on:
    so the spill stays inside, and the window's values are those of the whole column
    bloomed, the rows beyond it unchanged.  The exact pixels inside a window are replaced by
    its rows; the others are kept as they are (none is over-full: every over-full pixel is in
    a window).  :func:`starnav.sensor.kernels_exact._exact_codes` computes the same windows.
    """
    over = e > np.float32(full_well)
    rows, cols_of = np.divmod(idx[over], w)
    cols = np.unique(cols_of)
    first = np.full(w, h, dtype=np.int64)
    last = np.full(w, -1, dtype=np.int64)
    np.minimum.at(first, cols_of, rows)
    np.maximum.at(last, cols_of, rows)
    margin = np.full(cols.size, kernels_exact.BLOOM_WINDOW_MARGIN, dtype=np.int64)
    lo, hi = np.empty(cols.size, dtype=np.int64), np.empty(cols.size, dtype=np.int64)
    windows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    pending = list(range(cols.size))
    while pending:
        for j in pending:
            lo[j] = max(first[cols[j]] - margin[j], 0)
            hi[j] = min(last[cols[j]] + 1 + margin[j], h)
        window_idx = np.concatenate([np.arange(lo[j], hi[j], dtype=np.int64) * w + cols[j] for j in pending])
        order = np.argsort(window_idx)
        be, bv = np.empty(window_idx.size, dtype=np.float32), np.empty(window_idx.size, dtype=np.float32)
        be[order], bv[order] = charge(window_idx[order])
        at, still = 0, []
        for j in pending:
            n_rows = int(hi[j] - lo[j])
            column = bloom(be[at:at + n_rows].reshape(n_rows, 1).copy(), full_well)[:, 0]
            if (lo[j] == 0 or float(column[0]) < full_well) and (hi[j] == h or float(column[-1]) < full_well):
                windows.append((window_idx[at:at + n_rows], column, bv[at:at + n_rows]))
            else:
                margin[j] *= 4
                still.append(j)
            at += n_rows
        pending = still
    slot = np.full(w, -1, dtype=np.int64)
    slot[cols] = np.arange(cols.size)
    r, c = np.divmod(idx, w)
    s = slot[c]
    inside = (s >= 0) & (lo[np.maximum(s, 0)] <= r) & (r < hi[np.maximum(s, 0)])
    keep = ~inside
    return (np.concatenate([idx[keep]] + [x[0] for x in windows]), np.concatenate([e[keep]] + [x[1] for x in windows]),
            np.concatenate([var[keep]] + [x[2] for x in windows]))


def bloom(e: np.ndarray, full_well: float) -> np.ndarray:
    """Charge above the full well spills along its column, half up and half down, filling the nearest pixels with room.

    Each run of over-full pixels in a column gives its excess to the pixels beyond its two
    ends, each filled to the full well in turn; charge reaching the array's ends is lost.
    """
    over_cols = np.flatnonzero((e > full_well).any(axis=0))
    if over_cols.size == 0:
        return e
    cols, rows = np.nonzero((e[:, over_cols] > full_well).T)  # column by column, top to bottom
    rows, cols = rows.tolist(), over_cols[cols].tolist()
    fw = float(full_well)
    n = e.shape[0]
    k = 0
    while k < len(rows):  # one column at a time, in double precision (Python floats), touching only the pixels it changes
        c = cols[k]
        col = e[:, c]
        v: dict[int, float] = {}
        end = k
        while end < len(rows) and cols[end] == c:
            end += 1
        idx = rows[k:end]
        k = end
        start = 0
        while start < len(idx):  # each run of over-full pixels, top to bottom
            stop = start + 1
            while stop < len(idx) and idx[stop] == idx[stop - 1] + 1:
                stop += 1
            a, b = idx[start], idx[stop - 1]
            start = stop
            excess = 0.0
            for i in range(a, b + 1):
                excess += v.get(i, float(col[i])) - fw
                v[i] = fw
            for step, i in ((-1, a - 1), (1, b + 1)):
                left = 0.5 * excess
                while left > 0 and 0 <= i < n:
                    x = v.get(i, float(col[i]))
                    take = min(max(fw - x, 0.0), left)
                    v[i] = x + take
                    left -= take
                    i += step
        at = list(v)
        col[at] = [v[i] for i in at]
    return e


SKEW_MAX = 1.0 / math.sqrt(50.0)
"""A pixel's scene shot noise is drawn as one Gaussian with its other noise where that drops a skewness of at most this.

The exact pixel is Poisson(lam) + N(bg, bg + read^2) (the background's shot noise and the
read noise are a Gaussian already); its skewness is lam / (lam + bg + read^2)^1.5.  Where
that is at most SKEW_MAX = 1/sqrt(50) = 0.141, the skewness of a Poisson of mean 50, the
pixel is drawn as N(bg + lam, bg + lam + read^2): the same mean and variance, the third
cumulant dropped.  With no other noise this is exact Poisson below 50 e- and the Gaussian
from 50 e- on; with read^2 + bg >= 7.41 e^2 (the built-in sensors: 900 and 9) no pixel is
skewed more than SKEW_MAX (the maximum of lam / (lam + c)^1.5, at lam = 2c, is 0.385 / sqrt(c))
and no Poisson draw is made.  Error: at the threshold the rounded Gaussian's CDF is within
0.0094 of the exact pixel's (Poisson(50) alone; 0.0094 too at read noise 1 or 2 e-, on
either side of its exact range), 0.0066 at lam = 100, less as the skewness falls (about
gamma phi(0) / 6); mean and variance exact (tests/test_sensor_speed_equivalence.py).
"""
SHOT_EXACT_MIN_VAR = (2.0 / (3.0 * math.sqrt(3.0)) / SKEW_MAX) ** 2
"""read^2 (e^2) from which no pixel's shot noise can be skewed by more than SKEW_MAX (7.41 e^2): no Poisson draw at all."""


def shot_exact(lam: np.ndarray, gauss_var: np.ndarray, read2: float) -> np.ndarray:
    """Indices of the pixels whose scene shot noise (``lam`` e-) is drawn as an exact Poisson count (:data:`SKEW_MAX`).

    ``gauss_var``: each pixel's other noise variance (background shot noise + read^2, e^2).
    Skewness lam / (lam + c)^1.5 > SKEW_MAX, as lam^2 > SKEW_MAX^2 (lam + c)^3.  Empty
    when ``read2`` >= SHOT_EXACT_MIN_VAR (no pixel can be that skewed).
    """
    if read2 >= SHOT_EXACT_MIN_VAR or lam.size == 0:
        return np.zeros(0, dtype=np.int64)
    t = lam + gauss_var
    return np.flatnonzero(lam * lam > np.float32(SKEW_MAX ** 2) * (t * t * t))


def dead_mask(sensor: Sensor, patterns: dict[str, np.ndarray] | None, h: int, w: int) -> np.ndarray | None:
    """(h, w) bool: the dead pixels and dead columns of this sensor and camera; None where it has none."""
    if patterns is None or (sensor.dead_pixel_fraction <= 0 and sensor.dead_columns <= 0):
        return None
    mask = np.zeros((h, w), dtype=bool)
    if sensor.dead_pixel_fraction > 0:
        mask |= patterns["dead"] < sensor.dead_pixel_fraction
    if sensor.dead_columns > 0:
        mask[:, patterns["dead_order"][:sensor.dead_columns]] = True
    return mask
