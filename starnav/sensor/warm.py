"""Compile every kernel ahead of use: a container image runs this once at build time, so its jobs start from numba's cache."""

from __future__ import annotations

import numpy as np

from starnav.io.deflate import huffman_zlib
from starnav.jit import enabled
from starnav.sensor.kernels import kernel
from starnav.sensor.kernels_exact import kernel as exact_kernel
from starnav.sensor.rng import clamped_normal_table, normal_table


def warm() -> bool:
    """Compile (or load from numba's cache) every kernel for the types the sensor model passes; False without numba.

    A container image runs this once at build time, so that its jobs start from the cache.
    """
    if not enabled():
        return False
    table = normal_table()
    raw = np.zeros(8, dtype=np.uint16)
    maps = np.ones(8, dtype=np.float32)
    slots = np.empty(4, dtype=np.int64)
    q = np.arange(2, dtype=np.int64)
    for develop in (np.zeros(65536, dtype=np.uint8), np.arange(65536, dtype=np.uint16)):
        out = np.zeros(10, dtype=develop.dtype)
        kernel("background_codes")(raw, clamped_normal_table(), maps, maps, True, 255, develop, 4, 5, out, slots, q, maps[:2],
                                   np.float32(1.0))
        kernel("scene_codes")(q, maps[:2], maps, maps, maps[:0], maps[:0], np.float32(1.0), 255, raw, table, develop, 4, 5, out)
    kernel("lit_electrons")(q, maps[:2], maps, np.float32(1.0), np.empty(2, dtype=np.float32), np.empty(2, dtype=np.int64))
    taps = np.zeros(1, dtype=np.int64)
    kernel("convolve_lit")(q, maps[:2], q, maps[:2], q, maps[:2], 2, 4, taps, taps, maps[:1], np.full((1, 1), ~np.uint64(0)),
                           np.zeros(8, dtype=np.float32), np.zeros(1, dtype=np.uint64), np.zeros(1, dtype=np.uint64),
                           np.empty(8, dtype=np.int64), np.empty(8, dtype=np.float32), maps, np.float32(1.0),
                           np.empty(8, dtype=np.int64))
    kernel("separable_stray")(maps[:2], maps[:2], maps[:2], maps[:2], np.empty((2, 2), dtype=np.float32))
    kernel("stray_background")(maps, maps[:0], np.float32(1.0), maps, maps, np.empty(8, dtype=np.float32),
                               np.empty(8, dtype=np.float32))
    for develop in (np.zeros(65536, dtype=np.uint8), np.arange(65536, dtype=np.uint16)):
        kernel("stray_background_codes")(raw, clamped_normal_table(), maps[:4], maps[:2], maps[:4], maps[:2], maps[:0],
                                         np.float32(1.0), maps, maps, True, 255, develop, 5, np.zeros(10, dtype=develop.dtype),
                                         slots, np.empty(8, dtype=np.float32), q, maps[:2])
        kernel("psf_background_codes")(raw, clamped_normal_table(), maps, maps, maps[:0], maps[:0], maps[:0], maps[:0], maps[:0],
                                       maps[:0], maps[:0], np.float32(1.0), 255, develop, 4, 5, np.zeros(10, dtype=develop.dtype),
                                       slots, maps, taps, taps, maps[:1], maps, np.float32(1.0), np.empty(8, dtype=np.int64))
    kernel("scatter_image")(q, maps[:2], q, maps[:2], q, maps[:2], np.zeros(8, dtype=np.float32))
    kernel("clear_image")(q, q, q, np.zeros(8, dtype=np.float32))
    kernel("splitmix_words")(np.uint64(1), np.empty(2, dtype=np.uint64))
    for develop in (np.zeros(65536, dtype=np.uint8), np.arange(65536, dtype=np.uint16)):
        exact_kernel("exact_codes")(q, maps, maps[:0], maps[:0], (maps[:0],) * 4, q, maps[:2], np.zeros(1, dtype=np.uint64),
                                    (maps[:0], taps, taps, maps[:0], maps[:0]), maps[:0],
                                    np.float32(1.0), np.float32(10.0), 10.0, True, 2, 4, np.zeros(0, dtype=np.bool_), raw, table,
                                    np.zeros(0, dtype=np.int64), maps[:0], np.float32(1.0), maps, 255, develop, 5,
                                    np.zeros(10, dtype=develop.dtype))
    exact_kernel("sparse_lookup")(q, maps[:2], q, np.zeros(1, dtype=np.uint64), np.empty(2, dtype=np.float32))
    huffman_zlib(b"warm")
    return True


