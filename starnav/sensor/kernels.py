"""Compiled per-pixel kernels (numba) of the sensor model: the normal bins, the background's codes, the lit pixels, stray light.

Each pass is plain Python over numpy arrays; with numba (:mod:`starnav.jit`) it runs
compiled, computing the same float32 operations in the same order, so a frame is the same
pixel for pixel either way (``tests/test_kernels.py`` compares them).  The exact pass (the
exact pixels' charge, the full well and blooming) is :mod:`starnav.sensor.kernels_exact`'s.
"""

from __future__ import annotations

import numpy as np

from starnav.jit import KernelSet

SPLITMIX_GAMMA = 0x9E3779B97F4A7C15
"""SplitMix64's increment (Steele, Lea and Flood 2014, the golden ratio in 64 bits): word k of a key is mix(key + (k + 1) x gamma)."""
SPLITMIX_MIX = (0xBF58476D1CE4E5B9, 0x94D049BB133111EB)
"""SplitMix64's two multipliers of its output function (after shifts of 30 and 27; a last shift of 31)."""


# ---------------------------------------------------------------- the sensor model's passes (plain Python, compiled)

def _splitmix_words(key: np.uint64, out: np.ndarray) -> None:
    """out[k] = SplitMix64's word k of ``key``: :func:`starnav.sensor.rng.splitmix_words`, compiled."""
    gamma, m1, m2 = np.uint64(SPLITMIX_GAMMA), np.uint64(SPLITMIX_MIX[0]), np.uint64(SPLITMIX_MIX[1])
    for k in range(out.size):
        z = key + np.uint64(k + 1) * gamma
        z = (z ^ (z >> np.uint64(30))) * m1
        z = (z ^ (z >> np.uint64(27))) * m2
        out[k] = z ^ (z >> np.uint64(31))


def _code_row(bins: np.ndarray, mu: np.ndarray, sigma: np.ndarray, table: np.ndarray, develop: np.ndarray, safe: bool,
              top: np.float32, row: np.ndarray, z: np.ndarray, adu: np.ndarray) -> None:
    """row[c] = develop[ADU of mu[c] + sigma[c] x table[bins[c]]] for one row (the arithmetic of :func:`_background_codes`).

    In three loops over the row's buffers ``z`` (float32) and ``adu`` (int32), each of the
    row's size: the normal values gathered from the table, the arithmetic (vector
    instructions: the gathers kept out of it), the development table's look-ups.
    """
    zero = np.float32(0.0)
    for c in range(row.size):  # on the row's own views: no index arithmetic to check
        z[c] = table[bins[c]]
    if safe:  # no pixel leaves 0 .. adc_max
        for c in range(row.size):
            v = sigma[c] * z[c]
            v = v + mu[c]
            adu[c] = np.int32(v)
    else:
        for c in range(row.size):
            v = sigma[c] * z[c]
            v = v + mu[c]
            v = min(max(v, zero), top)
            adu[c] = np.int32(v)
    for c in range(row.size):
        row[c] = develop[np.uint64(adu[c])]  # unsigned: no negative-index check


def _outer_bins_row(bins: np.ndarray, first: int, tail: np.ndarray, count: int) -> int:
    """One row's outer-bin pixels (raw 0 or 65535) after the ``count`` found before it: their flat indices (``first`` + column)
    into ``tail`` while it has room; returns the new count.

    Called on each row just after its codes, while its bins are in cache: a vector test of
    the whole row (an outer bin is 2 in 65,536), and a scan only of a row that holds one.
    A separate pass over the frame's bins after the codes read them again from memory.
    """
    hit = False
    for c in range(bins.size):
        b = bins[c]
        hit |= (b == 0) | (b == 65535)
    if hit:
        for c in range(bins.size):
            if bins[c] == 0 or bins[c] == 65535:
                if count < tail.size:
                    tail[count] = first + c
                count += 1
    return count


def _scene_adu(lam: np.float32, var: np.float32, mean: np.float32, z: np.float32, g2: np.float32, inv_gain: np.float32,
               top: np.float32) -> np.float32:
    """One lit pixel's ADU (before truncation): (sqrt(lam x g2 + var) x z + lam x inv_gain + mean), clipped to 0..top, float32 in
    that order.

    ``var``, ``mean``: the background's ADU variance and mean at the pixel (with its stray
    light), ``lam`` its scene electrons, ``z`` its normal value, ``g2`` = inv_gain x inv_gain.
    """
    s = lam * g2
    s = s + var
    s = np.float32(np.sqrt(s))
    s = s * z
    s = s + lam * inv_gain
    s = s + mean
    return min(max(s, np.float32(0.0)), top)


def _background_codes(raw: np.ndarray, table: np.ndarray, mean: np.ndarray, sd: np.ndarray, safe: bool, adc_max: int,
                      develop: np.ndarray, width: int, stride: int, out: np.ndarray, tail: np.ndarray, q: np.ndarray,
                      lam: np.ndarray, inv_gain: np.float32) -> int:
    """out[i] = develop[ADU of mean[i] + sd[i] x table[raw[i]]] for every pixel; the flat indices of the outer bins into ``tail``.

    The arithmetic of :func:`starnav.sensor.background._background_adu` (float32 multiply, add,
    truncation; clipped to 0..adc_max unless ``safe``), then the development table (uint8
    codes, or the identity of a uint16 table for ADU).  ``table``: the normal table with its
    two outer bins set to the innermost values (:func:`starnav.sensor.rng.clamped_normal_table`),
    so that ``safe`` holds for every pixel; the outer-bin pixels' codes are placeholders for
    the exact pass.  Row r of ``width`` pixels goes to ``out[r x stride + stride - width:]``
    (stride = width + 1: PNG scanlines, the filter byte left as it is).  Returns how many
    pixels drew an outer bin (raw 0 or 65535); the first ``tail.size`` of their indices are
    in ``tail``.

    ``q`` (flat indices, increasing), ``lam`` (their scene e-): the lit pixels, coded after
    their row with the scene's mean and shot noise added, as :func:`_scene_codes` (``mean``
    and ``sd`` the background's maps without stray light; a row's maps are still in cache).
    """
    top = np.float32(adc_max)
    g2 = inv_gain * inv_gain
    z = np.empty(width, dtype=np.float32)
    adu = np.empty(width, dtype=np.int32)
    k = 0
    n_tail = 0
    for r in range(raw.size // width):
        first = r * width
        to = r * stride + stride - width
        row = out[to:to + width]
        bins = raw[first:first + width]
        mu, sigma = mean[first:first + width], sd[first:first + width]
        _code_row(bins, mu, sigma, table, develop, safe, top, row, z, adu)
        end = first + width
        while k < q.size and q[k] < end:
            c = np.uint64(q[k] - first)
            s = _scene_adu(lam[k], sigma[c] * sigma[c], mu[c], table[bins[c]], g2, inv_gain, top)
            row[c] = develop[np.uint64(np.int64(s))]
            k += 1
        n_tail = _outer_bins_row(bins, first, tail, n_tail)
    return n_tail


def _stray_background_codes(raw: np.ndarray, table: np.ndarray, grad_x: np.ndarray, grad_y: np.ndarray, glow_x: np.ndarray,
                            glow_y: np.ndarray, stray_adu: np.ndarray, inv_gain: np.float32, var_adu: np.ndarray,
                            base_mean: np.ndarray, safe: bool, adc_max: int, develop: np.ndarray, stride: int, out: np.ndarray,
                            tail: np.ndarray, stray: np.ndarray, q: np.ndarray, lam: np.ndarray) -> int:
    """:func:`_background_codes` with this frame's stray light from its factors (:class:`starnav.sensor.optics.SeparableStray`).

    Row by row: the stray light (glow_y glow_x + grad_x + grad_y, float32, into the flat map
    ``stray``), the background's ADU mean and sd with it (:func:`_stray_pixel`: ``stray_adu``
    per pixel, or ``inv_gain`` where it is empty, over ``var_adu`` and ``base_mean``), then
    the row's codes, from a row's buffers: the same values as :func:`_stray_background`'s
    maps and :func:`_background_codes` on them.  ``q`` (increasing), ``lam``: the lit
    pixels, coded after their row as :func:`_scene_codes` codes them.  ``stray`` empty: the
    map is not kept (a row's buffer; the exact pass computes its pixels' stray light from
    the factors, :func:`starnav.sensor.kernels_exact._stray_at`).
    """
    width = glow_x.size
    top = np.float32(adc_max)
    g2 = inv_gain * inv_gain
    per_pixel = stray_adu.size > 0
    mu = np.empty(width, dtype=np.float32)
    sigma = np.empty(width, dtype=np.float32)
    variance = np.empty(width, dtype=np.float32)
    keep_map = stray.size > 0
    light = np.empty(width, dtype=np.float32)
    z = np.empty(width, dtype=np.float32)
    adu = np.empty(width, dtype=np.int32)
    k = 0
    n_tail = 0
    for r in range(glow_y.size):
        first = r * width
        gy, ay = glow_y[r], grad_y[r]
        if keep_map:
            light = stray[first:first + width]
        var_row, mean_row = var_adu[first:first + width], base_mean[first:first + width]
        _stray_row(gy, ay, glow_x, grad_x, light)
        if per_pixel:
            adu_row = stray_adu[first:first + width]
            for c in range(width):
                mu[c], variance[c] = _stray_pixel(light[c], adu_row[c], inv_gain, var_row[c], mean_row[c])
                sigma[c] = np.float32(np.sqrt(variance[c]))
        else:
            for c in range(width):
                mu[c], variance[c] = _stray_pixel(light[c], inv_gain, inv_gain, var_row[c], mean_row[c])
                sigma[c] = np.float32(np.sqrt(variance[c]))
        to = r * stride + stride - width
        row = out[to:to + width]
        bins = raw[first:first + width]
        _code_row(bins, mu, sigma, table, develop, safe, top, row, z, adu)
        end = first + width
        while k < q.size and q[k] < end:
            c = np.uint64(q[k] - first)
            s = _scene_adu(lam[k], variance[c], mu[c], table[bins[c]], g2, inv_gain, top)
            row[c] = develop[np.uint64(np.int64(s))]
            k += 1
        n_tail = _outer_bins_row(bins, first, tail, n_tail)
    return n_tail


def _scene_codes(q: np.ndarray, lam: np.ndarray, mean: np.ndarray, sd: np.ndarray, stray: np.ndarray,
                 stray_adu: np.ndarray, inv_gain: np.float32, adc_max: int, raw: np.ndarray, table: np.ndarray,
                 develop: np.ndarray, width: int, stride: int, out: np.ndarray) -> None:
    """out[q[k]] = develop[ADU] of the scene's pixels: the background's mean and variance with the scene's mean and shot noise.

    The arithmetic of :func:`starnav.sensor.pipeline.apply_sensor`'s scene pass, float32 operation by
    operation: ``mean`` and ``sd`` the background's ADU maps (its variance is the plan's
    ``var_adu`` = sd x sd in float32, computed here again: the maps the background pass just
    read stay in cache), ``stray`` this frame's stray
    light (e-, flat; empty without), ``stray_adu`` the ADU per e- of stray light (the PRNU
    over the gain; empty: 1 / gain everywhere).  The normal value is ``table[raw]``
    (outer-bin pixels are exact pixels, written after this: the background pass's clamped
    table serves, already in cache).  ``width``, ``stride``: the
    output's layout, as :func:`_background_codes`'.
    """
    g2 = inv_gain * inv_gain
    top = np.float32(adc_max)
    with_stray = stray.size > 0
    per_pixel_gain = stray_adu.size > 0
    for k in range(q.size):
        i = np.uint64(q[k])  # unsigned: no negative-index checks
        mq = mean[i]
        var = sd[i] * sd[i]
        vq = var
        if with_stray:
            sa = stray[i]
            if per_pixel_gain:
                sa = sa * stray_adu[i]
            else:
                sa = sa * inv_gain
            vq = sa * inv_gain + var
            mq = sa + mean[i]
        s = _scene_adu(lam[k], vq, mq, table[raw[i]], g2, inv_gain, top)
        at = i + (i // np.uint64(width)) * np.uint64(stride - width) + np.uint64(stride - width)
        out[at] = develop[np.uint64(np.int64(s))]


def _lit_electrons(q: np.ndarray, sig: np.ndarray, resp: np.ndarray, threshold: np.float32, lam: np.ndarray,
                   over: np.ndarray) -> int:
    """lam[k] = max(sig[k] x resp[q[k]], 0) in float32: the lit pixels' scene e- (``q`` their flat indices, ``sig`` their signal).

    numpy's product and maximum (:func:`starnav.sensor.pipeline.apply_sensor`), in one pass; the
    pixels whose lam exceeds ``threshold`` (those that may reach the full well) go into
    ``over``, in order.  Returns how many.
    """
    zero = np.float32(0.0)
    n_over = 0
    for k in range(q.size):
        x = sig[k] * resp[np.uint64(q[k])]
        x = max(x, zero)
        lam[k] = x
        if x > threshold:
            over[n_over] = q[k]
            n_over += 1
    return n_over


_DEBRUIJN = np.uint64(0x03F79D71B4CB0A89)
"""A de Bruijn sequence B(2, 6): (2^b x it) >> 58 is distinct for b = 0..63."""
_DEBRUIJN_POSITION = np.zeros(64, dtype=np.int64)
_DEBRUIJN_POSITION[[((int(_DEBRUIJN) << b) & 0xFFFFFFFFFFFFFFFF) >> 58 for b in range(64)]] = np.arange(64)


def _convolve_lit(index: np.ndarray, values: np.ndarray, removed: np.ndarray, removed_values: np.ndarray, added: np.ndarray,
                  added_values: np.ndarray, height: int, width: int, dys: np.ndarray, dxs: np.ndarray, kvs: np.ndarray,
                  column_masks: np.ndarray, src: np.ndarray, src_bits: np.ndarray, marks: np.ndarray, out_q: np.ndarray,
                  out_v: np.ndarray, resp: np.ndarray, threshold: np.float32, over: np.ndarray) -> tuple[int, int]:
    """:func:`starnav.sensor.sparse.convolve_sparse` compiled, on a :class:`starnav.sensor.sparse.SparseImage`'s lists: the pixels its light
    reaches through the taps, and their sums.

    The image: ``values`` at the distinct flat indices ``index`` of H x W (any order), then
    at ``removed`` (distinct) max(value - ``removed_values``, 0), then at ``added``
    (distinct) + ``added_values``: float32, as :func:`starnav.sensor.sparse.apply_pixel_changes`.
    Taps k: out[y, x] += kvs[k] img[y + dys[k], x + dxs[k]] (inside the image).  The output
    pixels (every pixel a tap reaches a non-zero pixel from) go into ``out_q`` in increasing
    order with their sums into ``out_v``: each the float32 products added from 0 in tap
    order, as numpy's shifted adds (a tap off the image adds numpy's 0 x k = 0, left out
    here).  One tap (0, 0, 1) gives the image's non-zero pixels and values.

    The output pixels are the lit pixels' bitmap shifted by each tap's flat offset and
    OR-ed, 64 pixels a word; ``column_masks[k]`` (a bitmap of H x W) keeps the pixels whose
    tap k stays inside the image's width (:func:`starnav.sensor.sparse.tap_column_masks`).
    ``src``: an all-zero float32 scratch of H x W; ``src_bits``, ``marks``: all-zero bitmaps
    of H x W (uint64 words); all three returned so.  ``out_q``, ``out_v`` hold H x W.

    ``resp`` (not empty): each output's sum becomes its scene electrons, max(sum x
    ``resp[pixel]``, 0) in float32, as :func:`_lit_electrons` (fused), and the pixels above
    ``threshold`` go into ``over`` (H x W), in order.  Returns (how many output pixels, how
    many of them over).
    """
    one = np.uint64(1)
    zero = np.float32(0.0)
    _scatter_image(index, values, removed, removed_values, added, added_values, src)  # the image, on a dense scratch
    for part in range(3):  # its non-zero pixels' bitmap
        lst = index if part == 0 else (removed if part == 1 else added)
        for j in range(lst.size):
            i = np.uint64(lst[j])
            if src[i] != 0:
                src_bits[i >> np.uint64(6)] |= one << (i & np.uint64(63))
    nw = marks.size
    taps = dys.size
    for k in range(taps):  # output o = pixel p - s: the bitmap shifted by s bits toward 0 (s < 0: away)
        s = dys[k] * width + dxs[k]
        cm = column_masks[k]
        t = s if s >= 0 else -s
        q = t >> 6
        r = np.uint64(t & 63)
        left = np.uint64(64) - r
        if s >= 0:
            for i in range(nw - q):
                v = (src_bits[i + q] & cm[i + q]) >> r
                if r and i + q + 1 < nw:
                    v |= (src_bits[i + q + 1] & cm[i + q + 1]) << left
                marks[i] |= v
        else:
            for i in range(q, nw):
                v = (src_bits[i - q] & cm[i - q]) << r
                if r and i - q >= 1:
                    v |= (src_bits[i - q - 1] & cm[i - q - 1]) >> left
                marks[i] |= v
    tail = (height * width) & 63
    if tail:  # no output beyond the last pixel
        marks[nw - 1] &= (one << np.uint64(tail)) - one
    for i in range(nw):
        src_bits[i] = np.uint64(0)
    off = np.empty(taps, dtype=np.int64)
    y_lo, y_hi, x_lo, x_hi = 0, height, 0, width  # pixels whose every tap stays inside the image
    for k in range(taps):
        off[k] = dys[k] * width + dxs[k]
        y_lo, y_hi = max(y_lo, -dys[k], dys[k]), min(y_hi, height - dys[k], height + dys[k])
        x_lo, x_hi = max(x_lo, -dxs[k], dxs[k]), min(x_hi, width - dxs[k], width + dxs[k])
    n = 0
    n_over = 0
    electrons = resp.size > 0
    y = 0
    row_end = width  # the pixels pass in increasing order: their row follows without a division
    for wi in range(nw):
        word = marks[wi]
        if word == 0:
            continue
        marks[wi] = np.uint64(0)  # the mark goes back to zero
        base = wi * 64
        while word:
            low = word & (~word + one)  # the lowest set bit; its position by a de Bruijn multiply
            p = base + _DEBRUIJN_POSITION[(low * _DEBRUIJN) >> np.uint64(58)]
            word ^= low
            while p >= row_end:
                y += 1
                row_end += width
            x = p - (row_end - width)
            v = np.float32(0.0)
            if y_lo <= y < y_hi and x_lo <= x < x_hi:
                for k in range(taps):
                    v = v + src[np.uint64(p + off[k])] * kvs[k]
            else:
                for k in range(taps):
                    yy = y + dys[k]
                    xx = x + dxs[k]
                    if 0 <= yy < height and 0 <= xx < width:
                        v = v + src[np.uint64(yy * width + xx)] * kvs[k]
            out_q[n] = p
            if electrons:
                v = max(v * resp[np.uint64(p)], zero)
                if v > threshold:
                    over[n_over] = p
                    n_over += 1
            out_v[n] = v
            n += 1
    _clear_image(index, removed, added, src)
    return n, n_over


def _scatter_image(index: np.ndarray, values: np.ndarray, removed: np.ndarray, removed_values: np.ndarray, added: np.ndarray,
                   added_values: np.ndarray, src: np.ndarray) -> None:
    """A :class:`starnav.sensor.sparse.SparseImage`'s lists on the all-zero float32 scratch ``src`` (flat): ``values`` at ``index``,
    then max(value - ``removed_values``, 0) at ``removed``, then + ``added_values`` at ``added`` (as
    :func:`starnav.sensor.sparse.apply_pixel_changes`)."""
    zero = np.float32(0.0)
    for j in range(index.size):
        src[np.uint64(index[j])] = values[j]
    for j in range(removed.size):
        i = np.uint64(removed[j])
        src[i] = max(src[i] - removed_values[j], zero)
    for j in range(added.size):
        i = np.uint64(added[j])
        src[i] = src[i] + added_values[j]


def _clear_image(index: np.ndarray, removed: np.ndarray, added: np.ndarray, src: np.ndarray) -> None:
    """:func:`_scatter_image`'s scratch back to all zero."""
    for j in range(index.size):
        src[np.uint64(index[j])] = 0.0
    for j in range(removed.size):
        src[np.uint64(removed[j])] = 0.0
    for j in range(added.size):
        src[np.uint64(added[j])] = 0.0


def _psf_background_codes(raw: np.ndarray, table: np.ndarray, mean: np.ndarray, sd: np.ndarray, grad_x: np.ndarray,
                          grad_y: np.ndarray, glow_x: np.ndarray, glow_y: np.ndarray, stray_adu: np.ndarray, var_adu: np.ndarray,
                          base_mean: np.ndarray, inv_gain: np.float32, adc_max: int, develop: np.ndarray, width: int, stride: int,
                          out: np.ndarray, tail: np.ndarray, src: np.ndarray, dys: np.ndarray, dxs: np.ndarray, kvs: np.ndarray,
                          resp: np.ndarray, threshold: np.float32, over: np.ndarray) -> tuple[int, int]:
    """Every pixel's code with the scene through a small optics PSF, row by row: :func:`_convolve_lit` and the background pass in one.

    ``src``: the linear image (flat H x W float32, zero where unlit).  Each row's sums (taps k:
    kvs[k] src[y + dys[k], x + dxs[k]] inside the image, float32 products added from 0 in tap
    order, as :func:`_convolve_lit`), its scene electrons lam = max(sum x ``resp``, 0) and the
    pixels above ``threshold`` (into ``over``, in order: those that may reach the full well),
    then its codes: (sqrt(lam x g2 + var) x z + lam x inv_gain + mean), clipped, through
    ``develop`` (:func:`_scene_adu`'s operations), where var and mean are the background's ADU
    variance and mean.  Where lam is 0 that is the background pass's code exactly (sqrt(0 +
    var) = sd, + 0 changes nothing, and a safe pixel needs no clipping), so the frame equals
    :func:`_convolve_lit`'s outputs coded by :func:`_background_codes` or
    :func:`_stray_background_codes`, pixel for pixel, without the list of outputs (the sparse
    convolution found each output's bit; here a row's sums are vectors: tap by tap, or for a
    nine-tap PSF, as cheap's 3 x 3 defocus, its nine products written out over the inner
    pixels and the edge pixels' taps one by one).

    The background: ``glow_x`` not empty, the stray light from its factors with ``stray_adu``,
    ``var_adu``, ``base_mean`` as :func:`_stray_background_codes` (``mean``, ``sd`` unused);
    else the maps ``mean`` and ``sd`` (var = sd x sd where lam > 0, sd itself elsewhere, as
    :func:`_background_codes`).  The outer bins' flat indices go into ``tail`` as
    :func:`_outer_bins_row` finds them.  Returns (how many outer-bin pixels, how many over ``threshold``).
    """
    height = raw.size // width
    top = np.float32(adc_max)
    zero = np.float32(0.0)
    g2 = inv_gain * inv_gain
    with_stray = glow_x.size > 0
    per_pixel = stray_adu.size > 0
    lam = np.empty(width, dtype=np.float32)
    z = np.empty(width, dtype=np.float32)
    adu = np.empty(width, dtype=np.int32)
    light = np.empty(width, dtype=np.float32)
    taps = dys.size
    n_over = 0
    n_tail = 0
    y_lo, y_hi, x_lo, x_hi = 0, height, 0, width  # the pixels whose every tap stays inside the image
    for k in range(taps):
        y_lo, y_hi = max(y_lo, -dys[k]), min(y_hi, height - dys[k])
        x_lo, x_hi = max(x_lo, -dxs[k]), min(x_hi, width - dxs[k])
    nine = taps == 9 and x_lo < x_hi  # a 3 x 3 PSF (cheap's defocus): its taps written out, one pass over the row
    k0, k1, k2, k3, k4, k5, k6, k7, k8 = (kvs[0], kvs[1], kvs[2], kvs[3], kvs[4], kvs[5], kvs[6], kvs[7], kvs[8]) if nine \
        else (zero, zero, zero, zero, zero, zero, zero, zero, zero)
    for r in range(height):
        first = r * width
        if nine and y_lo <= r < y_hi:  # the inner pixels' nine products added in tap order (vectors), then the edges'
            b = first + x_lo
            b0, b1, b2 = (np.uint64(b + dys[0] * width + dxs[0]), np.uint64(b + dys[1] * width + dxs[1]),
                          np.uint64(b + dys[2] * width + dxs[2]))
            b3, b4, b5 = (np.uint64(b + dys[3] * width + dxs[3]), np.uint64(b + dys[4] * width + dxs[4]),
                          np.uint64(b + dys[5] * width + dxs[5]))
            b6, b7, b8 = (np.uint64(b + dys[6] * width + dxs[6]), np.uint64(b + dys[7] * width + dxs[7]),
                          np.uint64(b + dys[8] * width + dxs[8]))
            start = np.uint64(x_lo)
            for c in range(np.uint64(x_hi - x_lo)):
                v = zero
                v = v + src[b0 + c] * k0
                v = v + src[b1 + c] * k1
                v = v + src[b2 + c] * k2
                v = v + src[b3 + c] * k3
                v = v + src[b4 + c] * k4
                v = v + src[b5 + c] * k5
                v = v + src[b6 + c] * k6
                v = v + src[b7 + c] * k7
                v = v + src[b8 + c] * k8
                lam[start + c] = v
            for part in range(2):  # the columns left and right of the inner ones: the taps inside the image, in order
                for c in range(0 if part == 0 else x_hi, x_lo if part == 0 else width):
                    v = zero
                    for k in range(taps):
                        xx = c + dxs[k]
                        if 0 <= xx < width:
                            v = v + src[np.uint64((r + dys[k]) * width + xx)] * kvs[k]
                    lam[c] = v
        else:
            for c in range(width):  # the row's sums, tap by tap (vectors)
                lam[c] = zero
            for k in range(taps):
                yy = r + dys[k]
                if yy < 0 or yy >= height:
                    continue
                kv = kvs[k]
                lo = max(0, -dxs[k])
                hi = min(width, width - dxs[k])
                at = np.uint64(yy * width + lo + dxs[k])  # the tap's first source pixel (>= 0)
                start = np.uint64(lo)
                for c in range(np.uint64(hi - lo)):
                    lam[start + c] = lam[start + c] + src[at + c] * kv
        n_row = np.int32(0)
        resp_row = resp[first:first + width]
        for c in range(width):  # the scene's electrons
            x = max(lam[c] * resp_row[c], zero)
            lam[c] = x
            n_row += np.int32(1) if x > threshold else np.int32(0)
        if n_row:
            for c in range(width):
                if lam[c] > threshold:
                    over[n_over] = first + c
                    n_over += 1
        bins = raw[first:first + width]
        for c in range(width):  # the normal values, gathered (kept out of the vector loops below)
            z[c] = table[bins[c]]
        if with_stray:
            gy, ay = glow_y[r], grad_y[r]
            var_row, mean_row = var_adu[first:first + width], base_mean[first:first + width]
            _stray_row(gy, ay, glow_x, grad_x, light)
            adu_row = stray_adu[first:first + width]  # empty without a per-pixel stray gain: 1 / gain everywhere
            for c in range(width):
                m, var = _stray_pixel(light[c], adu_row[c] if per_pixel else inv_gain, inv_gain, var_row[c], mean_row[c])
                adu[c] = np.int32(_scene_adu(lam[c], var, m, z[c], g2, inv_gain, top))
        else:
            mean_row, sd_row = mean[first:first + width], sd[first:first + width]
            for c in range(width):
                sg = sd_row[c]
                s = lam[c] * g2
                s = s + sg * sg
                v = (np.float32(np.sqrt(s)) if lam[c] != zero else sg) * z[c]
                v = v + lam[c] * inv_gain
                v = v + mean_row[c]
                adu[c] = np.int32(min(max(v, zero), top))
        to = r * stride + stride - width
        row = out[to:to + width]
        for c in range(width):
            row[c] = develop[np.uint64(adu[c])]
        n_tail = _outer_bins_row(bins, first, tail, n_tail)
    return n_tail, n_over


def _separable_stray(grad_x: np.ndarray, grad_y: np.ndarray, glow_x: np.ndarray, glow_y: np.ndarray,
                     out: np.ndarray) -> None:
    """out[y, x] = max(glow_y[y] x glow_x[x] + grad_x[x] + grad_y[y], 0) in float32, in that order:
    :func:`starnav.sensor.optics._separable_stray`."""
    for y in range(glow_y.size):
        _stray_row(glow_y[y], grad_y[y], glow_x, grad_x, out[y])


def _stray_pixel(stray: np.float32, adu_per_e: np.float32, inv_gain: np.float32, var_adu: np.float32,
                 base_mean: np.float32) -> tuple[np.float32, np.float32]:
    """One pixel's background ADU mean and variance with its stray light (e-): stray x ``adu_per_e`` + base mean, that x inv_gain + var."""
    m = stray * adu_per_e
    v = m * inv_gain
    v = v + var_adu
    return m + base_mean, v


def _stray_background(stray: np.ndarray, stray_adu: np.ndarray, inv_gain: np.float32, var_adu: np.ndarray,
                      base_mean: np.ndarray, mean: np.ndarray, sd: np.ndarray) -> None:
    """This frame's background ADU maps with its stray light (e-, flat): :func:`starnav.sensor.pipeline.apply_sensor`'s numpy passes in one.

    mean = stray x (``stray_adu``, or ``inv_gain`` where it is empty) + ``base_mean``;
    sd = sqrt(stray in ADU x inv_gain + ``var_adu``): float32 operation by operation.
    """
    per_pixel = stray_adu.size > 0
    for i in range(stray.size):
        mean[i], v = _stray_pixel(stray[i], stray_adu[i] if per_pixel else inv_gain, inv_gain, var_adu[i], base_mean[i])
        sd[i] = np.float32(np.sqrt(v))


def _stray_row(glow_y: np.float32, grad_y: np.float32, glow_x: np.ndarray, grad_x: np.ndarray, out: np.ndarray) -> None:
    """out[x] = max(glow_y glow_x[x] + grad_x[x] + grad_y, 0), float32 in that order: one row of the stray light's map from its
    factors (light is not negative: :class:`starnav.sensor.optics.SeparableStray`)."""
    zero = np.float32(0.0)
    for c in range(out.size):
        v = glow_y * glow_x[c]
        v = v + grad_x[c]
        out[c] = max(v + grad_y, zero)


_HELPERS = (
    "_stray_row",
    "_scatter_image",
    "_clear_image",
    "_scene_adu",
    "_code_row",
    "_outer_bins_row",
    "_stray_pixel",
)
_KERNELS = {
    "splitmix_words": _splitmix_words,
    "background_codes": _background_codes,
    "scene_codes": _scene_codes,
    "lit_electrons": _lit_electrons,
    "convolve_lit": _convolve_lit,
    "psf_background_codes": _psf_background_codes,
    "separable_stray": _separable_stray,
    "stray_background": _stray_background,
    "stray_background_codes": _stray_background_codes,
}
kernel = KernelSet(globals(), _HELPERS, _KERNELS)
"""The compiled kernel of a name (only when :func:`starnav.jit.enabled`): a key of ``_KERNELS``, or a helper's name without its
underscore."""
