"""Compiled kernels (numba) of the sensor model's exact pass: the exact pixels' charge, the full well and blooming, their codes.

The pass that :func:`starnav.sensor.pipeline.apply_sensor` runs last on the few pixels that
need the exact model (cosmic-ray samples, pixels whose light may reach the full well, the
normal draw's outer bins), and its look-ups of the scene's electrons at any pixel.  Plain
Python over numpy arrays, compiled with numba (:mod:`starnav.jit`) as :mod:`starnav.sensor.kernels`
is: the same float32 operations in the same order either way (``tests/test_kernels.py``).
"""

from __future__ import annotations

import numpy as np

from starnav.jit import KernelSet

BLOOM_WINDOW_MARGIN = 16
"""Rows above and below a column's over-full pixels that blooming first takes (x 4 each time its spill reaches the edge)."""


def _sparse_lookup(q: np.ndarray, lam: np.ndarray, idx: np.ndarray, marks: np.ndarray, out: np.ndarray) -> None:
    """out[j] = lam[k] where q[k] == idx[j], 0 where idx[j] is not in q (q distinct; idx sorted, distinct).

    ``marks``: a bitmap of the frame's pixels (uint64 words, all 0; 32 KB at 512 x 512: it
    stays in cache), returned so: idx's pixels are marked in it, q's entries tested against it
    and a hit placed by bisection in idx (one pass over the lit pixels, no dense image).
    """
    one = np.uint64(1)
    for j in range(idx.size):
        i = np.uint64(idx[j])
        marks[i >> np.uint64(6)] |= one << (i & np.uint64(63))
        out[j] = 0.0
    for k in range(q.size):
        i = np.uint64(q[k])
        if (marks[i >> np.uint64(6)] >> (i & np.uint64(63))) & one:
            out[np.searchsorted(idx, q[k])] = lam[k]
    for j in range(idx.size):
        marks[np.uint64(idx[j]) >> np.uint64(6)] = np.uint64(0)


def _scene_lookup(q: np.ndarray, lam: np.ndarray, marks: np.ndarray,
                  psf: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], height: int, width: int, idx: np.ndarray,
                  out: np.ndarray) -> None:
    """out[j] = the scene e- at flat pixel idx[j] (sorted, distinct): through the optics PSF where ``psf``'s image is not empty
    (:func:`_psf_lookup`), else from the lit pixels ``q``, ``lam`` (:func:`_sparse_lookup`)."""
    if psf[0].size > 0:
        _psf_lookup(idx, psf[0], height, width, psf[1], psf[2], psf[3], psf[4], out)
    else:
        _sparse_lookup(q, lam, idx, marks, out)


def _psf_lookup(idx: np.ndarray, src: np.ndarray, height: int, width: int, dys: np.ndarray, dxs: np.ndarray, kvs: np.ndarray,
                resp: np.ndarray, out: np.ndarray) -> None:
    """out[j] = the scene electrons at flat pixel idx[j] through the optics PSF: the lam there of
    :func:`starnav.sensor.kernels._psf_background_codes`.

    The same float32 operations (the products inside the image added from 0 in tap order,
    times ``resp``, the maximum with 0), so the exact pass reads what the background pass coded.
    """
    zero = np.float32(0.0)
    for j in range(idx.size):
        i = idx[j]
        y = i // width
        x = i - y * width
        v = zero
        for k in range(dys.size):
            yy = y + dys[k]
            xx = x + dxs[k]
            if 0 <= yy < height and 0 <= xx < width:
                v = v + src[np.uint64(yy * width + xx)] * kvs[k]
        out[j] = max(v * resp[i], zero)


def _stray_at(i: int, width: int, grad_x: np.ndarray, grad_y: np.ndarray, glow_x: np.ndarray, glow_y: np.ndarray) -> np.float32:
    """The stray light (e-) at flat pixel ``i`` from its factors: max(glow_y glow_x + grad_x + grad_y, 0), float32 in that order (as
    the map)."""
    r = i // width
    c = i - r * width
    v = glow_y[r] * glow_x[c]
    v = v + grad_x[c]
    return max(v + grad_y[r], np.float32(0.0))


def _bloom_column(col: np.ndarray, full32: np.float32, full_well: float) -> None:
    """:func:`starnav.sensor.detector.bloom` on one column (float32, in place): the same runs and spills, in double precision.

    Over-full means above ``full32`` (the full well in float32, as numpy compares a float32
    image with it); the spills are computed with the full well ``full_well`` in double.
    """
    n = col.size
    fw = full_well
    work = col.astype(np.float64)
    over = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        if col[i] > full32:
            over[m] = i
            m += 1
    start = 0
    while start < m:  # each run of over-full pixels, top to bottom
        stop = start + 1
        while stop < m and over[stop] == over[stop - 1] + 1:
            stop += 1
        a, b = over[start], over[stop - 1]
        start = stop
        excess = 0.0
        for i in range(a, b + 1):
            excess += work[i] - fw
            work[i] = fw
        for side in range(2):
            step = -1 if side == 0 else 1
            i = a - 1 if side == 0 else b + 1
            left = 0.5 * excess
            while left > 0 and 0 <= i < n:
                x = work[i]
                take = min(max(fw - x, 0.0), left)
                work[i] = x + take
                left -= take
                i += step
    for i in range(n):
        col[i] = np.float32(work[i])


def _charge(idx: np.ndarray, scene: np.ndarray, bg: np.ndarray, stray: np.ndarray, stray_gain: np.ndarray,
            factors: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], cosmic: np.ndarray, read2: np.float32,
            mean: np.ndarray, var: np.ndarray) -> None:
    """Mean charge (e-) and its Gaussian variance (with the read noise) of pixels ``idx``: the charge of
    :func:`starnav.sensor.pipeline.apply_sensor` (:func:`starnav.sensor.pipeline._charge`).

    Background = dark signal ``bg`` (+ stray light x ``stray_gain``, or + stray light, where
    given: the map ``stray``, or where it is empty the ``factors`` (grad_x, grad_y, glow_x,
    glow_y; empty: none)); mean = background + ``scene`` (+ ``cosmic``, a map, or empty);
    variance = background + scene + read^2.
    """
    grad_x, grad_y, glow_x, glow_y = factors
    with_map = stray.size > 0
    with_light = with_map or glow_x.size > 0
    width = glow_x.size
    for j in range(idx.size):
        i = idx[j]
        b = bg[i]
        if with_light:
            light = stray[i] if with_map else _stray_at(i, width, grad_x, grad_y, glow_x, glow_y)
            b = light * stray_gain[i] + bg[i] if stray_gain.size > 0 else light + bg[i]
        m = b + scene[j]
        if cosmic.size > 0:
            m = m + cosmic[i]
        v = b + scene[j]
        var[j] = v + read2
        mean[j] = m


def _exact_codes(uq: np.ndarray, bg: np.ndarray, stray: np.ndarray, stray_gain: np.ndarray,
                 factors: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], q: np.ndarray,
                 lam: np.ndarray, marks: np.ndarray, psf: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                 cosmic: np.ndarray, read2: np.float32, full: np.float32,
                 full_well: float, blooming: bool, height: int, width: int, dead: np.ndarray, raw: np.ndarray, table: np.ndarray,
                 tail: np.ndarray, tail_values: np.ndarray, inv_gain: np.float32, offset: np.ndarray, adc_max: int,
                 develop: np.ndarray, stride: int, out: np.ndarray) -> None:
    """The exact model on the pixels ``uq`` (sorted, distinct) and the columns they bloom: :func:`starnav.sensor.pipeline.apply_sensor`'s.

    Charge = background (dark signal, with the stray light x ``stray_gain`` where given: the
    map ``stray``, or its ``factors`` where the map is empty, as :func:`_charge`) + the lit
    pixels' ``lam`` (looked up as :func:`_sparse_lookup`; or where ``psf`` = (image, dys, dxs,
    kvs, resp) holds an image, its electrons through the optics PSF, :func:`_psf_lookup`, as
    :func:`starnav.sensor.kernels._psf_background_codes` coded them) + ``cosmic`` (a map, or empty);
    variance = background + lam + read^2.  With ``blooming``, every column holding an
    over-full pixel is bloomed (:func:`_bloom_column`) on a window of its rows around them,
    grown until the spill stays inside (:func:`starnav.sensor.detector.bloom_windows`: the pixels it
    changes, the same values as the whole column's), else the charge is capped at the full
    well; dead pixels hold nothing but read noise; then
    (sqrt(variance) x z + charge) / gain + offset, clipped, through ``develop`` into ``out``
    (``width``, ``stride`` as :func:`starnav.sensor.kernels._background_codes`').  z: ``table[raw]``, or the exact
    draw ``tail_values`` of an outer-bin pixel (``tail``, sorted).  Float32 operation by
    operation as numpy's path, so the frames are the same.
    """
    with_dead = dead.size > 0
    m = uq.size
    e = np.empty(m, dtype=np.float32)
    var = np.empty(m, dtype=np.float32)
    scene = np.empty(m, dtype=np.float32)
    _scene_lookup(q, lam, marks, psf, height, width, uq, scene)
    _charge(uq, scene, bg, stray, stray_gain, factors, cosmic, read2, e, var)
    any_over = False
    for j in range(m):
        if e[j] > full:
            any_over = True
    pixels = uq
    if blooming and any_over:  # each over-full column's window of rows, grown until its spill stays inside (bloom_windows)
        first = np.full(width, height, dtype=np.int64)
        last = np.full(width, -1, dtype=np.int64)
        for j in range(m):
            if e[j] > full:
                r = uq[j] // width
                c = uq[j] - r * width
                first[c] = min(first[c], r)
                last[c] = max(last[c], r)
        cols = np.flatnonzero(last >= 0)
        nc = cols.size
        margin = np.full(nc, BLOOM_WINDOW_MARGIN, dtype=np.int64)
        lo = np.empty(nc, dtype=np.int64)
        hi = np.empty(nc, dtype=np.int64)
        done = np.zeros(nc, dtype=np.bool_)
        win_e = np.empty((nc, height), dtype=np.float32)
        win_v = np.empty((nc, height), dtype=np.float32)
        pending = nc
        while pending:
            count = 0
            for j in range(nc):
                if not done[j]:
                    lo[j] = max(first[cols[j]] - margin[j], 0)
                    hi[j] = min(last[cols[j]] + 1 + margin[j], height)
                    count += hi[j] - lo[j]
            idx = np.empty(count, dtype=np.int64)
            k = 0
            for j in range(nc):
                if not done[j]:
                    for r in range(lo[j], hi[j]):
                        idx[k] = r * width + cols[j]
                        k += 1
            order = np.argsort(idx)  # the look-up takes sorted pixels
            sorted_scene = np.empty(count, dtype=np.float32)
            _scene_lookup(q, lam, marks, psf, height, width, idx[order], sorted_scene)
            scene_w = np.empty(count, dtype=np.float32)
            scene_w[order] = sorted_scene
            be = np.empty(count, dtype=np.float32)
            bv = np.empty(count, dtype=np.float32)
            _charge(idx, scene_w, bg, stray, stray_gain, factors, cosmic, read2, be, bv)
            k = 0
            for j in range(nc):
                if done[j]:
                    continue
                n_rows = hi[j] - lo[j]
                column = be[k:k + n_rows].copy()
                _bloom_column(column, full, full_well)
                if ((lo[j] == 0 or np.float64(column[0]) < full_well)
                        and (hi[j] == height or np.float64(column[n_rows - 1]) < full_well)):
                    win_e[j, :n_rows] = column
                    win_v[j, :n_rows] = bv[k:k + n_rows]
                    done[j] = True
                    pending -= 1
                else:
                    margin[j] *= 4
                k += n_rows
        slot = np.full(width, -1, dtype=np.int64)
        total = 0
        for j in range(nc):
            slot[cols[j]] = j
            total += hi[j] - lo[j]
        inside = np.zeros(m, dtype=np.bool_)
        for j in range(m):
            r = uq[j] // width
            s = slot[uq[j] - r * width]
            if s >= 0 and lo[s] <= r < hi[s]:
                inside[j] = True
            else:
                total += 1
        pixels = np.empty(total, dtype=np.int64)
        e2 = np.empty(total, dtype=np.float32)
        var2 = np.empty(total, dtype=np.float32)
        k = 0
        for j in range(m):  # the exact pixels outside the windows (none of them over-full), then the windows' rows
            if not inside[j]:
                pixels[k] = uq[j]
                e2[k] = e[j]
                var2[k] = var[j]
                k += 1
        for j in range(nc):
            for r in range(lo[j], hi[j]):
                pixels[k] = r * width + cols[j]
                e2[k] = win_e[j, r - lo[j]]
                var2[k] = win_v[j, r - lo[j]]
                k += 1
        e, var = e2, var2
    else:
        for j in range(m):
            e[j] = min(e[j], full)
    top = np.float32(adc_max)
    zero = np.float32(0.0)
    pad = stride - width
    for j in range(pixels.size):
        i = pixels[j]
        ej = e[j]
        vj = var[j]
        if ej >= full:  # at the full well: its shot noise went into the spill (or was cut off), only the read noise is left
            vj = read2
        if with_dead and dead[i]:
            ej = zero
            vj = read2
        bin_ = raw[i]
        if bin_ == 0 or bin_ == 65535:
            z = tail_values[np.searchsorted(tail, i)]
        else:
            z = table[bin_]
        x = np.float32(np.sqrt(vj))
        x = x * z
        x = x + ej
        x = x * inv_gain
        x = x + offset[i]
        x = min(max(x, zero), top)
        out[i + (i // width + 1) * pad if pad else i] = develop[np.uint64(np.int64(x))]


_HELPERS = (
    "_psf_lookup",
    "_scene_lookup",
    "_stray_at",
    "_sparse_lookup",
    "_bloom_column",
    "_charge",
)
_KERNELS = {
    "exact_codes": _exact_codes,
}
kernel = KernelSet(globals(), _HELPERS, _KERNELS)
"""The compiled kernel of a name (only when :func:`starnav.jit.enabled`): a key of ``_KERNELS``, or a helper's name without its
underscore."""
