"""Images as lists of lit pixels (:class:`SparseImage`) and their direct convolution by a small PSF, on the lit pixels alone.

A star field lights a few per cent of a frame: the reference renderer gives its lit
pixels, and a small optics PSF (at most :data:`starnav.sensor.optics.DIRECT_CONVOLVE_TAPS`
taps) spreads them over the pixels its taps reach, computed there only, the same float32
sums as :func:`starnav.sensor.optics.convolve`'s shifted adds (by numpy, or by the compiled
kernel :func:`starnav.sensor.kernels._convolve_lit` on the lists as they are).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from starnav import jit
from starnav.sensor import kernels
from starnav.sensor.scratch import _SCRATCH, IMAGE_SCRATCH, _marks, _scratch

PixelValues = tuple[np.ndarray, np.ndarray]
"""Distinct flat pixel indices (int64) and float32 values there."""

NO_PIXELS: PixelValues = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32))


def apply_pixel_changes(flat: np.ndarray, removed: PixelValues, added: PixelValues) -> np.ndarray:
    """A flat float32 image with light removed (floored at 0) at ``removed``'s pixels, then added at ``added``'s; in place."""
    lit, values = removed
    if lit.size:
        flat[lit] = np.maximum(flat[lit] - values, np.float32(0.0))
    lit, values = added
    if lit.size:
        flat[lit] += values
    return flat


@dataclass(frozen=True)
class SparseImage:
    """A linear image of ``shape`` (H, W) that is zero except at the distinct flat indices ``index``, float32 ``values`` there.

    What the reference renderer's lit pixels give; :func:`starnav.sensor.pipeline.apply_sensor` takes it as it is with
    the compiled kernels (no dense megabyte a frame) and densifies it otherwise.  ``removed``
    and ``added``: light taken away (floored at 0) and then added on other lists of pixels
    (the sensor's missing and false stars, :func:`starnav.sensor.render.sky_changes`), part
    of the image (:func:`apply_pixel_changes`), read by the compiled passes as lists too.
    """

    shape: tuple[int, int]
    index: np.ndarray
    values: np.ndarray
    removed: PixelValues = NO_PIXELS
    added: PixelValues = NO_PIXELS

    def changed(self) -> bool:
        """Whether light is removed or added on top of ``index``'s values."""
        return bool(self.removed[0].size or self.added[0].size)

    def dense(self) -> np.ndarray:
        """The (H, W) float32 image."""
        img = np.zeros(self.shape[0] * self.shape[1], dtype=np.float32)
        img[self.index] = self.values
        return apply_pixel_changes(img, self.removed, self.added).reshape(self.shape)

    def lit(self) -> PixelValues:
        """The image's non-zero pixels (distinct flat indices; sorted where light was removed or added) and their values."""
        if not self.changed():
            return np.asarray(self.index, dtype=np.int64), np.asarray(self.values, dtype=np.float32)
        if jit.enabled():
            return convolve_lit(self, _IDENTITY_TAP)
        flat = self.dense().reshape(-1)
        q = np.flatnonzero(flat)
        return q, flat[q]


_IDENTITY_TAP = np.ones((1, 1), dtype=np.float32)
_NO_RESPONSE = np.zeros(0, dtype=np.float32)
"""No electrons per unit for :func:`starnav.sensor.kernels._convolve_lit`: the sums alone."""


_TAPS: dict[tuple, tuple[list[tuple[int, int, np.float32]], tuple[int, int, int, int], bool]] = {}


def _kernel_taps(kernel: np.ndarray) -> tuple[list[tuple[int, int, np.float32]], tuple[int, int, int, int], bool]:
    """A kernel's non-zero taps [(dy, dx, weight)] in :func:`starnav.sensor.optics.convolve`'s order (out[y, x] += weight
    img[y + dy, x + dx]), their (dy min, dy max, dx min, dx max) and whether they fill that rectangle (cached)."""
    key = (kernel.shape, kernel.tobytes())
    if key not in _TAPS:
        kh, kw = kernel.shape
        taps = [(kh // 2 - int(i), kw // 2 - int(j), np.float32(kernel[i, j])) for i, j in zip(*np.nonzero(kernel))]
        dys, dxs = [t[0] for t in taps], [t[1] for t in taps]
        box = (min(dys), max(dys), min(dxs), max(dxs))
        if len(_TAPS) > 64:
            _TAPS.clear()
        _TAPS[key] = (taps, box, len(taps) == (box[1] - box[0] + 1) * (box[3] - box[2] + 1))
    return _TAPS[key]


_TAP_ARRAYS: dict[tuple[tuple[int, ...], bytes], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def tap_arrays(kernel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_kernel_taps`' taps as the compiled kernels read them: (dys int64, dxs int64, weights float32), cached."""
    key = (kernel.shape, kernel.tobytes())
    arrays = _TAP_ARRAYS.get(key)
    if arrays is None:
        taps = _kernel_taps(kernel)[0]
        arrays = (np.array([t[0] for t in taps], dtype=np.int64), np.array([t[1] for t in taps], dtype=np.int64),
                  np.array([t[2] for t in taps], dtype=np.float32))
        if len(_TAP_ARRAYS) > 64:
            _TAP_ARRAYS.clear()
        _TAP_ARRAYS[key] = arrays
    return arrays


def convolve_lit(img: "np.ndarray | SparseImage", kernel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`convolve_sparse` of a dense (H, W) image or a :class:`SparseImage`, by the compiled kernel where the kernels run
    (the same indices and values, bit for bit; the sparse image's lists read as they are, no dense image)."""
    if not jit.enabled():
        return convolve_sparse(img.dense() if isinstance(img, SparseImage) else img, kernel)
    q, v, _ = _convolve_compiled(img, kernel, _NO_RESPONSE, np.float32(0.0))
    return q, v


def convolve_electrons(img: "np.ndarray | SparseImage", kernel: np.ndarray, resp: np.ndarray,
                       threshold: np.float32, views: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`convolve_lit` and the scene's electrons at once (compiled kernels only): the output pixels, max(sum x resp, 0)
    there in float32 (``resp``: flat electrons per unit), and the pixels whose electrons exceed ``threshold``, in order.

    ``views``: the three arrays are views of this thread's scratch buffers, valid until its next convolution (no copies).
    """
    return _convolve_compiled(img, kernel, resp, threshold, views)


def _convolve_compiled(img: "np.ndarray | SparseImage", kernel: np.ndarray, resp: np.ndarray,
                       threshold: np.float32, views: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`starnav.sensor.kernels._convolve_lit` on an image's lists: (output pixels, values, pixels over ``threshold``); copies,
    or with ``views`` views of this thread's scratch buffers (overwritten by its next call)."""
    h, w = img.shape
    if isinstance(img, SparseImage):
        index, values = np.asarray(img.index, dtype=np.int64), np.asarray(img.values, dtype=np.float32)
        (removed, removed_values), (added, added_values) = img.removed, img.added
    else:
        flat = np.ascontiguousarray(img, dtype=np.float32).reshape(-1)
        index = np.flatnonzero(flat)
        values = flat[index]
        (removed, removed_values), (added, added_values) = NO_PIXELS, NO_PIXELS
    dys, dxs, kvs = tap_arrays(kernel)
    n, words = h * w, (h * w + 63) // 64
    maps = _SCRATCH.__dict__
    if maps.get("convolve_q") is None or maps["convolve_q"].size < n:  # the bitmap all zero between calls (the kernel clears it)
        maps["convolve_bits"] = np.zeros(words, dtype=np.uint64)
        maps["convolve_q"], maps["convolve_v"] = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.float32)
        maps["convolve_over"] = np.empty(n, dtype=np.int64)
    out_q, out_v, over = maps["convolve_q"], maps["convolve_v"], maps["convolve_over"]
    count, n_over = kernels.kernel("convolve_lit")(
        index, values, removed, removed_values, added, added_values, h, w, dys, dxs, kvs, tap_column_masks(h, w, dxs),
        _scratch(IMAGE_SCRATCH, n), maps["convolve_bits"][:words], _marks(n)[:words], out_q, out_v, resp, np.float32(threshold), over)
    if views:
        return out_q[:count], out_v[:count], over[:n_over]
    return out_q[:count].copy(), out_v[:count].copy(), over[:n_over].copy()


_COLUMN_MASKS: dict[tuple[int, int, tuple[int, ...]], np.ndarray] = {}


def tap_column_masks(h: int, w: int, dxs: np.ndarray) -> np.ndarray:
    """Bitmaps (taps, H x W / 64) uint64 of the pixels (x, y) whose column x - dx is inside the width, one per tap's dx (cached).

    Pixel p is bit p % 64 of word p // 64 (as :func:`starnav.sensor.kernels._convolve_lit`'s bitmaps).
    """
    key = (int(h), int(w), tuple(int(d) for d in dxs))
    masks = _COLUMN_MASKS.get(key)
    if masks is None:
        words = (h * w + 63) // 64
        x = np.arange(h * w, dtype=np.int64) % w
        masks = np.zeros((len(dxs), words), dtype=np.uint64)
        bits = np.zeros(words * 64, dtype=bool)
        for k, dx in enumerate(key[2]):
            bits[:h * w] = (x - dx >= 0) & (x - dx < w)
            masks[k] = np.packbits(bits.reshape(-1, 8), axis=1, bitorder="little").reshape(-1).view("<u8")
        if len(_COLUMN_MASKS) > 16:
            _COLUMN_MASKS.clear()
        _COLUMN_MASKS[key] = masks
    return masks


def convolve_sparse(img: np.ndarray, kernel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`starnav.sensor.optics.convolve` (direct) of a sparse (H, W) image, on its support only.

    Returns (the sorted flat indices the kernel spreads the image's non-zero pixels to,
    the convolved values there): the same float32 products, added in the same tap order
    from 0, as :func:`starnav.sensor.optics.convolve`'s shifted adds, value for value; flux leaving the image is
    lost likewise.  The support is the non-zero mask dilated by the taps (bool shifted ORs),
    the values gathered from a zero-bordered copy of the image.
    """
    h, w = img.shape
    taps, (dy0, dy1, dx0, dx1), rect = _kernel_taps(kernel)
    ry, rx = max(-dy0, dy1, 0), max(-dx0, dx1, 0)  # the zero border the copy needs
    src = img != 0
    if rect:  # a full rectangle of taps: the dilation row-wise, then column-wise
        rows_mark = np.zeros((h, w), dtype=bool)
        for dx in range(dx0, dx1 + 1):
            if dx >= 0:
                rows_mark[:, :w - dx] |= src[:, dx:]
            else:
                rows_mark[:, -dx:] |= src[:, :w + dx]
        mark = np.zeros((h, w), dtype=bool)
        for dy in range(dy0, dy1 + 1):
            if dy >= 0:
                mark[:h - dy] |= rows_mark[dy:]
            else:
                mark[-dy:] |= rows_mark[:h + dy]
    else:
        mark = np.zeros((h, w), dtype=bool)
        for dy, dx, _ in taps:  # out[y, x] += k img[y + dy, x + dx]: where any tap reaches a lit pixel
            ys, ye, xs, xe = max(0, -dy), min(h, h - dy), max(0, -dx), min(w, w - dx)
            if ys < ye and xs < xe:
                mark[ys:ye, xs:xe] |= src[ys + dy:ye + dy, xs + dx:xe + dx]
    out_q = np.flatnonzero(mark)
    starts = np.searchsorted(out_q, np.arange(h + 1, dtype=np.int64) * w)
    pw = w + 2 * rx
    padded = np.zeros((h + 2 * ry, pw), dtype=np.float32)
    padded[ry:ry + h, rx:rx + w] = img
    padded = padded.ravel()
    # each output pixel's place in the bordered copy, less the most negative tap offset (every tap is then a view's start)
    lowest = min(dy * pw + dx for dy, dx, _ in taps)
    at = out_q + np.repeat(np.arange(h, dtype=np.int64) * (2 * rx) + (ry * pw + rx + lowest), np.diff(starts))
    values = np.zeros(out_q.size, dtype=np.float32)
    for dy, dx, kv in taps:
        buf = np.take(padded[dy * pw + dx - lowest:], at)
        buf *= kv
        values += buf
    return out_q, values
