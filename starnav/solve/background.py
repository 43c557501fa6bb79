"""The sky background under the stars: one level and noise per image, or smooth maps from a mesh of cells.

:func:`background_level`: the median and robust sigma of a whole image (the plain
detector's).  :func:`background_grids` and :func:`background_map`: a level and a noise per
``mesh``-px cell, interpolated bilinearly to every pixel (the robust detector's);
:class:`_Bilinear` evaluates that interpolation at chosen pixels only.  Pure numpy.
"""

from __future__ import annotations

import math

import numpy as np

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
    return maps_from_grids(*background_grids(lum, mesh, quantum, codes), lum.shape)


def maps_from_grids(med: np.ndarray, sig: np.ndarray, mesh: int, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`background_map`'s (H, W) background and noise maps from :func:`background_grids`' cell grids."""
    h, w = shape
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
